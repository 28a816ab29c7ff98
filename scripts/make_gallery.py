"""Renders every asset in ../shared/usd_assets small and writes docs/gallery.md with each render beside the
asset's own screenshot(s) (docs/gallery/*.png, kept small: 256 px, palette PNGs).

Each asset is rendered by the command line a user would type (``python -m warp_ibl render STAGE --spp N --width W
--height W``), so the exit status and the warnings in the gallery are the real ones. Not run by the tests:

    python scripts/make_gallery.py [--spp 32] [--size 256] [--only NAME ...] [--assets DIR]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from PIL import Image

import warp_ibl.usd  # noqa: F401  (registers warp_ibl's schema before pxr.Usd is used here)

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT.parent / "shared" / "usd_assets"
OUT = ROOT / "docs" / "gallery"
DOC = ROOT / "docs" / "gallery.md"
PALETTE = 192  # colours of a gallery PNG


@dataclass
class Entry:
    name: str  # slug of the PNGs
    stage: str  # relative to ASSETS
    shots: list[str] = field(default_factory=list)  # reference screenshots, relative to ASSETS
    variants: list[str] = field(default_factory=list)  # --variant SET=SELECTION
    note: str = ""


SSB = "StandardShaderBall/standard_shader_ball_scene.usda"
SSB_MEDIA = "StandardShaderBall/media/example_materials"
BRASS = "MaterialXTest/screenshots/basicTextured_brasstiled.png"
NORMALS = "NormalsTextureBiasAndScale/NormalsTextureBiasAndScale"
TEXCOORD = "TextureCoordinateTest/screenshot/screenshot.png"
ENTRIES = [
    Entry("alpha_blend_mode", "AlphaBlendModeTest/AlphaBlendModeTest.usd",
          ["AlphaBlendModeTest/screenshots/20220603-usdview.png", "AlphaBlendModeTest/screenshots/gltf-reference.jpg"]),
    Entry("mtlx_basic", "MaterialXTest/basic.usda", ["MaterialXTest/screenshots/basic.png"]),
    Entry("mtlx_basic_flatten", "MaterialXTest/basic_flatten.usda", ["MaterialXTest/screenshots/basic.png"]),
    Entry("mtlx_textured", "MaterialXTest/basicTextured.usda", [BRASS],
          note="brass_color.jpg is absent from the shared copy: the coat colour is the image node's default, black"),
    Entry("mtlx_textured_plastic", "MaterialXTest/basicTextured.usda",
          ["MaterialXTest/screenshots/basicTextured_plastic.png"], ["materialvariants=Plastic"]),
    Entry("mtlx_textured_flatten", "MaterialXTest/basicTextured_flatten.usda", [BRASS]),
    Entry("normals_bias_scale", f"{NORMALS}.usda", ["NormalsTextureBiasAndScale/screenshots/crn_usdview.png"]),
    Entry("normals_bias_scale_usdz", f"{NORMALS}.usdz", ["NormalsTextureBiasAndScale/screenshots/crn_usdview.png"]),
    Entry("roughness", "RoughnessTest/RoughnessTest.usdz", ["RoughnessTest/screenshots/usdview-20.08.png"]),
    Entry("shader_ball", SSB, ["StandardShaderBall/thumbnails/standard_shader_ball_scene.png"]),
    Entry("shader_ball_mtlx_gold", SSB, [f"{SSB_MEDIA}/mtlx_gold.jpg"],
          ["example_material=mtlx_gold", "material_model=standard_surface"]),
    Entry("shader_ball_mtlx_glass", SSB, [f"{SSB_MEDIA}/mtlx_glass.jpg"],
          ["example_material=mtlx_glass", "material_model=OpenPBRSurface"],
          note="the stage has no DomeLight (five RectLights light it) and its ground texture is absent from the "
          "shared copy: the smooth glass refracts dark surroundings where the reference shows a lit studio"),
    Entry("shader_ball_mtlx_bubblegum", SSB, [f"{SSB_MEDIA}/mtlx_bubblegum.jpg"],
          ["example_material=mtlx_bubblegum", "material_model=OpenPBRSurface"]),
    Entry("teapot", "Teapot/Teapot.usd", ["Teapot/screenshots/FancyTeapot.png"]),
    Entry("texcoord", "TextureCoordinateTest/TextureCoordinateTest.usda", [TEXCOORD]),
    Entry("texcoord_mtlx", "TextureCoordinateTest/TextureCoordinateTestMaterialX.usda", [TEXCOORD],
          note="TextureCoordinateTest.mtlx gives every card the same untinted template image, so the cards are "
          "white; the screenshot is of the UsdPreviewSurface version, whose cards are tinted"),
    Entry("texture_formats", "TextureFileFormatTests/all_files.usda",
          ["TextureFileFormatTests/screenshots/all_files.png"]),
    Entry("texture_transform", "TextureTransformTest/TextureTransformTest.usd",
          ["TextureTransformTest/screenshots/20220603-usdview.png"]),
    Entry("animated_cube", "USDZ/AnimatedCube/AnimatedCube.usdz", ["USDZ/AnimatedCube/thumbnails/AnimatedCube.png"]),
    Entry("animated_triangle", "USDZ/AnimatedTriangle/AnimatedTriangle.usdz",
          ["USDZ/AnimatedTriangle/thumbnails/AnimatedTriangle.png"]),
    Entry("box_animated", "USDZ/BoxAnimated/BoxAnimated.usdz", ["USDZ/BoxAnimated/thumbnails/BoxAnimated.png"]),
    Entry("interpolation", "USDZ/InterpolationTest/InterpolationTest.usdz",
          ["USDZ/InterpolationTest/thumbnails/InterpolationTest.png"]),
    Entry("rigged_simple", "USDZ/RiggedSimple/RiggedSimple.usdz", ["USDZ/RiggedSimple/thumbnails/RiggedSimple.png"]),
    Entry("common_axis", "_common/axis.usda", ["_common/screenshots/axis_usdrecord_22.08.png"]),
    Entry("common_teapot", "_common/teapot.usda", ["_common/screenshots/teapot.png"]),
    Entry("common_animated_cube", "_common/animated_cube_translation.usda",
          ["_common/screenshots/animated_cube_translation_usdrecord_22.08.png"]),
]  # fmt: skip
WARNINGS_INTRO = (
    "Each kind with what warp_ibl does about it, as the support table ([usd_support.md](usd_support.md)) states. "
    "The files the `texture-missing` lines name are the ones absent from the shared copy of the assets "
    "(`StandardShaderBall/maps/ground.ACEScg.exr`, `MaterialXTest/textures/brass_color.jpg`, "
    "`AlphaBlendModeTest/0/AlphaBlendModeTest_image0_*.png`: see `../shared/usd_assets/README.md`)."
)
_SUMMARY = re.compile(r"^\S+: \d+x\d+, .* -> ")


def small_png(source: Path, target: Path, size: int) -> None:
    """``source`` (PNG, JPEG or the first frame of a GIF) fitted in size x size, saved as a palette PNG."""
    with Image.open(source) as im:
        im = im.convert("RGB")
        im.thumbnail((size, size), Image.LANCZOS)
        im.quantize(PALETTE, method=Image.Quantize.MEDIANCUT).save(target, optimize=True)


def with_variants(stage_path: Path, variants: list[str], folder: Path) -> Path:
    """A stage that sublayers ``stage_path`` and selects ``set=selection`` on every prim with that variant set
    (the asset's upAxis, metersPerUnit and defaultPrim kept)."""
    from pxr import Sdf, Tf, Usd, UsdGeom

    with Tf.DiagnosticTrap() as trap:  # USD's warnings about .mtlx arcs: the render reports what matters
        source = Usd.Stage.Open(str(stage_path))
        trap.Clear()
    layer = Sdf.Layer.CreateNew(str(folder / f"{stage_path.stem}_{abs(hash(tuple(variants)))}.usda"))
    layer.subLayerPaths.append(str(stage_path))
    layer.defaultPrim = source.GetRootLayer().defaultPrim
    with Tf.DiagnosticTrap() as trap:
        stage = Usd.Stage.Open(layer)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(source))
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(source))
        for choice in variants:
            name, selection = choice.split("=", 1)
            for prim in stage.Traverse():  # selections change what is composed: look again after each
                if prim.GetVariantSets().HasVariantSet(name):
                    prim.GetVariantSets().GetVariantSet(name).SetVariantSelection(selection)
        trap.Clear()
    layer.Save()
    return Path(layer.realPath)


