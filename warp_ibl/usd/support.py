"""What warp_ibl reads from a USD stage: one table, the single source of truth.

Each ``Feature`` row names a UsdGeom, UsdLux, UsdShade or custom-schema (warp_ibl's SDF prims) feature, its
status (``supported``; ``approximated``: rendered, but not exactly as the schema says; ``warned-and-skipped``:
left out with a warning) and a short note. A row whose ``warning`` is set is a *warning kind*: the loader
(``loader.py``, ``materials.py``) builds every warning it emits with ``warning(key, **fields)`` from that
template, and ``kind_of(line)`` maps a line of ``Scene.warnings`` back to its row. ``docs/usd_support.md``
holds ``markdown_tables()``; ``update_doc()`` rewrites that block in place and
``tests/test_docs.py`` checks that the two agree and that every warning the loader emits is a
``warned-and-skipped`` or ``approximated`` kind.

Sources for the behaviour stated: the UsdPreviewSurface spec (https://openusd.org/release/spec_usdpreviewsurface.html)
and its Sdr definitions in the usd-core wheel (``pxr/pluginfo/usdShaders/resources/shaders/shaderDefs.usda``, where
the loader takes unauthored inputs from), and the usdLux and usdGeom schemas in the same wheel
(``pxr/pluginfo/usdLux/resources/usdLux/schema.usda``, ``pxr/pluginfo/usdGeom/resources/usdGeom/schema.usda``).
"""

from __future__ import annotations

import re
import string
from dataclasses import dataclass
from pathlib import Path

from ..lights.default_env import MAX_ENVIRONMENT_WIDTH

SUPPORTED = "supported"
APPROXIMATED = "approximated"
SKIPPED = "warned-and-skipped"
STATUSES = (SUPPORTED, APPROXIMATED, SKIPPED)
FAMILIES = ("UsdGeom", "UsdLux", "UsdShade", "UsdRender", "custom")

# UsdPreviewSurface inputs the Material cannot express: reported (once per kind) when authored away from their
# defaults or connected, and ignored.
IGNORED_SURFACE_INPUTS = ("displacement",)

# Link targets the notes use (Markdown reference links, defined in docs/usd_support.md).
PREVIEW_SPEC = "[UsdPreviewSurface spec][preview-spec]"
LUX_SCHEMA = "[usdLux schema][lux-schema]"
GEOM_SCHEMA = "[usdGeom schema][geom-schema]"


@dataclass(frozen=True)
class Feature:
    key: str  # stable identifier (for warning kinds: what ``warning()`` takes)
    family: str  # one of FAMILIES
    feature: str  # what a stage author writes (Markdown)
    status: str  # one of STATUSES
    note: str  # what warp_ibl does (Markdown)
    warning: str = ""  # for a warning kind: the ``str.format`` template of the text before ": <prims>"


def _f(key, family, feature, status, note, warning=""):
    return Feature(key, family, feature, status, note, warning)


