"""The pyvista preview: offscreen screenshots, silhouettes vs the renderer, isosurfaces vs analytic
surfaces, the sky background's orientation and the camera model.

Offscreen rendering needs EGL (Debian ``libegl1 libgl1-mesa-dri``); a subprocess probes it once and
every test that draws skips with the probe's message when it is impossible on this machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from warp_ibl.renderer.camera import look_at, primary_ray
from warp_ibl.scene.description import (
    Camera,
    Environment,
    Material,
    MeshInstance,
    Scene,
    SdfNode,
    SdfSolid,
    Shape,
    Texture,
    TriangleMesh,
)

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "usd_scenes"

_PROBE = """
import os
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=(32, 24))
p.add_mesh(pv.Sphere())
img = p.screenshot(None, return_img=True)
assert img.shape[:2] == (24, 32), img.shape
print("ok")
"""


@pytest.fixture(scope="session")
def offscreen():
    """Skip (with the reason) where VTK cannot render offscreen; probed in a subprocess because a
    missing GL driver can abort the process."""
    env = dict(os.environ)
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120, env=env)
    except subprocess.TimeoutExpired:
        pytest.skip("offscreen rendering probe timed out")
    if r.returncode != 0 or "ok" not in r.stdout:
        tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
        pytest.skip(
            "offscreen VTK rendering is impossible here (install libegl1 libgl1-mesa-dri, "
            f"VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow): {' | '.join(tail)}"
        )
    return True  # warp_ibl's preview sets the same EGL default before it opens its first window


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _sphere_solid(radius=0.7, center=(0.2, -0.1, 0.3)) -> SdfSolid:
    return SdfSolid(root=SdfNode("sphere", params={"radius": radius}), world_from_object=_translate(*center), name="s")


def _torus_solid(major=0.8, minor=0.25, axis=2) -> SdfSolid:
    rot = np.eye(4)
    rot[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # 90 deg about X, then moved
    m = _translate(0.1, 0.2, -0.3) @ rot
    node = SdfNode("torus", params={"major_radius": major, "minor_radius": minor, "axis": axis})
    return SdfSolid(root=node, world_from_object=m, name="t")


# --------------------------------------------------------------------------------------------
# Pure functions (no rendering)
# --------------------------------------------------------------------------------------------


def _spec_direction(u, v) -> np.ndarray:
    """Dome-frame direction of lat-long (u, v), derived here from the DomeLight lookup
    ``u = 0.5 - atan2(dx, dz) / (2 pi)``, ``v = 0.5 - asin(dy) / pi`` (independent of warp_ibl.lights.latlong)."""
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    a = np.pi - 2.0 * np.pi * u  # = atan2(dx, dz)
    el = np.pi * (0.5 - v)  # = asin(dy)
    return np.stack([np.cos(el) * np.sin(a), np.sin(el), np.cos(el) * np.cos(a)], axis=-1)


def test_latlong_directions_follow_the_usd_spec():
    """The viewer's sky and sun directions come from lights.latlong: check it against the spec's axes."""
    from warp_ibl.lights.latlong import uv_to_direction

    # u = 0 at -Z, 0.25 at +X, 0.5 at +Z, 0.75 at -X; v = 0 top pole (+Y), v = 1 bottom.
    expect = {(0.0, 0.5): (0, 0, -1), (0.25, 0.5): (1, 0, 0), (0.5, 0.5): (0, 0, 1), (0.75, 0.5): (-1, 0, 0)}
    for (u, v), d in expect.items():
        np.testing.assert_allclose(uv_to_direction(u, v), d, atol=1e-12)
    np.testing.assert_allclose(uv_to_direction(0.3, 0.0), (0, 1, 0), atol=1e-12)
    np.testing.assert_allclose(uv_to_direction(0.3, 1.0), (0, -1, 0), atol=1e-12)
    # Round trip through the lookup formula of the spec.
    rng = np.random.default_rng(1)
    u, v = rng.random(1000), rng.random(1000)
    d = uv_to_direction(u, v)
    u2 = (0.5 - np.arctan2(d[:, 0], d[:, 2]) / (2 * np.pi)) % 1.0
    v2 = 0.5 - np.arcsin(np.clip(d[:, 1], -1, 1)) / np.pi
    np.testing.assert_allclose(np.c_[u2, v2], np.c_[u, v], atol=1e-9)
    np.testing.assert_allclose(_spec_direction(u, v), d, atol=1e-12)


def _rotated_dome(image: np.ndarray) -> Environment:
    m = np.eye(4)
    a = np.radians(40.0)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    b = np.radians(25.0)
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    m[:3, :3] = 2.0 * (rx @ ry)  # a uniform scale must not change directions
    m[:3, 3] = (5.0, -2.0, 1.0)  # nor a translation
    return Environment(image=image, scale=(2.0, 1.0, 0.5), world_from_dome=m, name="rotated")


def test_env_lookup_and_sun_direction_match_the_renderer():
    """The host lookup the sky texture is made from and the brightest direction agree with the
    renderer's device lookup (warp_ibl.lights.envmap) under a rotated, scaled, translated dome."""
    from warp_ibl.lights.envmap import build_env_tables, radiance_host
    from warp_ibl.testing.envmap_batch import env_radiance_numpy
    from warp_ibl.viewer.sky import brightest_direction

    rng = np.random.default_rng(2)
    img = rng.random((16, 32, 3)).astype(np.float32)
    img[3, 21] = (500.0, 400.0, 300.0)  # the sun: one texel
    env = _rotated_dome(img)
    tables = build_env_tables(env)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ours = radiance_host(tables, d)
    theirs = env_radiance_numpy(tables, d)
    # Directions on texel borders may round either way in float32: allow a handful of disagreements.
    same = np.all(np.abs(ours - theirs) <= 1e-4 * np.maximum(1.0, np.abs(theirs)), axis=1)
    assert same.mean() > 0.995, same.mean()
    sun = brightest_direction(env)
    assert abs(np.linalg.norm(sun) - 1.0) < 1e-9
    np.testing.assert_allclose(env_radiance_numpy(tables, sun[None])[0], (1000.0, 400.0, 150.0), rtol=1e-5)


