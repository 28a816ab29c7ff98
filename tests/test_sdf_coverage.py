"""Pixel coverage of SDF/CSG solids against exact references, at two resolutions.

Each case is a solid seen by a pinhole camera; every pixel is sampled at ``SUB`` x ``SUB`` stratified points
and traced with the tolerance cone the renderer passes (``camera_rays.camera_data(...).pixel_cone``), so a
pixel's coverage is what an emissive solid in a black environment renders at ``--max-depth 1``. The
references (``sdf_reference``) are exact ray-interval CSG for hard operations and a float64 march of the
documented formula for smooth ones. Goals (issue 14): the mean coverage bias over edge pixels below 0.01 of a
pixel, and no pixel away from an edge wrong. Shadow rays (``occluded``) must agree with the hits.
"""

from __future__ import annotations

import numpy as np
import pytest
from sdf_reference import Op, Prim, camera, interval_hits, march_hits, pixel_rays, solid, translate
from test_sdf_trace import trace

from warp_ibl.geometry.sdf import solid_bounds
from warp_ibl.renderer.camera_rays import camera_data

SUB = 4
SIZES = (48, 96)
EDGE_BIAS = 0.01  # mean coverage error over edge pixels, in pixels' coverage


def sdf_hits(solids, ro, rd, cone):
    """Hit or miss of each ray (``trace`` also checks that shadow rays agree with the hits)."""
    t, _, _ = trace(solids, ro, rd, cone=cone)
    return t < 1e29


def _ring(width):
    """A tube wall of radius 1, height 0.3 and wall ``width`` (thinner than a pixel at the test sizes)."""
    return Op("subtraction", [Prim("cylinder", height=0.3, radius=1.0), Prim("cylinder", height=0.4, radius=1 - width)])


def _shared_face():
    """A box minus a box through it whose bottom face lies in the box's bottom face (and a side face too)."""
    return Op(
        "subtraction",
        [
            Prim("box", size=(2.0, 2.0, 2.0)),
            Prim("box", xf=translate(0.0, 0.5, 0.0), size=(0.8, 3.0, 0.8)),
            Prim("box", xf=translate(0.7, 0.0, 0.0), size=(0.6, 0.6, 3.0)),  # its +X face is the box's +X face
        ],
    )


