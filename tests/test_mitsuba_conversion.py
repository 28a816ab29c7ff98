"""Scene -> Mitsuba 3 conversion (warp_ibl/testing/mitsuba_scene.py): dome orientation, camera, geometry, materials,
lights.

Mitsuba is in the ``test`` extra, so CI runs these (on ``scalar_rgb`` where libLLVM-19 is absent); they skip
without it. The truths are the USD
DomeLight spec (computed directly in NumPy) and warp_ibl's own renders of the same Scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba", reason='Mitsuba 3 is in the test extra: pip install -e ".[test]"')

ROOT = Path(__file__).resolve().parents[1]

from scenes import lambert, rotate_x, rotate_y, usd_direction  # noqa: E402

from warp_ibl.renderer.camera import camera_from_fov, look_at  # noqa: E402
from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared  # noqa: E402
from warp_ibl.scene.description import (  # noqa: E402
    Camera,
    Environment,
    Light,
    Material,
    MeshInstance,
    Scene,
    Shape,
    Texture,
    TriangleMesh,
)
from warp_ibl.testing import mitsuba_scene as ms  # noqa: E402


@pytest.fixture(scope="module")
def mi():
    module, variant = ms.setup_mitsuba()
    return module


def warp_render(scene, camera, w, h, spp, max_depth=4):
    prepared = PreparedScene(scene, "cpu")
    settings = RenderSettings(width=w, height=h, spp=spp, max_depth=max_depth)
    return render_prepared(prepared, settings, camera=camera).image


def mitsuba_render(scene, camera, w, h, spp, max_depth=4, upsample=4):
    conv = ms.scene_to_mitsuba(scene, camera, w, h, max_depth=max_depth, env_upsample=upsample)
    return ms.render_mitsuba(conv, spp)[0]


def test_variant_is_llvm_when_libllvm19_is_installed(mi):
    _, variant = ms.setup_mitsuba()
    assert variant in ("llvm_ad_rgb", "scalar_rgb")
    if ms.find_libllvm19():
        assert variant == "llvm_ad_rgb"


def test_envmap_lookup_follows_the_usd_dome_convention(mi):
    """Mitsuba's emitter, fed by environment_for_mitsuba, returns the USD texel for every direction.

    Each texel holds a distinct value; directions are drawn inside texels (away from their edges, where
    nearest and bilinear lookups differ) and carried through a rotated, scaled dome."""
    rng = np.random.default_rng(1)
    w, h = 16, 8
    image = rng.uniform(0.1, 10.0, (h, w, 3)).astype(np.float32)
    dome = rotate_y(37.0) @ rotate_x(-20.0) @ np.diag([2.0, 2.0, 2.0, 1.0])
    env = Environment(image=image, world_from_dome=dome, scale=(1.0, 0.5, 2.0))
    i = rng.integers(0, w, 300)
    j = rng.integers(0, h, 300)
    fu, fv = rng.uniform(0.3, 0.7, (2, 300))
    local = usd_direction((i + fu) / w, (j + fv) / h)
    world = local @ dome[:3, :3].T / 2.0
    expected = image[j, i] * np.array([1.0, 0.5, 2.0])
    got = ms.envmap_eval(env, world, upsample=4)
    assert np.allclose(got, expected, rtol=2e-3), np.abs(got / expected - 1).max()


def gradient_env(w=256, h=128) -> np.ndarray:
    """Texel colour = 0.5 + 0.5 * (dome-frame direction of its centre): smooth, so both lookups agree."""
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    uu, vv = np.meshgrid(u, v)
    return (0.5 + 0.5 * usd_direction(uu, vv)).astype(np.float32)


def test_camera_and_dome_match_on_an_off_centre_camera(mi):
    """Camera rays (non-square film, expandAperture conform, aperture offsets, an oblique view) and a
    rotated dome: both renderers see the same sky in every pixel, and it is the spec's direction."""
    env = Environment(image=gradient_env(), world_from_dome=rotate_y(40.0))
    cam = Camera(world_from_camera=look_at((0, 0, 0), (1.0, 0.3, -1.0)), focal_length=20.0,
                 horizontal_aperture=24.0, vertical_aperture=30.0,
                 horizontal_aperture_offset=3.0, vertical_aperture_offset=-2.0)  # fmt: skip
    scene = Scene(camera=cam, environment=env, materials=[Material()])
    w, h = 48, 32
    a = warp_render(scene, cam, w, h, spp=16)
    b = mitsuba_render(scene, cam, w, h, spp=16)
    assert np.abs(a - b).mean() < 0.005, np.abs(a - b).mean()
    assert np.abs(a - b).max() < 0.05