def test_brightest_direction_of_a_black_or_broken_map():
    from warp_ibl.viewer.sky import brightest_direction, env_background_image

    assert brightest_direction(Environment(image=np.zeros((4, 8, 3), np.float32))) is None
    img = np.full((4, 8, 3), np.nan, np.float32)
    img[1, 2] = (1.0, 1.0, 1.0)
    img[2, 5] = (-np.inf, np.inf, 0.0)
    env = Environment(image=img)
    d = brightest_direction(env)
    assert d is not None and np.all(np.isfinite(d))
    sky = env_background_image(env, width=64)
    assert sky.shape == (32, 64, 3) and sky.dtype == np.uint8
    sky = env_background_image(Environment(image=np.zeros((4, 8, 3), np.float32)), width=16)
    assert np.all(sky == 0)


def test_grid_adapts_to_the_bounds():
    from warp_ibl.viewer.isosurface import grid_for_bounds

    cube = grid_for_bounds((-1, -1, -1), (1, 1, 1), 64)
    assert cube.dims[0] == cube.dims[1] == cube.dims[2]
    np.testing.assert_allclose(cube.spacing, 2.0 / 64, rtol=1e-12)
    flat = grid_for_bounds((-5, -1, -0.1), (5, 1, 0.1), 64)
    cells = np.prod(np.array(flat.dims) - 1)
    # About resolution^3 cells whatever the shape (plus the padding), so a flat solid gets finer cells.
    assert 0.5 * 64**3 < cells < 3.0 * 64**3, flat.dims
    assert flat.cell < 10.0 / 64 and flat.spacing[0] == flat.spacing[1]
    assert flat.spacing[2] <= 0.2 / 8 + 1e-12  # the thin axis still has 8 cells across
    for g, lo, hi in ((cube, -1, 1), (flat, (-5, -1, -0.1), (5, 1, 0.1))):
        pts_lo = g.origin
        pts_hi = g.origin + g.spacing * (np.array(g.dims) - 1)
        assert np.all(pts_lo <= np.asarray(lo) - 1.5 * g.spacing)
        assert np.all(pts_hi >= np.asarray(hi) + 1.5 * g.spacing)
    degenerate = grid_for_bounds((0, 0, 0), (0, 0, 0), 32)
    assert all(n >= 5 for n in degenerate.dims) and np.all(np.isfinite(degenerate.spacing))
    # A thin slab keeps square cells in its plane and gets a finer axis across (>= 8 cells).
    slab = grid_for_bounds((-100, -0.05, -100), (100, 0.05, 100), 64)
    assert slab.spacing[1] <= 0.1 / 8 + 1e-12 and slab.spacing[0] == slab.spacing[2] > slab.spacing[1]
    pts = grid_for_bounds((0, 0, 0), (1, 2, 3), 8).points()
    assert pts.shape[0] == np.prod(grid_for_bounds((0, 0, 0), (1, 2, 3), 8).dims)
    # VTK point order: x fastest.
    assert pts[1, 0] > pts[0, 0] and pts[1, 1] == pts[0, 1]


