"""MaterialX documents (.mtlx) a stage references, composed the way usd-core cannot.

The usd-core wheel has no MaterialX file-format plugin, so a reference to a ``.mtlx`` file never composes.
``attach_documents`` finds those arcs in the composed stage (the prim stacks of the prims that author them),
reads each document once with the ``materialx`` package, translates it into UsdShade prims laid out as
OpenUSD's usdMtlx plugin lays them out (``/MaterialX/Materials/<material>`` holding the surface shader, whose
``info:id`` is the MaterialX node definition, ``ND_standard_surface_surfaceshader`` ..., and the node graphs it
reads), and puts the translation at the referencing prim through an anonymous sublayer of the stage's session
layer. From there on the MaterialX materials are ordinary composed prims: bindings, variants and the network
reader (``networks.py``) see them exactly as they see a flattened asset.

Instancing: prims inside an instance's prototype cannot take opinions at their own paths, so a ``.mtlx`` arc found
in a prototype (``stage.GetPrototypes()``) is grafted into a second anonymous layer, under one root per prototype,
and each of the prototype's instances gets a reference to that root in the session sublayer. A reference on the
instance prim is part of what the instances share, so they stay instances of one prototype, now holding the
materials.

Layout (as usdMtlx): the reference's target path in the translated layer (``/MaterialX`` when the reference
names none) maps onto the referencing prim, so ``@look.mtlx@</MaterialX/Materials>`` on ``/Asset/Looks`` puts
the material ``M`` at ``/Asset/Looks/M``. File names are made absolute against the document; a file that does
not exist with the document's ``fileprefix`` but does without it is read without it (what usdMtlx does: it
ignores ``fileprefix``, and assets such as MaterialXTest repeat the prefix in each value).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache

from pxr import Sdf, Tf, Usd

_TAG = "warp_ibl_materialx"  # in the identifier of the session sublayer holding the translations
_ROOT = Sdf.Path("/MaterialX")  # where a translated document lives (usdMtlx's default prim)
MATERIALS = "Materials"
MTLX_OUTPUT = "outputs:mtlx:surface"

_V = Sdf.ValueTypeNames
_SDF_TYPES = {
    "float": _V.Float,
    "integer": _V.Int,
    "boolean": _V.Bool,
    "color3": _V.Color3f,
    "color4": _V.Color4f,
    "vector2": _V.Float2,
    "vector3": _V.Float3,
    "vector4": _V.Float4,
    "string": _V.String,
    "filename": _V.Asset,
    "matrix33": _V.Matrix3d,
    "matrix44": _V.Matrix4d,
    "surfaceshader": _V.Token,
    "displacementshader": _V.Token,
    "volumeshader": _V.Token,
    "material": _V.Token,
}


@dataclass(frozen=True)
class Reference:
    """A ``.mtlx`` arc: the composed prim that authors it, the document (absolute path) and its target path."""

    prim: Sdf.Path
    document: str
    target: Sdf.Path


@cache
def library():
    """The MaterialX standard data libraries (node definitions) shipped in the ``materialx`` package."""
    import MaterialX as mx

    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


def node_definition(identifier: str):
    """The library's node definition named ``identifier`` (e.g. ``ND_image_color3``), or None."""
    return library().getNodeDef(identifier) if identifier else None


def read_document(path: str):
    """A MaterialX document read from ``path``, its node definitions resolved against ``library()``.

    Raises ``OSError`` for a file that cannot be read and ``ValueError`` for one that does not parse."""
    import MaterialX as mx

    if not os.path.isfile(path):
        raise OSError("not found")
    doc = mx.createDocument()
    try:
        mx.readFromXmlFile(doc, path)
    except Exception as exc:  # MaterialX's ExceptionParseError, ExceptionFileMissing (an XInclude)
        raise ValueError(" ".join(str(exc).split()) or type(exc).__name__) from exc
    doc.setDataLibrary(library())
    return doc


def mtlx_references(stage: Usd.Stage, root: Usd.Prim | None = None) -> list[Reference]:
    """The references and payloads to ``.mtlx`` documents that the stage's composed prims author (under ``root``,
    e.g. a prototype, when given; else on the stage, prototypes excluded)."""
    if not any(".mtlx" in str(e).lower() for e in stage.GetCompositionErrors()):
        return []  # every such arc fails to compose: no error, no arc (and no traversal)
    found: list[Reference] = []
    prims = (
        Usd.PrimRange(root, Usd.PrimAllPrimsPredicate)
        if root
        else Usd.PrimRange.Stage(stage, Usd.PrimAllPrimsPredicate)
    )
    for prim in prims:
        for spec in prim.GetPrimStack():
            if not (spec.hasReferences or spec.hasPayloads):
                continue
            arcs = list(spec.referenceList.GetAddedOrExplicitItems()) + list(spec.payloadList.GetAddedOrExplicitItems())
            for arc in arcs:
                if arc.assetPath.lower().endswith(".mtlx"):
                    document = os.path.normpath(spec.layer.ComputeAbsolutePath(arc.assetPath))
                    target = arc.primPath if not arc.primPath.isEmpty else _ROOT
                    ref = Reference(prim.GetPath(), document, target)
                    if ref not in found:
                        found.append(ref)
    return found