G, L, S, R, C = FAMILIES
# fmt: off
FEATURES: tuple[Feature, ...] = (
    # ---- UsdGeom ------------------------------------------------------------------------------------------------
    _f("up-axis", G, "stage `upAxis` Y or Z", SUPPORTED,
       "a Z-up stage is rotated to Y-up by -90 degrees about X (every world matrix, camera and dome included)"),
    _f("xform", G, "`Xformable` ops, `resetXformStack`", SUPPORTED,
       "world matrices from `UsdGeom.XformCache` at the time code read (`load_scene(..., time=)`, else the stage's "
       "start time code); a transform that is not finite raises `SceneError`"),
    _f("time-samples", G, "time-sampled attributes", SUPPORTED,
       "every value (transforms, points, normals, gprim and SDF parameters, camera, dome and material inputs) is "
       "read at `time=`, else at the stage's `startTimeCode` (0 when unauthored); before the first sample USD holds "
       "it; a `time` that is not a finite number raises `SceneError`"),
    _f("motion", G, "time samples over the shutter, `velocities`, `accelerations`", APPROXIMATED,
       "the stage is read at one time code: no motion blur (no warning)"),
    _f("visibility", G, "`visibility`, `purpose`", SUPPORTED,
       "invisible prims and `guide`/`proxy` purposes are skipped with their subtree; inactive prims are not composed"),
    _f("singular-transform", G, "gprims with a singular (zero-scale) world transform", SKIPPED,
       "the renderer inverts every object matrix", "prims with a singular (zero-scale) transform skipped"),
    _f("camera", G, "`Camera` (perspective)", SUPPORTED,
       "the first in traversal order, or `camera=`: `focalLength`, apertures and aperture offsets, `clippingRange` "
       "(fallback (1, 1000000)), world matrix; the aperture is conformed to the image by expanding it (UsdRender's "
       "`expandAperture`); no camera: the renderer frames the scene's bounds. A clipping range that is not "
       "0 <= near < far, or a singular (zero-scale) world transform, raises `SceneError`"),
    _f("camera-unread", G, "`Camera` `clippingPlanes`, `shutter:*`, `exposure*`", APPROXIMATED,
       f"not read (no warning): no extra clipping planes, and the image scale is 1, what the exposure fallbacks give "
       f"({GEOM_SCHEMA})"),
    _f("orthographic", G, "`Camera` `projection = \"orthographic\"`", APPROXIMATED,
       "rendered as a perspective camera", "orthographic camera rendered as perspective"),
    _f("depth-of-field", G, "`Camera` `fStop` > 0 (depth of field)", SKIPPED,
       "pinhole camera", "depth of field (fStop) ignored: pinhole camera"),
    _f("mesh", G, "`Mesh`", SUPPORTED,
       "n-gons fan-triangulated, `holeIndices` removed, `orientation = \"leftHanded\"` winding reversed; "
       "`primvars:normals` > `normals` > faceted for `subdivisionScheme` `none` and `bilinear` (UsdGeomMesh: a "
       "polygonal mesh without normals is rendered faceted), angle-weighted smooth normals for subdivision "
       "surfaces; st from the material's primvar reader, else "
       "`st`, `st0`, `UVMap`; any interpolation, indexed or not; bad data (NaN points, indices out of range, counts "
       "that do not add up, primvars of the wrong size) raises `SceneError`"),
    _f("mesh-subsets", G, "`GeomSubset` (face) with its own material binding", SUPPORTED,
       "per-triangle materials (`TriangleMesh.triangle_materials`)"),
    _f("degenerate-faces", G, "`Mesh` faces with fewer than 3 vertices", SKIPPED,
       "the other faces are kept", "faces with fewer than 3 vertices skipped"),
    _f("empty-mesh", G, "`Mesh` without a triangle", SKIPPED, "", "empty meshes skipped"),
    _f("subdivision", G, "`Mesh` `subdivisionScheme` `catmullClark` (the fallback) or `loop`",
       APPROXIMATED, "not subdivided: the cage is rendered with smooth normals",
       "subdivision ({scheme}) not applied: cage rendered with smooth normals"),
    _f("implicit", G, "`Sphere`, `Cube`, `Cylinder`, `Cone`, `Capsule`, `Plane`", SUPPORTED,
       "exact ray-surface solutions with the schema's attributes and `axis` (a negative size, an `axis` other than "
       "`X`, `Y`, `Z` or a value that is not a number raises `SceneError`)"),
    _f("implicit-1", G, "`Cylinder_1`, `Capsule_1` with `radiusTop` = `radiusBottom`", SUPPORTED,
       "as `Cylinder` / `Capsule`"),
    _f("unequal-radii", G, "`Cylinder_1`, `Capsule_1` with `radiusTop` != `radiusBottom`", SKIPPED, "",
       "{type} with radiusTop != radiusBottom unsupported"),
    _f("zero-size", G, "implicit gprims of zero size", SKIPPED, "", "zero-size shapes skipped"),
    _f("instancing", G, "instanceable prims (scene-graph instancing)", SUPPORTED,
       "one `TriangleMesh` per prototype mesh, one `MeshInstance` per placement"),
    _f("point-instancer", G, "`PointInstancer`", SUPPORTED,
       "`protoIndices`, `positions`, `orientations` / `orientationsf`, `scales`, `invisibleIds`; prototypes may "
       "hold meshes, implicit gprims, SDF solids and further instancers (a prototype that contains the instancer "
       "itself raises `SceneError`)"),
    _f("missing-prototype", G, "`PointInstancer` prototype target that does not exist", SKIPPED,
       "its instances are skipped", "PointInstancer prototype not found (its instances skipped)"),
    _f("basis-curves", G, "`BasisCurves`", SUPPORTED,
       "rendered as exact tubes (SDF solids): `linear`, or `cubic` with `bezier`, `bspline`, `catmullRom` basis; "
       "`nonperiodic`, `periodic`, `pinned` wrap; `widths` are diameters (constant, one per curve, or one per "
       f"vertex). A type, basis or wrap outside the {GEOM_SCHEMA}'s allowed tokens raises `SceneError`"),
    _f("curve-widths", G, "`BasisCurves` `widths` of another count (`varying`), `normals` (ribbons)", APPROXIMATED,
       "no warning: such widths become their mean, and curves are always round tubes (`normals` are not read)"),
    _f("unsupported-gprim", G, "other gprims: `Points`, `NurbsPatch`, `NurbsCurves`, `HermiteCurves`, `TetMesh`, "
       "`UsdVol` volumes", SKIPPED, "", "unsupported {type} ignored"),
    _f("skel-skinning", G, "UsdSkel skinning (`SkelRoot`, `Skeleton`, `SkelAnimation`, `SkelBindingAPI`)",
       SUPPORTED,
       "through usd-core's UsdSkel API (`UsdSkel.Cache`, `SkinningQuery.ComputeSkinnedPoints`, linear or "
       "dual-quaternion as authored, `UsdSkel.SkinNormals` for vertex normals, `ComputeSkinnedTransform` for rigid "
       "deformation) at the time code read; posed points lie in the skeleton's frame (the mesh's own xformOps do "
       "not apply, as the UsdSkel spec says); other normals are replaced by smooth normals of the posed points"),
    _f("skel-blendshapes", G, "UsdSkel blend shapes (`skel:blendShapes`)", SKIPPED,
       "the mesh is skinned without its blend shapes", "UsdSkel blend shapes not applied"),
    _f("skel", G, "UsdSkel skinning inside a `PointInstancer` prototype", APPROXIMATED,
       "meshes at their rest pose", "UsdSkel skinning not applied (meshes at their rest pose)"),
    # ---- UsdLux -------------------------------------------------------------------------------------------------
    _f("dome", L, "`DomeLight`", SUPPORTED,
       f"the lat-long environment: `inputs:texture:file` resolved against the layer that authored it (inside a "
       f"`.usdz` too, read through USD's asset resolver), radiance "
       f"scale = `intensity` * 2^`exposure` * `color`, the dome's rotation; +Y is the top pole and u = 0.5 looks "
       f"down +Z, the OpenEXR lat-long convention the {LUX_SCHEMA} quotes; no texture: a uniform dome. An image "
       f"that cannot be read or is wider than {MAX_ENVIRONMENT_WIDTH} texels (the renderer's limit) raises "
       f"`SceneError`"),
    _f("dome-1", L, "`DomeLight_1` `poleAxis`", SUPPORTED,
       f"`Y`, `Z`, and `scene` (the stage's up axis), as the {LUX_SCHEMA} defines them"),
    _f("dome-unread", L, "`inputs:diffuse`, `inputs:specular`, `inputs:normalize`, `portals`, `guideRadius`, "
       "`ShadowAPI`, `ShapingAPI` on a dome", APPROXIMATED,
       "not read (no warning): the multipliers act as 1 (they are non-physical controls); portals only guide "
       "sampling and the dome is importance-sampled from its own texels"),
    _f("extra-dome", L, "more than one dome light", SKIPPED, "the first in traversal order lights the scene",
       "more than one DomeLight: only the first is used"),
    _f("dome-format", L, "`inputs:texture:format` `mirroredBall`, `angular`, `cubeMapVerticalCross`", APPROXIMATED,
       "the image is read as lat-long (`automatic` and `latlong` are exact)",
       "DomeLight texture format {format} unsupported: read as latlong"),
    _f("dome-texture-missing", L, "`inputs:texture:file` that does not resolve", SKIPPED,
       "the stage is lit by the built-in sky instead (the render goes on)",
       "DomeLight texture {file!r} not found (looked for {looked}, authored in {layer}, attribute "
       "inputs:texture:file): lit by the default environment instead"),
    _f("color-temperature", L, "`enableColorTemperature` on the dome", SKIPPED, "`color` alone tints the dome",
       "DomeLight colour temperature ignored"),
    _f("dome-in-prototype", L, "a dome light inside a `PointInstancer` prototype", SKIPPED, "",
       "DomeLight inside a PointInstancer prototype ignored"),
    _f("lights", L, "`DistantLight`, `SphereLight`, `RectLight`, `DiskLight`, `CylinderLight`", SUPPORTED,
       f"`intensity`, `exposure`, `color`, `enableColorTemperature` / `colorTemperature` (blackbody, white at "
       f"6500 K), `normalize` (divide by the world-space area; a distant light by pi sin^2(angle / 2)), the "
       f"transform and visibility, under the `inputs:` names or the older unprefixed ones. Distant: `angle` (the "
       f"sun's disk, a delta light at 0); sphere: `radius`, `treatAsPoint` (a point light with the irradiance of "
       f"its sphere); rect: `width`, `height`, `texture:file` (inside a `.usdz` too); disk: `radius`; cylinder: "
       f"`length`, `radius` (`treatAsLine`, a hint the {LUX_SCHEMA} lets renderers disregard, is not read). Rect "
       f"and disk emit along local -Z from one side; area lights are opaque emitters seen by the camera and by "
       f"reflections. A negative size raises `SceneError`"),
    _f("light-shaping", L, "`ShapingAPI` (cone angle and softness, focus, IES profiles)", SKIPPED,
       "the light emits as if unshaped", "ShapingAPI not modelled (the light emits unshaped)"),
    _f("light-shadow-off", L, "`ShadowAPI` with `shadow:enable` false", SKIPPED,
       "the light's shadows are cast anyway", "ShadowAPI shadow:enable false not modelled (shadows are cast)"),
    _f("light-linking", L, "light and shadow linking (`collection:lightLink`, `collection:shadowLink`) that "
       "exclude anything", SKIPPED, "every light lights everything",
       "light linking not modelled (the light lights everything)"),
    _f("light-multipliers", L, "`inputs:diffuse`, `inputs:specular` other than 1", SKIPPED,
       "non-physical controls, read as 1", "light diffuse/specular multipliers not modelled (read as 1)"),
    _f("light-filters", L, "`light:filters`", SKIPPED, "", "light filters not modelled"),
    _f("light-in-prototype", L, "a light inside a `PointInstancer` prototype", SKIPPED, "",
       "light inside a PointInstancer prototype ignored"),
    _f("unsupported-light", L, "`GeometryLight`, `PortalLight`, `PluginLight`, `LightAPI` on other prims (mesh "
       "lights)", SKIPPED,
       "the light is ignored; a mesh light's geometry is still rendered, without emission (emissive surfaces come "
       "from `emissiveColor`)", "unsupported light {type} ignored"),
    # ---- UsdShade -----------------------------------------------------------------------------------------------
    _f("mtlx-references", S, "references and payloads to MaterialX documents (`.mtlx`)", SUPPORTED,
       "usd-core has no MaterialX file-format plugin, so warp_ibl composes them itself: each document is read with "
       "the `materialx` package and translated into UsdShade prims laid out as usdMtlx does "
       "(`/MaterialX/Materials/<material>`, the arc's target mapped onto the referencing prim), in an anonymous "
       "sublayer of the session layer; arcs inside instanced prototypes through a reference on each instance (see "
       "[materials.md](materials.md#materialx))"),
    _f("mtlx-unreadable", S, "a referenced `.mtlx` document that is missing or does not parse", SKIPPED,
       "its materials are absent: the gprims bound to them fall back to `displayColor` or the default grey",
       "MaterialX document unreadable ({problem}; its materials use the default surface)"),
    _f("mtlx-surface", S, "MaterialX surfaces `ND_standard_surface_surfaceshader`, "
       "`ND_open_pbr_surface_surfaceshader`, `ND_UsdPreviewSurface_surfaceshader` (through `outputs:mtlx:surface` "
       "or the universal output)", SUPPORTED,
       "mapped onto the UsdPreviewSurface BSDF, exact or approximated input by input as "
       "[materials.md](materials.md#materialx) lists; unauthored inputs take the MaterialX node definitions' defaults"),
    _f("mtlx-graph", S, "MaterialX node graphs: `image`, `tiledimage`, `UsdUVTexture`, `texcoord`, `geompropvalue`, "
       "`UsdPrimvarReader`, `place2d`, `UsdTransform2d`, `constant`, `dot`, `convert`, `extract`, `combine2/3/4`, "
       "`multiply`, `add`, `subtract`, `divide`, `mix`, `invert`, `normalmap`", SUPPORTED,
       "reduced to one texture lookup (with per-channel scale and bias, wrap modes, an affine uv map) or a constant "
       "per input"),
    _f("mtlx-node", S, "other MaterialX nodes (noise, procedural patterns, ...) and texture coordinates they make",
       SKIPPED, "the surface input they feed takes its node-definition default",
       "MaterialX node {node} unsupported (the input's default used)"),
    _f("mtlx-two-textures", S, "MaterialX networks that combine two textures in one input (`multiply`, `mix`, "
       "`divide`, `combine` of two images)", APPROXIMATED,
       "the first texture is looked up, the second is read as its mean value",
       "two MaterialX textures combined by {op}: the second read as its mean"),
    _f("mtlx-input-ignored", S, "MaterialX surface inputs the BSDF does not model (sheen / fuzz, thin film, "
       "anisotropy, transmission colour and depth, coat IOR and normal, diffuse roughness, ...; subsurface is "
       "approximated by a diffuse lobe of its colour, without a warning)", APPROXIMATED,
       "reported when connected or authored away from their defaults, and ignored",
       "MaterialX input {input} not modelled (ignored)"),
    _f("mtlx-texture-mean", S, "a texture on a MaterialX input that takes a constant (`specular_IOR`, `transmission`, "
       "`thin_walled`, `specular_color`, ...)", APPROXIMATED,
       "the texture's mean value is used", "texture on MaterialX input {input} read as its mean"),
    _f("mtlx-channels", S, "a MaterialX colour input fed by a swizzle of texture channels other than rgb",
       APPROXIMATED, "the texture's rgb is used", "MaterialX colour input {input} from reordered channels: rgb used"),
    _f("binding", S, "material binding", SUPPORTED,
       "`ComputeBoundMaterial` with the `full` purpose, falling back to all-purpose; inherited and collection "
       "bindings"),
    _f("display-color", S, "gprims without a usable material", SUPPORTED,
       "a material from `primvars:displayColor`, else the default grey (`Scene.materials[0]`)"),
    _f("preview-surface", S, "`UsdPreviewSurface` `diffuseColor`, `roughness`, `metallic`, `useSpecularWorkflow`, "
       "`specularColor`, `ior`, `emissiveColor`", SUPPORTED,
       f"one `Material` per USD material; unauthored inputs take the Sdr node definition's defaults, as the "
       f"{PREVIEW_SPEC} gives them; `diffuseColor`, `roughness` and `metallic` may be textured; an `ior` <= 0 "
       f"raises `SceneError` (see [design.md](design.md#materials) for the BSDFs)"),
    _f("clearcoat", S, "`UsdPreviewSurface` `clearcoat`, `clearcoatRoughness`", APPROXIMATED,
       "a white GGX coat lobe (IOR 1.5: F0 = 0.04, Schlick Fresnel) of weight `clearcoat` and roughness "
       "`clearcoatRoughness` over the base, which is attenuated by 1 - clearcoat F(cos): energy-bounded, one "
       "bounce, not a layered simulation ([materials.md](materials.md#clear-coat)); glass ignores it"),
    _f("opacity", S, "`UsdPreviewSurface` `opacity`, `opacityThreshold`", SUPPORTED,
       "coverage, in every ray query (shadow rays too): with `opacityThreshold` > 0 an alpha-tested cut-out "
       "(opacity < threshold: no surface, else opaque, as the spec says), else stochastic transparency (a surface "
       "30% opaque lets 70% of paths through unchanged, without refraction); `opacity` may be textured; "
       "`opacityMode` is not read (see [materials.md](materials.md); glass is MaterialX `transmission`)"),
    _f("normal-map", S, "`UsdPreviewSurface` `normal` from a `UsdUVTexture`", SUPPORTED,
       "a tangent-space normal map after the texture's `scale` and `bias`; tangents from the uv layout (one per "
       "triangle), on meshes only (implicit shapes and SDF solids keep their normals); directions the mapped "
       "normal would send through the surface are absorbed (no light leaks)"),
    _f("normal-map-on-shape", S, "a normal map on a gprim that is not a mesh (`Sphere`, `Cube`, `Cylinder`, ..., SDF "
       "solids)", SKIPPED, "the shape keeps its own normals (its parametric uvs carry no tangent frame); the "
       "warning names the gprim and the material", "normal map on an implicit gprim ignored (its own normals used)"),
    _f("occlusion", S, "`UsdPreviewSurface` `occlusion`", SUPPORTED,
       f"not read: the path tracer computes occlusion itself (\"pathtracers will likely choose to ignore it\", "
       f"{PREVIEW_SPEC})"),
    _f("surface-input-ignored", S, ", ".join(f"`{n}`" for n in IGNORED_SURFACE_INPUTS), SKIPPED,
       "reported when connected or authored away from the default", "UsdPreviewSurface inputs:{name} unsupported "
       "(ignored)"),
    _f("clamped", S, "inputs outside their range (`diffuseColor`, `specularColor`, `roughness`, `metallic`, "
       "`opacity` outside [0, 1], a negative `emissiveColor`)", APPROXIMATED,
       "clamped (`ior` is clamped to [1.0001, 4] silently)",
       "inputs:{name} outside [{lo}, {hi}] clamped"),
    _f("texture", S, "`UsdUVTexture`", SUPPORTED,
       "`file` (read once per decoding, through USD's asset resolver: textures inside `.usdz` packages too; "
       "8/16/32-bit, grey, grey + alpha, RGB(A) and CMYK images, decoded by OpenImageIO), `st`, `sourceColorSpace` "
       "`sRGB`/`raw`/`auto` (auto: the `file` attribute's `colorSpace` metadata, e.g. `ACEScg`, converted to linear "
       "Rec.709 by OpenImageIO's colour management; without it 8-bit RGB(A) files are sRGB, float, 16-bit and "
       "single-channel files raw, as in Hydra), `scale`, `bias`, `fallback`, `wrapS`/`wrapT` (`repeat`, `mirror`, "
       "`clamp`, `black`; `useMetadata`, the fallback: the file's `wrapS`/`wrapT` or OpenImageIO `wrapmodes` "
       "metadata, else `black`, as the spec says), outputs `r`/`g`/`b`/`a`/`rgb` on `diffuseColor`, "
       "`emissiveColor`, `roughness`, `metallic`, `opacity`, `normal`, `clearcoat`, `clearcoatRoughness`; bilinear "
       "lookups, st = (0, 0) at the image's bottom-left"),
    _f("texture-wrap", S, "`UsdUVTexture` `wrapS`, `wrapT` with an unknown token", APPROXIMATED,
       "read as `useMetadata` (the file's wrap metadata, else `black`), as Hydra does",
       "texture wrap mode {mode!r} unknown (useMetadata used)"),
    _f("texture-missing", S, "`UsdUVTexture` `file` that does not resolve or cannot be read (missing, empty, corrupt, "
       "truncated or unsupported; an unknown `colorSpace`)", SKIPPED,
       "the `fallback` value is used and the render goes on; the warning names the texture prim, the surface input it "
       "feeds, the file, the reason and the layer that authored `inputs:file`",
       "texture file {problem} (UsdUVTexture fallback used)"),
    _f("udim", S, "UDIM textures (`<UDIM>` in `file`)", SKIPPED, "the `fallback` value is used",
       "UDIM textures unsupported (UsdUVTexture fallback used)"),
    _f("texture-on-input", S, "a texture on `specularColor`, `ior`, `useSpecularWorkflow`, `opacityThreshold`",
       APPROXIMATED, "the texture's mean value is used",
       "texture on {input} unsupported (its mean value used)"),
    _f("colour-from-channel", S, "a colour input connected to a texture's `r`, `g`, `b` or `a`", APPROXIMATED,
       "the texture's `rgb` is used", "colour input {input} connected to a single texture channel: rgb used"),
    _f("scalar-from-rgb", S, "a scalar input connected to a texture's `rgb`", APPROXIMATED,
       "the `r` channel is used", "scalar input {input} connected to a texture's rgb: its r channel used"),
    _f("primvar-reader", S, "`UsdPrimvarReader_*` feeding an input", SUPPORTED,
       "the gprim's constant primvar value (its `fallback` when the gprim lacks it), one `Material` per distinct "
       "value; as st of a texture, the primvar the mesh's st are read from"),
    _f("varying-primvar", S, "`UsdPrimvarReader_*` reading a non-constant primvar", APPROXIMATED,
       "its first value is used for the whole gprim",
       "varying primvars:{name} read as a constant (first value) by the material"),
    _f("transform2d", S, "`UsdTransform2d` between a `UsdPrimvarReader_float2` (any `varname`) and a texture's `st`",
       SUPPORTED, "`rotation` (degrees, counter-clockwise), `scale`, `translation` applied as the spec orders them: "
       "scale, rotate, translate; the mesh's uvs come from the reader's `varname`"),
    _f("shader-feeding", S, "other shaders connected to a `UsdPreviewSurface` input", SKIPPED,
       "the input's default is used", "shader {shader} feeding UsdPreviewSurface unsupported (default used)"),
    _f("surface-shader", S, "surface shaders other than `UsdPreviewSurface` and the MaterialX surfaces above (MDL, "
       "`ND_gltf_pbr_surfaceshader`, ...)", SKIPPED,
       "the gprim falls back to `displayColor` or the default grey", "unsupported surface shader {shader} (default "
       "material used)"),
    _f("no-surface", S, "materials whose universal `outputs:surface` is not connected (only `outputs:mdl:surface`, "
       "...)", SKIPPED,
       "the gprim falls back to `displayColor` or the default grey",
       "material without a UsdPreviewSurface surface (outputs: {outputs}; default material used)"),
    # ---- UsdRender ----------------------------------------------------------------------------------------------
    _f("render-settings", R, "`RenderSettings` `resolution`, `pixelAspectRatio`, `camera`; its first `RenderProduct`'s "
       "`productName`", SUPPORTED,
       "the prim `--render-settings` / `render_settings=` names, else the stage's `renderSettingsPrimPath`, else "
       "the stage's only one; the product's own authored `resolution`, `pixelAspectRatio` and `camera` override the "
       "settings'; the command line and the Python keywords override both; `productName` is the default output"),
    _f("render-settings-unread", R, "`aspectRatioConformPolicy`, `dataWindowNDC`, `RenderVar`s, "
       "`includedPurposes`, `materialBindingPurposes`, `disable*`, `instantaneousShutter`", APPROXIMATED,
       "not read (no warning): the aperture is always expanded (the policy's fallback), the whole window is "
       "rendered, the outputs are the beauty and `--aovs`"),
    _f("render-settings-choice", R, "several `RenderSettings` prims and no `renderSettingsPrimPath`", SKIPPED,
       "none is used; `--render-settings PATH` picks one", "several RenderSettings prims and none chosen: none used"),
    _f("variants", R, "variant selections (`--variant set=selection`, `/Prim{set=selection}`)", SUPPORTED,
       "authored in the session layer before the stage is read: on the named prim, else on every prim with that "
       "set; a set no prim has or a selection it does not offer raises `SceneError`"),
    _f("frames", R, "animation: `--frames START:END[:STEP]`, `--frame N`, `frames=`", SUPPORTED,
       "each frame is the stage read at that time code; between frames only what changed is uploaded again "
       "(meshes refit their BVHs, `wp.Mesh.refit`), no kernel recompiles while the scene's structure stays the same "
       "(docs/animation.md)"),
    # ---- custom: warp_ibl's SDF schema and unknown types --------------------------------------------------------
    _f("sdf-primitives", C, "`WarpIblSphere`, `WarpIblBox`, `WarpIblTorus`, `WarpIblPlane`, `WarpIblCone`, "
       "`WarpIblCapsule`, `WarpIblCylinder`", SUPPORTED,
       "exact signed distance fields, sphere-traced; every attribute has a schema fallback"),
    _f("sdf-curve", C, "`WarpIblCurve`", SUPPORTED,
       "a degree-2 or 3 B-spline as an exact tube (`mode = \"tube\"`) or a chain of smoothly united spheres "
       "(`\"spheres\"`, at most 4096: a longer chain raises `SceneError`)"),
    _f("sdf-operations", C, "`WarpIblUnion`, `WarpIblSubtraction`, `WarpIblIntersection`", SUPPORTED,
       "hard or smooth (`smoothness` k); child prims are the operands; bad CSG (no operand, a gprim operand, an "
       "unknown `WarpIbl*` type, a bad axis, degree or mode, a negative size) raises `SceneError`"),
    _f("unknown-type", C, "prims of a type no loaded schema defines", SKIPPED, "",
       "unknown prim type {type} ignored"),
)
# fmt: on