def render(entry: Entry, spp: int, size: int, folder: Path, assets: Path) -> tuple[int, float, list[str], str]:
    """(exit status, seconds, warning lines, the summary or error line) of the CLI render of an entry."""
    out = folder / f"{entry.name}.exr"
    stage = assets / entry.stage
    if entry.variants:
        stage = with_variants(stage, entry.variants, folder)
    cmd = [sys.executable, "-m", "warp_ibl", "render", str(stage), "--spp", str(spp), "--width", str(size),
           "--height", str(size), "--quiet", "-o", str(out)]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - start
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    summary = next((line for line in lines if _SUMMARY.match(line)), lines[-1] if lines else "")
    warnings = [line.removeprefix("warning: ") for line in lines if line.startswith("warning: ")]
    return proc.returncode, seconds, warnings, summary


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, default=32)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--only", nargs="*", help="entry names to render (default: all)")
    parser.add_argument("--assets", type=Path, default=ASSETS, help=f"the asset folder (default {ASSETS})")
    args = parser.parse_args(argv)
    assets = args.assets.resolve()
    if not assets.is_dir():
        print(f"{assets} is absent", file=sys.stderr)
        return 2
    OUT.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for entry in ENTRIES:
            if args.only and entry.name not in args.only:
                continue
            status, seconds, warnings, summary = render(entry, args.spp, args.size, Path(tmp), assets)
            print(f"{entry.name}: exit {status}, {seconds:.0f} s, {len(warnings)} warnings", flush=True)
            if status == 0:
                small_png(Path(tmp) / f"{entry.name}.png", OUT / f"{entry.name}.png", args.size)
            shots = []
            for shot in entry.shots:  # one small copy per screenshot, shared by the entries that show it
                name = "ref_" + re.sub(r"[^A-Za-z0-9]+", "_", Path(shot).with_suffix("").as_posix()).lower() + ".png"
                small_png(assets / shot, OUT / name, args.size)
                shots.append((name, shot))
            rows.append((entry, status, seconds, warnings, summary, shots))
    if not args.only:
        DOC.write_text(gallery_markdown(rows, args.spp, args.size))
    return 0