def _many(n=200):
    g = int(np.ceil(np.sqrt(n)))
    kids = [Prim("sphere", xf=translate(0.2 * (i % g) - 1.4, 0.2 * (i // g) - 1.4, 0.0), radius=0.08) for i in range(n)]
    return Op("union", kids)


def _grazing():
    """A large slab seen almost edge on, united with a far sphere so that its box reaches above the top face:
    rays above the far edge creep along the face inside the box without touching it."""
    return Op("union", [Prim("box", size=(20.0, 0.5, 20.0)), Prim("sphere", xf=translate(9.0, 0.5, 9.0), radius=0.6)])


def _smooth_bars():
    """The seed's carving: a box minus a sphere that leaves thin bars along its edges, smoothed with k = 0.25."""
    return Op("subtraction", [Prim("box", size=(2.0, 2.0, 2.0)), Prim("sphere", radius=1.33)], k=0.25)


def _empty_skins():
    """Zero-thickness results only: a sphere minus itself, two boxes meeting in a face intersected."""
    return Op(
        "union",
        [
            Op("subtraction", [Prim("sphere", radius=0.8), Prim("sphere", radius=0.8)]),
            Op("intersection", [Prim("box", xf=translate(x, 0, 0), size=(1, 1, 1)) for x in (-0.5, 0.5)]),
        ],
    )


def _ellipsoid_cut():
    """A non-uniformly scaled sphere (the field is a bound, not exact) minus a rotated box."""
    s = np.diag([1.4, 0.6, 0.9, 1.0])
    c, sn = np.cos(0.6), np.sin(0.6)
    r = np.array([[c, -sn, 0, 0.5], [sn, c, 0, 0.2], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    return Op("subtraction", [Prim("sphere", xf=s, radius=1.0), Prim("box", xf=r, size=(0.8, 0.8, 3.0))])


# name -> (tree, smooth?, eye, target, fov)
CASES = {
    "sphere": (Prim("sphere", radius=1.0), False, (0, 0, 5), (0, 0, 0), 30.0),
    "thin_ring": (_ring(0.004), False, (0.0, 1.2, 4.0), (0, 0, 0), 35.0),
    "shared_face": (_shared_face(), False, (2.2, -3.0, 3.5), (0, 0, 0), 40.0),
    "grazing_face": (_grazing(), False, (0.0, 0.3, 10.5), (0.0, 0.2407, -10.0), 6.0),
    "grazing_steep": (_grazing(), False, (0.0, 0.27, 10.5), (0.0, 0.2438, -10.0), 4.0),
    "smooth_bars": (_smooth_bars(), True, (3.0, 2.5, 3.5), (0, 0, 0), 32.0),
    "union_200": (_many(), False, (0.3, 0.4, 5.0), (0, 0, 0), 40.0),
    "empty_skins": (_empty_skins(), False, (1.0, 2.0, 4.0), (0, 0, 0), 35.0),
    "ellipsoid_cut": (_ellipsoid_cut(), False, (2.0, 1.5, 4.0), (0, 0, 0), 35.0),
}


SUBS = {"union_200": 2}  # samples per pixel side where the default would make the test slow


def coverage(name: str, size: int, sub: int | None = None) -> dict:
    """Coverage of the SDF render and of the reference for one case; bias and wrong pixels."""
    sub = sub or SUBS.get(name, SUB)
    tree, smooth, eye, target, fov = CASES[name]
    cam = camera(eye, target, fov)
    ro, rd = pixel_rays(cam, size, sub)
    sol = solid(tree)
    hit = sdf_hits([sol], ro, rd, camera_data(cam, size, size).pixel_cone)
    if smooth:
        lo, hi = solid_bounds(sol)
        ref = march_hits(tree, ro, rd, lo, hi)
    else:
        ref = interval_hits(tree, ro, rd)
    cov = hit.reshape(size, size, -1).mean(axis=2)
    cov_ref = ref.reshape(size, size, -1).mean(axis=2)
    edge = (cov_ref > 0) & (cov_ref < 1)
    band = edge.copy()  # edge pixels and their 8 neighbours
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            band |= np.roll(np.roll(edge, dy, 0), dx, 1)
    diff = cov - cov_ref
    return {
        "edge_pixels": int(edge.sum()),
        "covered": float(cov.sum()),
        "covered_ref": float(cov_ref.sum()),
        "edge_bias": float(diff[band].sum() / max(edge.sum(), 1)),
        "wrong_away_from_edges": int(np.sum((diff != 0) & ~band)),
        "wrong_rays": int(np.sum(hit != ref)),
    }


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("name", list(CASES))
def test_coverage_matches_exact_reference(name, size):
    m = coverage(name, size)
    assert m["wrong_away_from_edges"] == 0, m
    if m["edge_pixels"]:
        assert abs(m["edge_bias"]) < EDGE_BIAS, m
    else:
        assert m["covered"] == m["covered_ref"], m


if __name__ == "__main__":  # the numbers behind the test: cd tests && python test_sdf_coverage.py
    for n in CASES:
        for s in SIZES:
            print(n, s, coverage(n, s))


_STAGE = """#usda 1.0
(
    upAxis = "Y"
)
def Material "Glow"
{
    token outputs:surface.connect = </Glow/S.outputs:surface>
    def Shader "S"
    {
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor = (0, 0, 0)
        color3f inputs:emissiveColor = (1, 1, 1)
        token outputs:surface
    }
}
def Camera "Camera"
{
    float focalLength = 40
    float horizontalAperture = 20
    float verticalAperture = 20
    double3 xformOp:translate = (0.1, -0.05, 6)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
def %s "Ball" (
    prepend apiSchemas = ["MaterialBindingAPI"]
)
{
    rel material:binding = </Glow>
    double radius = 1
}
"""


@pytest.mark.parametrize("size", (64, 128))
def test_sdf_sphere_renders_like_the_usd_sphere(tmp_path, size):
    """An emissive WarpIblSphere and a UsdGeom.Sphere of the same radius, black environment, --max-depth 1,
    the same seed (the same pixel samples): the same coverage, pixel by pixel, to a few samples."""
    from warp_ibl import render
    from warp_ibl.scene.description import Environment
    from warp_ibl.usd.schema import register

    register()
    black = Environment(image=np.zeros((8, 16, 3), np.float32), name="black")
    images = []
    for prim_type in ("WarpIblSphere", "Sphere"):
        path = tmp_path / f"{prim_type}.usda"
        path.write_text(_STAGE % prim_type)
        images.append(render(str(path), spp=16, width=size, height=size, max_depth=1, environment=black)[..., 0])
    sdf, usd = images
    perimeter = 2 * np.pi * 0.5 * size * np.tan(np.arcsin(1 / 6)) / np.tan(np.arctan(10 / 40))  # in pixels
    assert abs(sdf.sum() - usd.sum()) < 0.01 * perimeter, (sdf.sum(), usd.sum(), perimeter)
    assert np.abs(sdf - usd).max() <= 2 / 16 + 1e-6  # a sample or two where float32 decides at the silhouette