BY_KEY: dict[str, Feature] = {f.key: f for f in FEATURES}
WARNING_KINDS: dict[str, Feature] = {f.key: f for f in FEATURES if f.warning}

# Fields that hold one token (a type name, a scheme): matched without spaces, so "unsupported {type} ignored"
# never claims "unsupported light RectLight ignored".
_TOKEN_FIELDS = {"type", "scheme", "format", "name"}


def warning(key: str, **fields) -> str:
    """The text of warning kind ``key`` (the loader adds ": <prims>" once per kind)."""
    return WARNING_KINDS[key].warning.format(**fields)


def _pattern(template: str) -> re.Pattern:
    parts = []
    for literal, field, _spec, _conversion in string.Formatter().parse(template):
        parts.append(re.escape(literal))
        if field is not None:
            parts.append(r"\S+?" if field in _TOKEN_FIELDS else ".+?")
    return re.compile("".join(parts) + r": .+", re.DOTALL)


_PATTERNS = {key: _pattern(f.warning) for key, f in WARNING_KINDS.items()}


def kinds_of(line: str) -> list[Feature]:
    """Every warning kind whose template matches a line of ``Scene.warnings`` (exactly one for the loader's)."""
    return [WARNING_KINDS[key] for key, p in _PATTERNS.items() if p.fullmatch(line)]