def _moments(img):
    lum = img.mean(axis=2).astype(np.float64)
    total = lum.sum()
    ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    return total, (lum * xs).sum() / max(total, 1e-30), (lum * ys).sum() / max(total, 1e-30)


# (u, v) of the sun texel's centre, the dome's rotation, and where the camera looks (world).
SUNS = {
    "plus_x_horizon": (0.25, 0.5, np.eye(4)),
    "north_pole": (0.5, 0.0, np.eye(4)),  # first row: a thin wedge around +Y
    "u0_seam": (0.0, 0.4, rotate_y(180.0)),  # the first column straddles the seam; the dome turns it to +Z
}


@pytest.mark.parametrize("name", list(SUNS))
def test_one_texel_sun_lands_in_the_same_place(mi, name):
    """A one-texel sun seen directly and in a white mirror ball: same energy and position in both."""
    u, v, dome = SUNS[name]
    w, h = 32, 16
    img = np.zeros((h, w, 3), np.float32)
    col = min(int(u * w), w - 1)
    row = min(int(v * h), h - 1)
    img[row, col] = 100.0
    env = Environment(image=img, world_from_dome=dome)
    centre = usd_direction((col + 0.5) / w, (row + 0.5) / h) @ dome[:3, :3].T
    # Direct view: a camera at the origin looking at the sun texel's centre.
    up = (0.0, 0.0, -1.0) if abs(centre[1]) > 0.9 else (0.0, 1.0, 0.0)
    sky_cam = Camera(world_from_camera=look_at((0, 0, 0), centre, up), focal_length=10.0,
                     horizontal_aperture=20.0, vertical_aperture=20.0)  # fmt: skip
    empty = Scene(camera=sky_cam, environment=env, materials=[Material()])
    # Enough samples that the sun's ~1-pixel footprint is measured to ~2% (pixel coverage is binomial).
    a = warp_render(empty, sky_cam, 32, 32, spp=512)
    b = mitsuba_render(empty, sky_cam, 32, 32, spp=512)
    ta, xa, ya = _moments(a)
    tb, xb, yb = _moments(b)
    texel_solid_angle = 2.0 * np.pi / w * abs(np.cos(np.pi * row / h) - np.cos(np.pi * (row + 1) / h))
    pixel_solid_angle = (2.0 / 32) ** 2  # film [-1, 1]^2 at unit distance, 32 pixels: ~the centre pixel's
    print(name, ta, tb, 100.0 * texel_solid_angle / pixel_solid_angle)
    assert ta > 0 and abs(ta / tb - 1.0) < 0.1, (ta, tb)
    assert abs(xa - xb) < 0.5 and abs(ya - yb) < 0.5, ((xa, ya), (xb, yb))
    assert abs(xa - 15.5) < 2.0 and abs(ya - 15.5) < 2.0  # the texel centre is at the image centre
    # A white mirror ball (Schlick with F0 = 1 is exactly Mitsuba's F = 1 conductor).
    # The camera sits halfway (in angle) between +Z and the sun, so the sun's reflection faces it.
    view = centre + np.array([0.0, 0.0, 1.0])
    cam = camera_from_fov(4.0 * view / np.linalg.norm(view), (0, 0, 0), 35.0)
    mirror = Material(diffuse_color=(1, 1, 1), metallic=1.0, roughness=0.0)
    ball = Scene(camera=cam, environment=env, materials=[mirror], shapes=[Shape(kind="sphere", radius=1.0)])
    a = warp_render(ball, cam, 48, 48, spp=256)
    b = mitsuba_render(ball, cam, 48, 48, spp=256)
    ta, xa, ya = _moments(a)
    tb, xb, yb = _moments(b)
    assert ta > 0 and abs(ta / tb - 1.0) < 0.15, (ta, tb)
    assert abs(xa - xb) < 1.0 and abs(ya - yb) < 1.0, ((xa, ya), (xb, yb))