def test_narrow_band_sampling_gives_the_full_isosurface():
    """Evaluating only near the surface (Lipschitz test on a coarse pass) changes no extracted vertex,
    and evaluates far fewer points than the grid holds."""
    from warp_ibl.viewer.isosurface import grid_for_bounds, isosurface, sample_field

    centres = np.array([[-0.5, 0.0, 0.0], [0.6, 0.2, -0.1]])

    def field(p):  # two spheres: a 1-Lipschitz distance
        p = np.asarray(p, dtype=np.float64)
        return np.min(np.linalg.norm(p[:, None, :] - centres[None], axis=2) - [0.4, 0.3], axis=1)

    grid = grid_for_bounds((-1.0, -0.5, -0.5), (1.0, 0.6, 0.4), 48)
    full = field(grid.points()).astype(np.float32)
    band, counts = sample_field(field, grid)
    assert np.all(np.sign(band) == np.sign(full))
    a, b = isosurface(full, grid), isosurface(band, grid)
    assert a.n_points > 1000 and a.n_points == b.n_points
    np.testing.assert_allclose(np.asarray(a.points), np.asarray(b.points), atol=1e-6)
    assert counts["evaluated"] < 0.5 * full.size, counts


def test_base_color_uses_texture_mean_and_srgb():
    from warp_ibl.viewer.colors import base_color

    tex = np.zeros((2, 2, 3), np.float32)
    tex[0, 0] = (1.0, 0.0, 0.0)
    tex[1, 1] = (0.0, 1.0, 0.0)
    sc = Scene(
        materials=[Material(diffuse_color=(0.18, 0.18, 0.18)), Material(diffuse_texture=0)],
        textures=[Texture(image=tex)],
    )
    np.testing.assert_allclose(base_color(sc, 0), [0.4613561] * 3, atol=1e-5)  # sRGB(0.18)
    np.testing.assert_allclose(base_color(sc, 1), [0.5370987, 0.5370987, 0.0], atol=1e-5)  # sRGB(0.25)
    assert base_color(sc, 7) == base_color(Scene(), 0)  # an out-of-range index: the default grey


# --------------------------------------------------------------------------------------------
# Isosurfaces of SDF solids vs analytic surfaces (the renderer's generated Warp field code)
# --------------------------------------------------------------------------------------------


def _distance_to_torus(p, major, minor):
    q = np.hypot(p[:, 0], p[:, 1]) - major  # torus around local Z
    return np.hypot(q, p[:, 2]) - minor


@pytest.mark.parametrize("which", ["sphere", "torus"])
def test_isosurface_within_one_cell_of_the_analytic_surface(which):
    from scipy.spatial import cKDTree

    from warp_ibl.viewer.isosurface import sdf_solid_polydata

    stats: dict = {}
    if which == "sphere":
        solid = _sphere_solid()
        surf = sdf_solid_polydata(solid, 48, stats)
        c = solid.world_from_object[:3, 3]
        p = np.asarray(surf.points, dtype=np.float64)
        dist = np.abs(np.linalg.norm(p - c, axis=1) - 0.7)
        rng = np.random.default_rng(3)
        s = rng.normal(size=(3000, 3))
        ref = c + 0.7 * s / np.linalg.norm(s, axis=1, keepdims=True)
    else:
        solid = _torus_solid()
        surf = sdf_solid_polydata(solid, 48, stats)
        inv = np.linalg.inv(solid.world_from_object)
        p = np.asarray(surf.points, dtype=np.float64)
        local = p @ inv[:3, :3].T + inv[:3, 3]
        dist = np.abs(_distance_to_torus(local, 0.8, 0.25))
        rng = np.random.default_rng(4)
        a, b = rng.random(3000) * 2 * np.pi, rng.random(3000) * 2 * np.pi
        loc = np.c_[(0.8 + 0.25 * np.cos(b)) * np.cos(a), (0.8 + 0.25 * np.cos(b)) * np.sin(a), 0.25 * np.sin(b)]
        m = solid.world_from_object
        ref = loc @ m[:3, :3].T + m[:3, 3]
    h = stats["sdf"][0]["cell"]
    assert surf.n_points > 500
    assert float(dist.max()) < h, (dist.max(), h)
    # And the other way: every part of the analytic surface was extracted (no holes, no missing parts).
    gap, _ = cKDTree(p).query(ref)
    assert float(gap.max()) < h, (gap.max(), h)
    normals = np.asarray(surf.point_data["Normals"])
    assert np.all(np.isfinite(normals)) and np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-4)


def test_unbounded_solid_is_clipped_to_the_scene():
    """An SDF half-space (a floor) is drawn over a region around the bounded geometry, not over the
    +-1e6 box its bounds report, and the framing bounds stay finite and small."""
    from warp_ibl.viewer.bounds import scene_bounds
    from warp_ibl.viewer.isosurface import sdf_solid_polydata

    floor = SdfSolid(root=SdfNode("plane", params={"normal": (0.0, 1.0, 0.0), "offset": -0.5}), name="floor")
    sc = Scene(sdf_solids=[_sphere_solid(), floor])
    bounds = scene_bounds(sc)
    lo, hi = bounds.box
    assert np.all(np.isfinite(lo)) and np.all(hi - lo < 10.0), (lo, hi)
    region = bounds.region
    stats: dict = {}
    surf = sdf_solid_polydata(floor, 32, stats, clip=region)
    p = np.asarray(surf.points)
    assert surf.n_points > 100
    assert np.abs(p[:, 1] + 0.5).max() < stats["sdf"][0]["cell"]
    assert p[:, 0].max() - p[:, 0].min() > 0.9 * (region[1][0] - region[0][0])