def kind_of(line: str) -> Feature | None:
    """The warning kind of a line of ``Scene.warnings``; None when no (or more than one) template matches."""
    found = kinds_of(line)
    return found[0] if len(found) == 1 else None


# ---- the Markdown in docs/usd_support.md -----------------------------------------------------------------------
BEGIN = "<!-- support table: generated by warp_ibl.usd.support.update_doc(), do not edit by hand -->"
END = "<!-- end of support table -->"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _shown(template: str) -> str:
    """A warning template as the doc shows it: in code, each field as {name} (quoted where the loader quotes it)."""
    parts = []
    for literal, field, _spec, conversion in string.Formatter().parse(template):
        parts.append(literal)
        if field is not None:
            parts.append(f"'{{{field}}}'" if conversion == "r" else f"{{{field}}}")
    return f"`{''.join(parts)}`"


def markdown_tables() -> str:
    """The support tables, one per schema family, as Markdown (what docs/usd_support.md holds between BEGIN/END)."""
    out = [BEGIN]
    for family in FAMILIES:
        out += ["", f"### {family}", "", "| feature | status | what warp_ibl does | warning |", "|---|---|---|---|"]
        for f in FEATURES:
            if f.family == family:
                warn = f"`{f.key}`: {_cell(_shown(f.warning))}" if f.warning else ""
                out.append(f"| {_cell(f.feature)} | {f.status} | {_cell(f.note)} | {warn} |")
    out += ["", END]
    return "\n".join(out)


def doc_block(text: str) -> str:
    """The generated block of a document (BEGIN to END inclusive); ValueError when it has none."""
    start, end = text.index(BEGIN), text.index(END)
    return text[start : end + len(END)]


DOC = Path(__file__).resolve().parents[2] / "docs" / "usd_support.md"


def update_doc(path: str | Path = DOC) -> bool:
    """Rewrite the generated block of ``path`` (docs/usd_support.md) from the table; True when the file changed.

    Run ``python -c "import warp_ibl.usd.support as s; s.update_doc()"`` after editing ``FEATURES``.
    """
    path = Path(path)
    text = path.read_text()
    new = text.replace(doc_block(text), markdown_tables())
    if new != text:
        path.write_text(new)
    return new != text