def test_race_scene_converts_and_agrees_in_the_mean(mi, shared_dir):
    """The race scene (three spheres, a floor mesh, forest.exr): everything converts, materials map to
    the expected Mitsuba plugins, and block averages of the two renders agree within noise and the
    remaining model differences (Schlick vs constant metal Fresnel, Smith G)."""
    from warp_ibl.usd.loader import load_scene

    scene = load_scene(ROOT / "usd_scenes" / "race.usda")
    prepared = PreparedScene(scene, "cpu")
    conv = ms.scene_to_mitsuba(scene, prepared.camera, 48, 48, max_depth=8)
    assert conv.skipped == []
    kinds = {k.rsplit("/", 1)[-1]: v for k, v in conv.material_kinds.items()}
    assert kinds["RoughGold"] == "conductor" and kinds["Glass"] == "dielectric"
    assert kinds["RedDiffuse"] == "lambert" and kinds["GreyDiffuse"] == "lambert"
    a = render_prepared(prepared, RenderSettings(width=48, height=48, spp=32, max_depth=8)).image
    b = ms.render_mitsuba(conv, 32)[0]
    # Clip fireflies (caustics through the glass ball onto the floor) so one sample cannot decide a block.
    blocks_a = np.minimum(a, 4.0).reshape(4, 12, 4, 12, 3).mean(axis=(1, 3, 4))
    blocks_b = np.minimum(b, 4.0).reshape(4, 12, 4, 12, 3).mean(axis=(1, 3, 4))
    assert np.allclose(blocks_a, blocks_b, rtol=0.08, atol=0.01), (blocks_a, blocks_b)


def test_mesh_instances_are_baked_into_world_space(mi):
    """Two instances of one quad: Mitsuba's scene bounds are the transformed quads' bounds."""
    quad = TriangleMesh(
        name="quad",
        points=np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32),
        triangles=np.array([[0, 1, 2], [0, 2, 3]], np.int32),
        corner_normals=np.tile(np.array([0, 0, 1], np.float32), (6, 1)),
    )
    m2 = rotate_y(90.0)
    m2[:3, 3] = (5.0, 0.0, 0.0)
    scene = Scene(materials=[Material()], meshes=[quad],
                  instances=[MeshInstance(mesh=0), MeshInstance(mesh=0, world_from_object=m2)])  # fmt: skip
    conv = ms.scene_to_mitsuba(scene, camera_from_fov((0, 0, 5), (0, 0, 0), 40.0), 8, 8)
    bbox = conv.scene.bbox()
    assert np.allclose(np.array(bbox.min), [0, 0, -1], atol=1e-5)
    assert np.allclose(np.array(bbox.max), [5, 1, 0], atol=1e-5)


def test_material_mapping():
    lam = Material(diffuse_color=(0.5, 0.2, 0.1), use_specular_workflow=True, specular_color=(0, 0, 0))
    d = ms.bsdf_dict(lam)
    assert d["type"] == "twosided" and d["bsdf"]["type"] == "diffuse"
    gold = ms.bsdf_dict(Material(diffuse_color=(1, 0.7, 0.3), metallic=1.0, roughness=0.5))["bsdf"]
    assert gold["type"] == "roughconductor" and gold["distribution"] == "ggx"
    assert np.isclose(gold["alpha"], 0.25) and gold["material"] == "none"
    assert ms.bsdf_dict(Material(metallic=1.0, roughness=0.0))["bsdf"]["type"] == "conductor"
    glass = ms.bsdf_dict(Material(transmission=1.0, roughness=0.0, ior=1.45))
    assert glass["type"] == "dielectric" and glass["int_ior"] == 1.45
    rough_glass = ms.bsdf_dict(Material(transmission=1.0, roughness=0.3))
    assert rough_glass["type"] == "roughdielectric" and np.isclose(rough_glass["alpha"], 0.09)
    plastic = ms.bsdf_dict(Material(metallic=0.25, roughness=0.5))["bsdf"]
    assert plastic["type"] == "blendbsdf" and plastic["weight"] == 0.25