def attach_documents(stage: Usd.Stage) -> list[tuple[str, str]]:
    """Compose the stage's MaterialX references (see the module docstring); returns the documents that could not
    be read as (document, why). A previous attachment (an earlier load of the same stage) is replaced."""
    session = stage.GetSessionLayer()
    kept = [p for p in session.subLayerPaths if _TAG not in p]
    if len(kept) != len(session.subLayerPaths):
        with _quiet():
            session.subLayerPaths = kept
    refs = mtlx_references(stage)
    in_prototypes = [(p, mtlx_references(stage, p)) for p in stage.GetPrototypes()]
    in_prototypes = [(p, r) for p, r in in_prototypes if r]
    if not refs and not in_prototypes:
        return []
    layer = Sdf.Layer.CreateAnonymous(f"{_TAG}.usda")
    translated: dict[str, Sdf.Layer | None] = {}
    problems: list[tuple[str, str]] = []

    def graft(ref: Reference, into: Sdf.Layer, at: Sdf.Path) -> None:
        if ref.document not in translated:
            try:
                translated[ref.document] = translate(read_document(ref.document), ref.document)
            except (OSError, ValueError) as exc:
                translated[ref.document] = None
                problems.append((ref.document, str(exc)))
        source = translated[ref.document]
        if source is not None:
            _graft(source, ref.target, into, at)

    for ref in refs:
        graft(ref, layer, ref.prim)
    prototypes = Sdf.Layer.CreateAnonymous(f"{_TAG}_prototypes.usda")
    for i, (prototype, prototype_refs) in enumerate(in_prototypes):
        root = Sdf.Path(f"/Prototype{i}")
        Sdf.CreatePrimInLayer(prototypes, root).specifier = Sdf.SpecifierDef
        for ref in prototype_refs:
            graft(ref, prototypes, root.AppendPath(ref.prim.MakeRelativePath(prototype.GetPath())))
        for instance in prototype.GetInstances():
            over = Sdf.CreatePrimInLayer(layer, instance.GetPath())
            over.referenceList.Prepend(Sdf.Reference(prototypes.identifier, root))
    _KEEP[session.identifier] = prototypes  # referenced by identifier only: keep the anonymous layer alive
    with _quiet():
        session.subLayerPaths.append(layer.identifier)
    return problems


_KEEP: dict[str, Sdf.Layer] = {}  # session layer -> its stage's prototype grafts


@contextmanager
def _quiet():
    """Recomposition repeats USD's warnings about the .mtlx arcs it cannot open: drop them (the rest pass)."""
    with Tf.DiagnosticTrap() as trap:
        yield
        trap.EraseMatching(lambda d: ".mtlx" in str(d.commentary).lower())


def _graft(source: Sdf.Layer, target: Sdf.Path, layer: Sdf.Layer, prim: Sdf.Path) -> None:
    """Merge the children of ``target`` in ``source`` under ``prim`` in ``layer``: a child not there yet is copied,
    one that is (several documents on one prim share ``Materials``) is merged into, a name both define (a
    material in two documents) keeps the first, the stronger arc's."""
    spec = source.GetPrimAtPath(target)
    if spec is None:
        return
    Sdf.CreatePrimInLayer(layer, prim)
    for child in spec.nameChildren:
        destination = prim.AppendChild(child.name)
        existing = layer.GetPrimAtPath(destination)
        if existing is None:
            Sdf.CopySpec(source, child.path, layer, destination)
        elif existing.typeName in ("", "Scope") and child.typeName in ("", "Scope"):
            _graft(source, child.path, layer, destination)


# ---- translation ----------------------------------------------------------------------------------------------
def translate(doc, document_path: str) -> Sdf.Layer:
    """The document's materials as UsdShade prims in a new anonymous layer, under ``/MaterialX/Materials``."""
    layer = Sdf.Layer.CreateAnonymous("mtlx.usda")
    folder = os.path.dirname(document_path)
    with Sdf.ChangeBlock():
        root = _def(layer, _ROOT, "Scope")
        materials = _def(layer, _ROOT.AppendChild(MATERIALS), "Scope")
        del root
        for material in doc.getMaterialNodes():
            path = materials.path.AppendChild(Tf.MakeValidIdentifier(material.getName()))
            if layer.GetPrimAtPath(path) is not None:
                continue
            _Translator(layer, doc, folder, path).material(material)
    return layer


def _def(layer: Sdf.Layer, path: Sdf.Path, type_name: str) -> Sdf.PrimSpec:
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = type_name
    return spec