@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_shape_tessellation_fills_the_renderers_bounds(axis):
    """Each implicit gprim is tessellated in the frame and with the parameters the renderer intersects:
    its box is geometry.shapes' box (up to the polygon's inset), for every USD axis."""
    from warp_ibl.geometry.shapes import shapes_bounds
    from warp_ibl.viewer.tessellate import shape_polydata

    for kind in ("sphere", "cube", "cylinder", "cone", "capsule", "plane"):
        shape = Shape(kind, radius=0.4, height=1.5, size=0.8, width=1.2, length=2.6, axis=axis)
        b = np.asarray(shape_polydata(shape).bounds).reshape(3, 2)
        lo, hi = shapes_bounds([shape])
        np.testing.assert_allclose(b[:, 0], lo, atol=1e-3, err_msg=kind)
        np.testing.assert_allclose(b[:, 1], hi, atol=1e-3, err_msg=kind)


def test_overview_focus_leaves_out_a_large_floor():
    from warp_ibl.viewer.bounds import scene_bounds

    floor = Shape("plane", axis="Y", width=20.0, length=20.0)
    ball = Shape("sphere", world_from_object=_translate(1.0, 0.5, 0.0), radius=0.5)
    bounds = scene_bounds(Scene(shapes=[floor, ball]))
    np.testing.assert_allclose(bounds.focus[0], (0.5, 0.0, -0.5), atol=1e-12)
    np.testing.assert_allclose(bounds.focus[1], (1.5, 1.0, 0.5), atol=1e-12)
    np.testing.assert_allclose(bounds.box[0], (-10.0, 0.0, -10.0), atol=1e-12)
    np.testing.assert_allclose(bounds.box[1], (10.0, 1.0, 10.0), atol=1e-12)


# --------------------------------------------------------------------------------------------
# Rendering (offscreen)
# --------------------------------------------------------------------------------------------


def _analytic_camera(width, height) -> Camera:
    # Off-centre film (aperture offsets) and a non-default aspect: the camera model's hard parts.
    return Camera(
        world_from_camera=look_at((0.6, 1.3, 4.5), (0.0, 0.1, 0.0)),
        focal_length=35.0,
        horizontal_aperture=20.955,
        vertical_aperture=15.2908,
        horizontal_aperture_offset=1.5,
        vertical_aperture_offset=-0.8,
    )


def test_from_camera_silhouette_matches_analytic_ray_casts(offscreen):
    """The VTK camera is the renderer's pinhole (film window, offsets, conform): the preview's
    silhouette of a sphere and a cube equals closed-form ray casts through primary_ray."""
    from warp_ibl.viewer import geometry_mask, preview

    w, h = 160, 100
    cam = _analytic_camera(w, h)
    sphere_c, r = np.array([0.5, 0.2, -0.2]), 0.6
    cube_c, half = np.array([-0.9, 0.0, 0.3]), 0.35
    sc = Scene(
        camera=cam,
        shapes=[
            Shape("sphere", world_from_object=_translate(*sphere_c), radius=r),
            Shape("cube", world_from_object=_translate(*cube_c), size=2 * half),
        ],
    )
    plotter = preview(sc, width=w, height=h, from_camera=True, off_screen=True)
    try:
        mask = geometry_mask(plotter)
    finally:
        plotter.close()
    ref = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            o, d = primary_ray(cam, w, h, x + 0.5, y + 0.5)
            oc = o - sphere_c
            b, c = oc @ d, oc @ oc - r * r
            hit = b * b - c > 0 and -b + np.sqrt(max(b * b - c, 0)) > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                t0, t1 = (cube_c - half - o) / d, (cube_c + half - o) / d
            tn, tf = np.nanmax(np.minimum(t0, t1)), np.nanmin(np.maximum(t0, t1))
            ref[y, x] = hit or (tn <= tf and tf > 0)
    assert ref.sum() > 1000
    assert iou(mask, ref) > 0.97, iou(mask, ref)