# --- lights ------------------------------------------------------------------------------------------

LIGHT_AT = (1.5, 2.0, 0.0)  # above the plane, outside the camera's view


def _aimed(position, target=(0.0, 0.0, 0.0), scale=1.0) -> np.ndarray:
    """A light frame at ``position`` with its local -Z (where distant, rect and disk lights emit) at ``target``."""
    m = look_at(position, target)
    m[:3, :3] *= scale
    return m


def _cylinder_frame() -> np.ndarray:
    """A cylinder light (local X) lying along world Z at LIGHT_AT, radially scaled by 2."""
    m = np.eye(4)
    m[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]) @ np.diag([1.0, 2.0, 2.0])
    m[:3, 3] = LIGHT_AT
    return m


# One light per kind, under scales and with normalize where it matters: radiances are warp_ibl's units.
LIGHTS = {
    "distant": Light("distant", _aimed((1.0, 2.0, 0.5)), radiance=(2.0, 1.5, 1.0), angle=0.0),
    "distant_cone": Light("distant", _aimed((1.0, 2.0, 0.5)), radiance=(3.0, 3.0, 2.0), angle=10.0, normalize=True),
    "sphere": Light("sphere", _aimed(LIGHT_AT, scale=1.5), radiance=(5.0, 4.0, 3.0), radius=0.2),
    "point": Light("sphere", _aimed(LIGHT_AT), radiance=(20.0, 20.0, 10.0), radius=0.3, treat_as_point=True),
    "rect": Light(
        "rect", _aimed(LIGHT_AT, scale=1.5), radiance=(20.0, 15.0, 10.0), width=1.0, height=0.6, normalize=True
    ),  # fmt: skip
    "disk": Light("disk", _aimed(LIGHT_AT, scale=1.2), radiance=(6.0, 6.0, 4.0), radius=0.4),
    "cylinder": Light(
        "cylinder", _cylinder_frame(), radiance=(10.0, 8.0, 6.0), radius=0.1, length=1.0, normalize=True
    ),  # fmt: skip
}


def _lit_plane(light: Light) -> tuple[Scene, Camera]:
    """A grey Lambertian plane (y = 0) seen from above, lit by ``light`` alone (no dome: a black sky)."""
    cam = camera_from_fov((0.0, 6.0, 0.5), (0.0, 0.0, 0.0), 20.0)
    plane = Shape(kind="plane", axis="Y", width=6.0, length=6.0)
    return Scene(camera=cam, materials=[lambert((0.5, 0.5, 0.5))], shapes=[plane], lights=[light]), cam


@pytest.mark.parametrize("name", list(LIGHTS))
def test_a_plane_lit_by_each_light_kind_agrees(mi, name):
    """Direct light on a diffuse plane: the mean over the central region agrees within 2% (and within 4% in
    each quadrant, so a mirrored or misplaced light shows); no envmap is added; only the cone says it is an
    approximation (exact here: the plane sees the whole cone)."""
    scene, cam = _lit_plane(LIGHTS[name])
    w = h = 32
    conv = ms.scene_to_mitsuba(scene, cam, w, h, max_depth=2)
    assert conv.skipped == [] and conv.scene.environment() is None and len(conv.scene.emitters()) == 1
    assert bool(conv.approximated) == (name == "distant_cone"), conv.approximated
    a = warp_render(scene, cam, w, h, spp=256, max_depth=2)[8:24, 8:24]
    b = ms.render_mitsuba(conv, 256)[0][8:24, 8:24]
    ratio = a.mean() / b.mean()
    print(f"{name}: warp_ibl {a.mean():.5f} mitsuba {b.mean():.5f} ratio {ratio:.4f}")
    assert b.mean() > 0.01 and abs(ratio - 1.0) < 0.02, (a.mean(), b.mean())
    quadrants = [x.reshape(2, 8, 2, 8, 3).mean(axis=(1, 3)) for x in (a, b)]
    np.testing.assert_allclose(quadrants[0], quadrants[1], rtol=0.04)