class _Translator:
    """One material's network: its shader and every node and graph it reads, as prims under the material."""

    def __init__(self, layer: Sdf.Layer, doc, folder: str, path: Sdf.Path):
        self.layer, self.doc, self.folder, self.path = layer, doc, folder, path
        self.done: dict[str, Sdf.Path] = {}  # document-level node or graph name -> its prim

    def material(self, material) -> None:
        spec = _def(self.layer, self.path, "Material")
        shader_input = material.getInput("surfaceshader")
        node = shader_input.getConnectedNode() if shader_input is not None else None
        if node is None:
            return
        shader = self.node(node, self.path)
        out = Sdf.AttributeSpec(spec, MTLX_OUTPUT, _V.Token)
        out.connectionPathList.explicitItems = [shader.AppendProperty("outputs:out")]

    def node(self, node, scope: Sdf.Path) -> Sdf.Path:
        """The prim of a node (a document-level node once per material), translated with its inputs."""
        key = node.getNamePath()
        if key in self.done:
            return self.done[key]
        path = scope.AppendChild(Tf.MakeValidIdentifier(node.getName()))
        self.done[key] = path
        spec = _def(self.layer, path, "Shader")
        nodedef = node.getNodeDef()
        identifier = nodedef.getName() if nodedef is not None else f"ND_{node.getCategory()}_{node.getType()}"
        info = Sdf.AttributeSpec(spec, "info:id", _V.Token, Sdf.VariabilityUniform)
        info.default = identifier
        outputs = nodedef.getActiveOutputs() if nodedef is not None else []
        for output in outputs or [None]:
            name = output.getName() if output is not None else "out"
            kind = output.getType() if output is not None else node.getType()
            Sdf.AttributeSpec(spec, f"outputs:{name}", _SDF_TYPES.get(kind, _V.Token))
        for inp in node.getInputs():
            self.input(spec, inp, scope)
        return path

    def graph(self, graph) -> Sdf.Path:
        """A document-level node graph, copied under the material (as usdMtlx does)."""
        key = graph.getNamePath()
        if key in self.done:
            return self.done[key]
        path = self.path.AppendChild(Tf.MakeValidIdentifier(graph.getName()))
        self.done[key] = path
        spec = _def(self.layer, path, "NodeGraph")
        for inp in graph.getInputs():
            self.input(spec, inp, self.path)
        for output in graph.getOutputs():
            attr = Sdf.AttributeSpec(spec, f"outputs:{output.getName()}", _SDF_TYPES.get(output.getType(), _V.Token))
            source = graph.getNode(output.getNodeName()) if output.getNodeName() else None
            if source is not None:
                name = output.getOutputString() or "out"
                attr.connectionPathList.explicitItems = [self.node(source, path).AppendProperty(f"outputs:{name}")]
        return path

    def input(self, spec: Sdf.PrimSpec, inp, scope: Sdf.Path) -> None:
        """One input: a value, or a connection to a node in the same scope, a graph output or a graph input."""
        kind = inp.getType()
        attr = Sdf.AttributeSpec(spec, f"inputs:{inp.getName()}", _SDF_TYPES.get(kind, _V.Token))
        source = self._source(inp, scope)
        if source is not None:
            attr.connectionPathList.explicitItems = [source]
            return
        if not inp.hasValueString():
            return
        value = self._value(inp, kind)
        if value is not None:
            attr.default = value
        color_space = inp.getActiveColorSpace() if kind == "filename" else ""
        if color_space:
            attr.SetInfo("colorSpace", color_space)

    def _source(self, inp, scope: Sdf.Path) -> Sdf.Path | None:
        output = inp.getOutputString() or "out"
        if inp.getInterfaceName():
            return scope.AppendProperty(f"inputs:{inp.getInterfaceName()}")
        if inp.getNodeGraphString():
            graph = self.doc.getNodeGraph(inp.getNodeGraphString())
            if graph is None:
                return None
            return self.graph(graph).AppendProperty(f"outputs:{inp.getOutputString() or 'out'}")
        if inp.getNodeName():
            parent = inp.getParent().getParent()  # the node's scope: the document or a node graph
            node = parent.getNode(inp.getNodeName()) if parent is not None else None
            if node is None:
                return None
            return self.node(node, scope).AppendProperty(f"outputs:{output}")
        return None

    def _value(self, inp, kind: str):
        if kind == "filename":
            return Sdf.AssetPath(self._file(inp))
        try:
            value = inp.getValue()
        except Exception:
            return None
        if value is None:
            return None
        if hasattr(value, "asTuple"):
            flat = value.asTuple()
            if kind.startswith("matrix"):
                return None  # matrices feed nothing warp_ibl reads
            return tuple(float(v) for v in flat)
        return value

    def _file(self, inp) -> str:
        """A filename input made absolute; with ``fileprefix``, unless only the unprefixed file exists."""
        prefixed = inp.getResolvedValueString()
        plain = inp.getValueString()
        paths = [os.path.normpath(os.path.join(self.folder, p)) for p in (prefixed, plain)]
        return paths[1] if not os.path.exists(paths[0]) and os.path.exists(paths[1]) else paths[0]