def test_from_camera_sdf_silhouette_matches_brute_force_field_sampling(offscreen):
    """Independent of the renderer's sphere tracer: a pixel is covered when the field, sampled densely
    along its primary ray, goes negative. The isosurface preview must agree (smooth CSG cavity, torus)."""
    from warp_ibl.geometry.sdf import evaluate_field
    from warp_ibl.viewer import geometry_mask, preview

    cavity = SdfNode(
        "subtraction",
        smoothness=0.1,
        children=[
            SdfNode("box", params={"size": (1.2, 1.2, 1.2), "rounding": 0.0}),
            SdfNode("sphere", params={"radius": 0.75}, parent_from_local=_translate(0.3, 0.3, 0.3)),
        ],
    )
    solids = [SdfSolid(root=cavity, world_from_object=_translate(-0.8, 0.0, 0.0), name="cavity"), _torus_solid()]
    solids[1].world_from_object = _translate(1.0, 0.2, 0.0) @ solids[1].world_from_object
    w, h = 96, 72
    cam = Camera(world_from_camera=look_at((0.5, 1.4, 5.0), (0.1, 0.0, 0.0)), focal_length=35.0)
    plotter = preview(Scene(camera=cam, sdf_solids=solids), width=w, height=h, from_camera=True, off_screen=True)
    try:
        mask = geometry_mask(plotter)
    finally:
        plotter.close()
    rays = [primary_ray(cam, w, h, x + 0.5, y + 0.5) for y in range(h) for x in range(w)]
    o = np.array([r[0] for r in rays])
    d = np.array([r[1] for r in rays])
    t = np.linspace(2.5, 8.0, 1400)  # step 0.004, far below the features (0.2) and the pixel (0.03)
    truth = np.zeros(w * h, bool)
    for solid in solids:
        for i in range(0, w * h, 1024):
            pts = (o[i : i + 1024, None, :] + t[None, :, None] * d[i : i + 1024, None, :]).reshape(-1, 3)
            f = evaluate_field(solid, pts).reshape(-1, len(t))
            truth[i : i + 1024] |= f.min(axis=1) < 0.0
    truth = truth.reshape(h, w)
    assert truth.sum() > 500
    assert iou(mask, truth) > 0.95, iou(mask, truth)
    # Disagreements are edge pixels in both directions, not a one-sided dilation or erosion.
    assert (mask & ~truth).sum() < 0.04 * truth.sum() and (~mask & truth).sum() < 0.04 * truth.sum()


def test_sky_background_matches_the_environment_lookup(offscreen):
    """Background pixels of a from-camera preview show the tone-mapped environment in the direction of
    the pixel's primary ray (rotated dome): the sky texture's orientation is the renderer's."""
    from warp_ibl.images import tonemap
    from warp_ibl.lights.envmap import build_env_tables, radiance_host
    from warp_ibl.viewer import preview, preview_info
    from warp_ibl.viewer.sky import env_exposure

    # A smooth map (colour = the dome-frame direction), so texture filtering barely matters.
    H, W = 128, 256
    v, u = np.meshgrid((np.arange(H) + 0.5) / H, (np.arange(W) + 0.5) / W, indexing="ij")
    img = (0.5 + 0.5 * _spec_direction(u, v)).astype(np.float32)
    env = _rotated_dome(img)
    w, h = 96, 64
    cam = _analytic_camera(w, h)
    sc = Scene(camera=cam, environment=env)
    plotter = preview(sc, width=w, height=h, from_camera=True, off_screen=True)
    try:
        info = preview_info(plotter)
        for a in info.overlay_actors[1:]:  # hide the sun marker, keep the sky
            a.SetVisibility(False)
        plotter.renderer.axes_widget.SetEnabled(False)
        shot = plotter.screenshot(None, return_img=True)[..., :3].astype(np.float64)
    finally:
        plotter.close()
    dirs = np.array([primary_ray(cam, w, h, x + 0.5, y + 0.5)[1] for y in range(h) for x in range(w)])
    radiance = radiance_host(build_env_tables(env), dirs).astype(np.float32)
    expect = tonemap(radiance, env_exposure(env)).reshape(h, w, 3) * 255.0
    err = np.abs(shot - expect)
    assert np.median(err) < 3.0, np.median(err)
    assert np.percentile(err, 99) < 12.0, np.percentile(err, 99)
    # A mirrored or quarter-turned sky would be far off.
    assert np.abs(shot - expect[:, ::-1]).mean() > 5 * err.mean() + 5


def test_instances_share_one_polydata_and_get_their_materials(offscreen):
    from warp_ibl.viewer import preview, preview_info

    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    tris = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3], [0, 0, 1]], np.int32)  # one degenerate
    normals = np.tile(np.float32([0, 0, 1]), (15, 1))
    mesh = TriangleMesh("tet", pts, tris, normals, triangle_materials=np.array([1, -1, -1, 1, 1], np.int32))
    mats = [Material(), Material(diffuse_color=(1, 0, 0)), Material(diffuse_color=(0, 0, 1))]
    sc = Scene(
        materials=mats,
        meshes=[mesh],
        instances=[MeshInstance(0, _translate(i, 0, 0), material=2 if i % 2 else 0) for i in range(4)],
        camera=Camera(world_from_camera=look_at((1.5, 1, 6), (1.5, 0.3, 0))),
    )
    plotter = preview(sc, width=64, height=48, off_screen=True)
    try:
        info = preview_info(plotter)
        datasets = [a.mapper.dataset for a in info.geometry_actors]
        assert len(datasets) == 4
        # One point buffer for all instances (shallow copies differ only in their cell colours).
        assert len({np.asarray(d.points).__array_interface__["data"][0] for d in datasets}) == 1
        for a, inst in zip(info.geometry_actors, sc.instances, strict=True):
            np.testing.assert_allclose(np.asarray(a.user_matrix), inst.world_from_object)
            rgb = np.asarray(a.mapper.dataset.cell_data["base_color"])
            assert rgb.shape == (5, 3)
            other = (0, 0, 255) if inst.material == 2 else (118, 118, 118)
            np.testing.assert_array_equal(rgb[1], other)
            np.testing.assert_array_equal(rgb[0], (255, 0, 0))
    finally:
        plotter.close()