@pytest.mark.parametrize("mirrored", [False, True])
def test_a_rect_lights_colour_map_and_side_match(mi, mirrored):
    """A textured rect light seen directly, then from behind: the same texels in the same place (also under
    a mirroring transform, which keeps it emitting along its -Z), and black but opaque from behind."""
    blocks = np.array([[[4, 0, 0], [0, 4, 0], [0, 0, 4]], [[4, 4, 0], [0, 4, 4], [1, 1, 1]]], np.float32)
    texture = np.kron(blocks, np.ones((8, 8, 1), np.float32))  # sharp blocks: bilinear filtering blurs little
    frame = _aimed((0.0, 0.0, -3.0), (0.0, 0.0, 0.0)) @ np.diag([-1.0 if mirrored else 1.0, 1.0, 1.0, 1.0])
    rect = Light("rect", frame, radiance=(0.5, 0.5, 0.5), width=1.5, height=1.0, texture=0)
    for eye, lit in (((0.0, 0.0, 3.0), True), ((0.0, 0.0, -6.0), False)):
        cam = camera_from_fov(eye, (0.0, 0.0, -3.0), 40.0)
        scene = Scene(camera=cam, textures=[Texture(image=texture)], lights=[rect],
                      environment=Environment(image=np.full((8, 16, 3), 0.25, np.float32)))  # fmt: skip
        a = warp_render(scene, cam, 48, 48, spp=16, max_depth=1)
        b = mitsuba_render(scene, cam, 48, 48, spp=16, max_depth=1)
        err = np.abs(a - b).mean()
        print(f"rect colour map (mirrored {mirrored}, lit side {lit}): mean |warp_ibl - mitsuba| {err:.5f}")
        assert err < 0.01, err
        inside = a[18:30, 18:30]
        if lit:  # a mirrored or upside-down map would be far off
            assert inside.max() > 1.0 and min(np.abs(a - b[::-1]).mean(), np.abs(a - b[:, ::-1]).mean()) > 10 * err
        else:
            assert np.all(inside == 0.0) and np.all(b[18:30, 18:30] == 0.0)  # the sky (0.25) does not show through


def test_light_mapping_keeps_warp_ibls_world_sizes_and_sides(mi):
    """Mitsuba's light shapes have warp_ibl's world areas (radiance was normalized by those) and emit on
    warp_ibl's side; emitters take pack_light's units."""
    from warp_ibl.lights.records import pack_light

    for name in ("sphere", "rect", "disk", "cylinder"):
        light = LIGHTS[name]
        d, note = ms.light_dict(light, Scene())
        shape = mi.load_dict(d)
        rec = pack_light(light).record
        assert note is None and np.isclose(shape.surface_area(), rec.area, rtol=1e-5), name
        assert np.allclose(d["emitter"]["radiance"]["value"], np.array(rec.radiance)), name
    rect = mi.load_dict(ms.light_dict(LIGHTS["rect"], Scene())[0])
    ps = rect.sample_position(0.0, mi.Point2f(0.5, 0.5))
    normal = np.array(ps.n, dtype=np.float64).reshape(-1)  # (3,) in scalar variants, (3, 1) in vectorized ones
    np.testing.assert_allclose(normal, np.array(pack_light(LIGHTS["rect"]).record.normal), atol=1e-5)
    d, _ = ms.light_dict(LIGHTS["distant"], Scene())
    np.testing.assert_allclose(d["direction"], -np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5]))
    assert d["type"] == "directional" and d["irradiance"]["value"] == [2.0, 1.5, 1.0]
    d, _ = ms.light_dict(LIGHTS["point"], Scene())
    assert d["type"] == "point" and np.allclose(d["intensity"]["value"], np.pi * 0.09 * np.array([20.0, 20.0, 10.0]))
    assert ms.light_dict(Light("disk", radiance=(0.0, 0.0, 0.0)), Scene()) == (None, None)