def gallery_markdown(rows, spp: int, size: int) -> str:
    out = [
        "# Gallery: the shared USD assets",
        "",
        f"Every asset of `../shared/usd_assets` (usd-wg/assets, Apache-2.0; StandardShaderBall CC BY 4.0) rendered "
        f"by `warp-ibl render STAGE --spp {spp} --width {size} --height {size}` (CPU, the stage's own camera and "
        f"lights, else the default framing and the built-in sky), beside the asset's own screenshot (downscaled "
        f"copies; the originals are in each asset's `screenshots/` or `thumbnails/`). Made by "
        f"`python scripts/make_gallery.py`; the warnings are the render's own, one line per kind.",
        "",
        "| asset | warp_ibl | reference | exit, time, warnings |",
        "| --- | --- | --- | --- |",
    ]
    for entry, status, seconds, warnings, summary, shots in rows:
        render_cell = f"![{entry.name}](gallery/{entry.name}.png)" if status == 0 else f"exit {status}: {summary}"
        ref_cell = " ".join(f"![{Path(src).name}](gallery/{name})" for name, src in shots)
        variants = "".join(f" (variant `{v}`)" for v in entry.variants)
        notes = "<br>".join(_cell(w) for w in warnings) or "no warnings"
        if entry.note:
            notes += f"<br>*{_cell(entry.note)}*"
        cells = (f"`{entry.stage}`{variants}", render_cell, ref_cell, f"exit {status}, {seconds:.0f} s<br>{notes}")
        out.append(f"| {' | '.join(cells)} |")
    out += [
        "",
        "## The warnings left, by kind",
        "",
        WARNINGS_INTRO,
        "",
    ]
    out += [f"- `{key}` ({', '.join(names)}): {note}" for key, names, note in warning_kinds(rows)]
    out.append("")
    return "\n".join(out)


def warning_kinds(rows) -> list[tuple[str, list[str], str]]:
    """(kind, the entries that show it, the support table's note) for every warning kind in the gallery."""
    from warp_ibl.usd import support

    seen: dict[str, list[str]] = {}
    for entry, _status, _seconds, warnings, _summary, _shots in rows:
        for line in warnings:
            kind = support.kind_of(line)
            key = kind.key if kind is not None else "(unclassified)"
            seen.setdefault(key, [])
            if entry.name not in seen[key]:
                seen[key].append(entry.name)
    return [(key, names, support.BY_KEY[key].note if key in support.BY_KEY else "") for key, names in seen.items()]


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


if __name__ == "__main__":
    sys.exit(main())