def test_cli_writes_a_screenshot(offscreen, tmp_path):
    import argparse

    from warp_ibl.viewer import add_preview_arguments, run_preview

    parser = argparse.ArgumentParser()
    add_preview_arguments(parser)
    out = tmp_path / "shot.png"
    scene = SCENES / "seed_csg.usda"
    args = parser.parse_args([str(scene), "--screenshot", str(out), "--width", "64", "--height", "48"])
    args.sdf_resolution = 24
    assert run_preview(args) == 0
    assert out.is_file() and out.stat().st_size > 100
    # A missing stage is a user error: the CLI prints one line and exits with status 2.
    from warp_ibl.cli import main

    assert main(["preview", str(tmp_path / "missing.usda"), "--screenshot", str(out)]) == 2
    with pytest.raises(SystemExit):
        parser.parse_args([str(scene), "--width", "0"])


def _read_png(path: Path) -> np.ndarray:
    from warp_ibl.images import read_image

    return read_image(path, linearize=False)


def _scene_path(name: str, shared_dir=None) -> Path:
    if name == "Teapot":
        return shared_dir / "usd_assets" / "Teapot" / "Teapot.usd"
    return SCENES / f"{name}.usda"


@pytest.fixture(params=["seed_csg", "seed_curve", "Teapot"])
def scene_path(request):
    if request.param == "Teapot":
        return _scene_path("Teapot", request.getfixturevalue("shared_dir"))
    return _scene_path(request.param)