def test_scene_lighting_follows_warp_ibls_rule(mi):
    """No lights and no dome: the built-in sky; lights alone: no envmap; a light warp_ibl refuses is
    skipped with its reason."""
    cam = camera_from_fov((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), 40.0)
    assert ms.scene_to_mitsuba(Scene(camera=cam), cam, 8, 8).scene.environment() is not None
    broken = Light("rect", width=-1.0, name="broken")
    conv = ms.scene_to_mitsuba(Scene(camera=cam, lights=[broken, LIGHTS["point"]]), cam, 8, 8)
    assert conv.scene.environment() is None and len(conv.scene.emitters()) == 1
    assert len(conv.skipped) == 1 and "broken" in conv.skipped[0] and "width" in conv.skipped[0]


def _white_sky_albedo_mitsuba(mi, bsdf: dict, m: int = 400_000) -> float:
    """Green-channel albedo of a Mitsuba BSDF under a uniform sky (viewers cosine-distributed), by its sampler."""
    import drjit as dr

    _, variant = ms.setup_mitsuba()
    if variant.startswith("scalar"):
        pytest.skip("needs a vectorized Mitsuba variant (libLLVM-19)")
    rng = np.random.default_rng(5)
    u = rng.random((m, 5)).astype(np.float32)
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    wo = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - r * r))], 1).astype(np.float32)
    si = dr.zeros(mi.SurfaceInteraction3f, m)
    si.wi = mi.Vector3f(*wo.T)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    _, weight = mi.load_dict(bsdf).sample(mi.BSDFContext(), si, mi.Float(u[:, 2]), mi.Point2f(u[:, 3], u[:, 4]))
    return float(np.asarray(weight, dtype=np.float64).reshape(3, -1)[1].mean())


def _white_sky_albedo_warp(mat: Material, m: int = 400_000) -> float:
    from warp_ibl.materials.bsdf import make_surface_params
    from warp_ibl.testing.bsdf_batch import sample_batch

    rng = np.random.default_rng(6)
    u = rng.random((m, 5))
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    wo = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - r * r))], 1)
    s = make_surface_params(base_color=mat.diffuse_color, metallic=mat.metallic, alpha=mat.roughness**2, ior=mat.ior)
    out = sample_batch(s, (0.0, 0.0, 1.0), wo, u[:, 2:])
    return float(np.where(out["valid"], out["weight"][:, 1], 0.0).mean())


@pytest.mark.parametrize(
    "mat",
    [
        Material(diffuse_color=(0.45, 0.45, 0.42), ior=1.5, roughness=0.8),  # the default scene's floor
        Material(diffuse_color=(0.1, 0.25, 0.7), ior=1.5, roughness=0.35),  # its blue plastic
        Material(diffuse_color=(0.8, 0.8, 0.8), ior=1.5, roughness=0.0),  # smooth: Mitsuba's plastic
    ],
    ids=["floor", "blue_plastic", "smooth"],
)
def test_coated_diffuse_converts_with_warp_ibls_albedo(mi, mat):
    """A coated diffuse converts to a Mitsuba plastic of warp_ibl's white-sky albedo (its diffuse reflectance
    scaled by plastic_diffuse_scale). Without the scale, the default floor's Mitsuba albedo was 0.52x warp_ibl's."""
    d = ms.bsdf_dict(mat)["bsdf"]
    assert d["type"] in ("roughplastic", "plastic")
    warp = _white_sky_albedo_warp(mat)
    mitsuba = _white_sky_albedo_mitsuba(mi, d)
    assert abs(mitsuba / warp - 1.0) < 0.05, (warp, mitsuba)
