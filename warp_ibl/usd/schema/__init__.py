"""warp_ibl's codeless USD schema for SDF/CSG prims (WarpIblSphere, WarpIblUnion, ...).

``register()`` must run before anything touches ``Usd.SchemaRegistry`` (opening a stage does): usd-core
builds the registry once, and plugins registered afterwards are silently ignored (their prims then read
with no fallbacks and a custom Xformable's xformOps are not applied). The USD loader calls it at import.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCHEMA_DIR = Path(__file__).resolve().parent

#: Every concrete prim type the schema defines (the prim's ``GetTypeName()``).
PRIMITIVE_TYPES = (
    "WarpIblSphere",
    "WarpIblBox",
    "WarpIblTorus",
    "WarpIblPlane",
    "WarpIblCone",
    "WarpIblCapsule",
    "WarpIblCylinder",
    "WarpIblCurve",
)
OPERATION_TYPES = ("WarpIblUnion", "WarpIblSubtraction", "WarpIblIntersection")
PRIM_TYPES = PRIMITIVE_TYPES + OPERATION_TYPES

_registered: bool | None = None


def register() -> bool:
    """Register the plugin with USD (idempotent). Returns True when the schema types are known to USD.

    Returns False (and warns) when the registry was built before this call: the prims still open, but
    without fallbacks; import warp_ibl.usd before opening any stage to avoid it.
    """
    global _registered
    if _registered is not None:
        return _registered
    from pxr import Plug, Usd

    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
    prim_def = Usd.SchemaRegistry().FindConcretePrimDefinition("WarpIblSphere")
    _registered = prim_def is not None
    if not _registered:
        import warnings

        warnings.warn(
            "warp_ibl SDF schema registered after Usd.SchemaRegistry was built: its fallbacks are unavailable "
            "(import warp_ibl.usd before any pxr.Usd use)",
            RuntimeWarning,
            stacklevel=2,
        )
    return _registered


def regenerate() -> None:
    """Regenerate ``generatedSchema.usda`` and ``plugInfo.json`` from ``schema.usda`` (needs jinja2).

    usdGenSchema leaves ``@PLUG_INFO_*@`` placeholders for a CMake build; a codeless schema shipped as
    package data needs LibraryPath "" (no C++ library), ResourcePath "." and Root "." (this folder).
    """
    subprocess.run(
        [sys.executable, "-m", "pxr.Usd.usdGenSchema", "schema.usda", "."],
        cwd=SCHEMA_DIR,
        check=True,
    )
    info = SCHEMA_DIR / "plugInfo.json"
    text = info.read_text()
    for key, value in (("LIBRARY_PATH", ""), ("RESOURCE_PATH", "."), ("ROOT", ".")):
        text = text.replace(f"@PLUG_INFO_{key}@", value)
    # usdGenSchema writes a leading comment; USD's plugInfo reader accepts '#' comments, json does not.
    json.loads("\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#")))
    info.write_text(text)