def test_screenshot_written_and_not_blank(offscreen, scene_path, tmp_path):
    import warp_ibl
    from warp_ibl.viewer import BACKGROUND, preview_info

    out = tmp_path / f"{scene_path.stem}.png"
    plotter = warp_ibl.preview(scene_path, screenshot=out, width=320, height=240, sdf_resolution=64)
    try:
        info = preview_info(plotter)
        assert info.geometry_actors, "nothing drawn"
        if info.scene.sdf_solids:
            assert len(info.timings["sdf"]) == len(info.scene.sdf_solids)
    finally:
        plotter.close()
    img = _read_png(out)
    assert img.shape[:2] == (240, 320)
    rgb = img[..., :3]
    # Not blank: many distinct colours, and plenty of pixels differ from the plain background.
    assert len(np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50
    assert np.mean(np.abs(rgb - np.asarray(BACKGROUND)).max(axis=2) > 0.1) > 0.02


def test_from_camera_silhouette_matches_render_coverage(offscreen, scene_path):
    """IoU of the from-camera preview's silhouette and the renderer's first-hit mask >= 0.95."""
    from warp_ibl import load_scene
    from warp_ibl.renderer.passes import coverage_mask
    from warp_ibl.viewer import geometry_mask, preview

    scene = load_scene(scene_path)
    w, h = 160, 120
    plotter = preview(scene, width=w, height=h, from_camera=True, off_screen=True, sdf_resolution=128)
    try:
        mask = geometry_mask(plotter)
    finally:
        plotter.close()
    cover = coverage_mask(scene, w, h)
    assert cover.shape == mask.shape == (h, w)
    assert cover.sum() > 0.01 * w * h, "the renderer sees nothing: a bad test scene"
    assert iou(mask, cover) >= 0.95, iou(mask, cover)


def test_public_preview_twice_in_one_process(offscreen):
    """As in a notebook: ``warp_ibl.preview`` called again in the same process (a path, then the loaded
    Scene) draws the same picture, with the first plotter still open, and each plotter closes cleanly."""
    import warp_ibl

    path = SCENES / "seed_csg.usda"
    kwargs = dict(width=96, height=72, sdf_resolution=32, off_screen=True)
    first = warp_ibl.preview(path, **kwargs)
    second = warp_ibl.preview(warp_ibl.load_scene(path), **kwargs)
    try:
        assert first is not second
        a = first.screenshot(None, return_img=True)
        b = second.screenshot(None, return_img=True)
        assert a.shape == b.shape == (72, 96, 3)
        assert len(np.unique(a.reshape(-1, 3), axis=0)) > 20
        np.testing.assert_array_equal(a, b)
    finally:
        first.close()
        second.close()
    third = warp_ibl.preview(path, **kwargs)  # after both were closed
    try:
        np.testing.assert_array_equal(third.screenshot(None, return_img=True), a)
    finally:
        third.close()


def test_viewer_takes_a_scene_not_a_path():
    """Only warp_ibl.preview and the CLI read USD; the viewer itself is handed the Scene."""
    from warp_ibl.viewer import preview

    with pytest.raises(TypeError, match="Scene"):
        preview(SCENES / "seed_csg.usda")


# --------------------------------------------------------------------------------------------
# Lights
# --------------------------------------------------------------------------------------------

FACING_CAMERA = np.diag([1.0, -1.0, -1.0])  # a half turn about X: local -Z (the emitting side) towards +Z


def _placed(x, y, z, rot=None, scale=1.0) -> np.ndarray:
    m = _translate(x, y, z)
    m[:3, :3] = (np.eye(3) if rot is None else np.asarray(rot)) * scale
    return m


def _light_scene(with_shape=True) -> Scene:
    """One light of each kind in front of a camera at the origin looking down -Z (the rect and disk face it,
    a second rect turns its back), two distant lights, and a sphere behind them all."""
    from warp_ibl.renderer.camera import camera_from_fov
    from warp_ibl.scene.description import Light

    lights = [
        Light("rect", _placed(-0.5, 0.8, -4.0, FACING_CAMERA), width=0.8, height=0.5, name="rect"),
        Light("rect", _placed(-1.5, 0.8, -4.0), width=0.8, height=0.5, name="rect_back"),
        Light("disk", _placed(0.6, 0.8, -4.0, FACING_CAMERA, 1.5), radius=0.2, name="disk"),
        Light("sphere", _placed(1.6, 0.8, -4.0), radius=0.3, name="sphere"),
        Light("sphere", _placed(-1.2, -0.6, -4.0), radius=0.3, treat_as_point=True, name="point"),
        Light("cylinder", _placed(0.5, -0.6, -4.0), radius=0.15, length=1.2, name="cylinder"),
        Light("distant", look_at((0, 0, 0), (0.0, -1.0, -1.0)), angle=0.0, name="sun"),
        Light("distant", look_at((0, 0, 0), (1.0, -1.0, 0.0)), angle=5.0, name="cone"),
    ]
    shapes = [Shape("sphere", _translate(0.0, 0.0, -7.0), radius=1.0)] if with_shape else []
    return Scene(camera=camera_from_fov((0, 0, 0), (0, 0, -1), 45.0, aspect=4 / 3), lights=lights, shapes=shapes)


def _project(camera: Camera, width: int, height: int, p) -> tuple[int, int]:
    """The pixel (column, row) a world point falls in: primary_ray's inverse."""
    from warp_ibl.renderer.camera import film_window

    q = np.linalg.inv(camera.world_from_camera) @ np.r_[np.asarray(p, dtype=np.float64), 1.0]
    x, y = q[0] / -q[2], q[1] / -q[2]
    win = film_window(camera, width, height)
    return int((x - win.left) / (win.right - win.left) * width), int((win.top - y) / (win.top - win.bottom) * height)


def _rgb8(color) -> np.ndarray:
    return np.round(np.asarray(color) * 255.0)


def _hide_all_but(plotter, info, keep) -> None:
    for a in (*info.geometry_actors, *info.overlay_actors, *info.light_actors):
        a.SetVisibility(a in keep)
    plotter.renderer.axes_widget.SetEnabled(False)


def test_light_bounds_leave_out_distant_lights():
    """Area and point lights widen the framing bounds (the rect's corners, the point itself); distant
    lights do not; lights alone are framed; a light that emits nothing is not drawn and says why."""
    from warp_ibl.scene.description import Light
    from warp_ibl.viewer.bounds import scene_bounds
    from warp_ibl.viewer.lights import light_boxes, packed_lights

    rect = Light("rect", _placed(3.0, 2.0, 0.0, FACING_CAMERA), width=2.0, height=1.0)
    point = Light("sphere", _placed(-2.0, 1.0, 1.0), treat_as_point=True)
    sun = Light("distant", look_at((0, 0, 0), (0, -1, 0)))
    ball = Shape("sphere", radius=0.5)
    bounds = scene_bounds(Scene(shapes=[ball], lights=[rect, point, sun]))
    np.testing.assert_allclose(bounds.focus[0], (-2.0, -0.5, -0.5), atol=1e-12)
    np.testing.assert_allclose(bounds.focus[1], (4.0, 2.5, 1.0), atol=1e-12)
    np.testing.assert_allclose(np.array(bounds.box), np.array(bounds.focus), atol=1e-12)
    assert len(bounds.framed) == 0  # what the renderer's default camera frames: geometry alone
    assert scene_bounds(Scene(lights=[sun])).focus[1][0] == 1.0  # the empty scene's unit box
    np.testing.assert_allclose(scene_bounds(Scene(lights=[rect])).focus[0], (2.0, 1.5, 0.0), atol=1e-12)
    dark = Light("disk", radiance=(0.0, 0.0, 0.0), name="dark")
    broken = Light("rect", width=-1.0, name="broken")
    drawn, notes = packed_lights(Scene(lights=[dark, broken, point]))
    assert [i for i, _ in drawn] == [2] and len(light_boxes(Scene(lights=[dark, point]))) == 1
    assert "dark" in notes[0] and "emits nothing" in notes[0] and "broken" in notes[1] and "width" in notes[1]


def test_each_light_kind_shows_its_colour_where_it_stands(offscreen):
    """From the camera: every area and point light shows the light colour at its projected centre, a rect
    turned away shows its dark back, and preview_info lists each light as drawn (scene order)."""
    from warp_ibl.viewer import preview, preview_info
    from warp_ibl.viewer.lights import LIGHT_BACK_COLOR, LIGHT_COLOR

    scene = _light_scene()
    w, h = 320, 240
    plotter = preview(scene, width=w, height=h, from_camera=True, off_screen=True)
    try:
        info = preview_info(plotter)
        shot = plotter.screenshot(None, return_img=True)[..., :3].astype(np.float64)
    finally:
        plotter.close()
    assert [(d.name, d.kind) for d in info.lights] == [
        ("rect", "rect"), ("rect_back", "rect"), ("disk", "disk"), ("sphere", "sphere"), ("point", "point"),
        ("cylinder", "cylinder"), ("sun", "distant"), ("cone", "distant"),
    ]  # fmt: skip
    assert info.warnings == [] and len(info.light_actors) == len(info.lights)
    np.testing.assert_allclose(info.lights[0].direction, (0.0, 0.0, 1.0), atol=1e-12)  # the rect emits to +Z
    np.testing.assert_allclose(info.lights[6].direction, np.array([0.0, -1.0, -1.0]) / np.sqrt(2.0), atol=1e-12)
    for d in info.lights[:6]:
        col, row = _project(scene.camera, w, h, d.center)
        expect = LIGHT_BACK_COLOR if d.name == "rect_back" else LIGHT_COLOR
        assert np.abs(shot[row, col] - _rgb8(expect)).max() <= 2, (d.name, shot[row, col])
    lit = np.all(np.abs(shot - _rgb8(LIGHT_COLOR)) <= 2, axis=2)
    assert lit.sum() > 0.05 * w * h  # the shapes, not a pixel each
    assert info.sun_direction is None  # lights without a dome: no built-in sky, as in a render


def test_every_light_kind_is_seen_in_the_overview_twice(offscreen):
    """The overview frames every light, the distant ones' arrows too: each light alone still puts light
    coloured pixels on screen; and preview called again on the same scene draws the same picture."""
    from warp_ibl.viewer import preview, preview_info
    from warp_ibl.viewer.lights import LIGHT_COLOR

    scene = _light_scene(with_shape=False)
    kwargs = dict(width=160, height=120, off_screen=True)
    first, second = preview(scene, **kwargs), preview(scene, **kwargs)
    try:
        a = first.screenshot(None, return_img=True)
        np.testing.assert_array_equal(a, second.screenshot(None, return_img=True))
        info = preview_info(first)
        assert {d.kind for d in info.lights} == {"distant", "sphere", "point", "rect", "disk", "cylinder"}
        for d in info.lights:
            _hide_all_but(first, info, d.actors)
            shot = first.screenshot(None, return_img=True)[..., :3].astype(np.float64)
            lit = np.all(np.abs(shot - _rgb8(LIGHT_COLOR)) <= 2, axis=2).sum()
            assert lit >= 3, (d.name, lit)
    finally:
        first.close()
        second.close()


def test_the_sky_follows_the_renderers_rule(offscreen):
    """The built-in sky is drawn for a scene with neither dome nor lights, and not once it has a light."""
    from warp_ibl.scene.description import Light
    from warp_ibl.viewer import BACKGROUND, preview, preview_info

    for lights, sky in (([], True), ([Light("distant")], False)):
        plotter = preview(Scene(shapes=[Shape("sphere")], lights=lights), width=64, height=48, off_screen=True)
        try:
            info = preview_info(plotter)
            assert (info.sun_direction is not None) == sky
            _hide_all_but(plotter, info, info.overlay_actors[:1] if sky else [])
            corner = plotter.screenshot(None, return_img=True)[0, 0, :3].astype(np.float64)
        finally:
            plotter.close()
        assert (np.abs(corner - _rgb8(BACKGROUND)).max() <= 2) != sky, corner
