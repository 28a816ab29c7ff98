"""Opacity as coverage: alpha-tested cut-outs and stochastic transparency, in camera and shadow rays.

Truth for the cut-outs: the same scene built from exact geometry, a quad split into the opaque cells only. The
alpha texture is a block pattern of 0 and 1 read with clamp wrap, so its bilinear alpha crosses the threshold 0.5
exactly on the cell edges (away from the corners, which it rounds off within half a texel): both renders must
agree pixel by pixel (same seed: the same pixel jitter). For partial
opacity: a surface 30% opaque passes 70% of the light, unrefracted (a render without it times 0.7).
"""

import numpy as np
import pytest
from material_scenes import add_material, add_texture, black, distant_light, place, quad, white_lambert
from scenes import constant_env, render_scene

from warp_ibl.materials.preview_surface import MaterialFeatures, material_features
from warp_ibl.renderer.camera import camera_from_fov
from warp_ibl.scene.description import Environment, Scene

# Opaque (1) and cut-out (0) cells of the alpha texture, row 0 at the top (v = 1), asymmetric on purpose.
CELLS = np.array([[1, 0, 0, 1], [1, 1, 0, 0], [0, 1, 1, 1], [1, 0, 0, 0]], np.float32)
THRESHOLD = 0.5


def _alpha_image():
    """8 x 8 texels per cell: bilinear alpha rounds the cells' corners off within half a texel only."""
    alpha = np.kron(CELLS, np.ones((8, 8), np.float32))
    img = np.full((*alpha.shape, 4), 0.2, np.float32)  # rgb irrelevant
    img[..., 3] = alpha
    return img


def _cutout_material(scene, **fields) -> int:
    tex = add_texture(scene, _alpha_image(), wrap_s="clamp", wrap_t="clamp")
    return add_material(scene, **fields, opacity_texture=tex, opacity_channel=3, opacity_threshold=THRESHOLD)


def _cells(scene, corner, edge_u, edge_v, material):
    """The reference: one quad per opaque cell (cell (row, col) covers u in [col, col+1]/4, v in [3-row, 4-row]/4)."""
    corner, eu, ev = (np.asarray(x, np.float64) for x in (corner, edge_u, edge_v))
    for row, col in zip(*np.nonzero(CELLS), strict=True):
        a, b = col / 4.0, (3 - row) / 4.0
        place(scene, quad(f"cell{row}{col}", corner + a * eu + b * ev, eu / 4.0, ev / 4.0), material)


def _camera_scene(reference: bool) -> Scene:
    """A black quad (the cut-out one, or its opaque cells) in front of a constant environment."""
    scene = Scene(camera=camera_from_fov((0.3, 0.2, 4.0), (0.0, 0.0, 0.0), 40.0), environment=constant_env(1.0))
    corner, eu, ev = (-1.0, -1.0, 0.0), (2.0, 0.0, 0.0), (0.0, 2.0, 0.0)
    if reference:
        _cells(scene, corner, eu, ev, add_material(scene, **black()))
    else:
        place(scene, quad("cutout", corner, eu, ev), _cutout_material(scene, **black()))
    return scene


def _shadow_scene(reference: bool) -> Scene:
    """A white floor lit by a sun through the cut-out quad above it; the camera sees the shadow, not the quad."""
    scene = Scene(environment=Environment(image=np.zeros((8, 16, 3), np.float32)))
    scene.camera = camera_from_fov((3.0, 6.0, 2.0), (3.0, 0.0, 0.0), 45.0)
    scene.lights.append(distant_light((2.5, -1.0, 0.0), radiance=2.0))
    place(
        scene,
        quad("floor", (-10.0, 0.0, 10.0), (20.0, 0.0, 0.0), (0.0, 0.0, -20.0)),
        add_material(scene, **white_lambert()),
    )
    corner, eu, ev = (-1.0, 1.0, 1.0), (2.0, 0.0, 0.0), (0.0, 0.0, -2.0)  # facing +y
    if reference:
        _cells(scene, corner, eu, ev, add_material(scene, **black()))
    else:
        place(scene, quad("cutout", corner, eu, ev), _cutout_material(scene, **black()))
    return scene


def _agree(image, reference):
    """Pixels agree up to float32 noise, except a few on cell edges where a sample lands within rounding of it."""
    diff = np.abs(image - reference).max(axis=2)
    assert np.mean(diff > 1e-3) < 0.01, f"{np.mean(diff > 1e-3):.3%} of the pixels differ"
    return diff


def test_camera_rays_see_the_environment_exactly_where_alpha_is_below_the_threshold():
    image = render_scene(_camera_scene(False), spp=4, size=48, max_depth=1).image
    reference = render_scene(_camera_scene(True), spp=4, size=48, max_depth=1).image
    _agree(image, reference)
    # both classes are present: the quad is really cut
    assert np.mean(reference[..., 0] < 0.01) > 0.15 and np.mean(reference[..., 0] > 0.99) > 0.3


def test_shadow_rays_pass_exactly_where_alpha_is_below_the_threshold():
    image = render_scene(_shadow_scene(False), spp=4, size=48, max_depth=2).image
    reference = render_scene(_shadow_scene(True), spp=4, size=48, max_depth=2).image
    _agree(image, reference)
    lit = reference[..., 0] > 0.5 * reference[..., 0].max()
    assert 0.03 < np.mean(~lit) < 0.9  # the shadow of the opaque cells is in view


def _veil_scene(opacity: float | None, constant=False) -> Scene:
    """A gradient environment seen through a black veil of the given opacity (None: no veil)."""
    v = np.linspace(0.0, 1.0, 32, dtype=np.float32)
    env = np.stack(np.meshgrid(np.linspace(0.2, 1.0, 64, dtype=np.float32), v), axis=-1)
    env = np.concatenate([env, np.full((32, 64, 1), 0.5, np.float32)], axis=-1)
    scene = Scene(camera=camera_from_fov((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), 30.0), environment=Environment(image=env))
    if opacity is not None:
        if constant:
            material = add_material(scene, **black(), opacity=opacity)
        else:
            tex = add_texture(scene, np.full((2, 2, 1), opacity, np.float32))
            material = add_material(scene, **black(), opacity_texture=tex)
        place(scene, quad("veil", (-2.0, -2.0, 0.0), (4.0, 0.0, 0.0), (0.0, 4.0, 0.0)), material)
    return scene


@pytest.mark.parametrize("constant", [True, False])
def test_partial_opacity_passes_its_complement_unrefracted(constant):
    clear = render_scene(_veil_scene(None), spp=16, size=24, max_depth=2).image
    veiled = render_scene(_veil_scene(0.3, constant), spp=64, size=24, max_depth=2).image
    # per pixel the veil passes 70% of what the camera saw without it (no refraction moves the gradient)
    ratio = veiled.mean(axis=(0, 1)) / clear.mean(axis=(0, 1))
    np.testing.assert_allclose(ratio, 0.7, rtol=0.02)
    rows = veiled.mean(axis=(1, 2)) / clear.mean(axis=(1, 2))  # the gradient survives row by row
    np.testing.assert_allclose(rows, 0.7, rtol=0.08)


def test_partial_opacity_lets_its_complement_of_the_sunlight_through():
    def scene(veil):
        s = Scene(environment=Environment(image=np.zeros((8, 16, 3), np.float32)))
        s.camera = camera_from_fov((0.0, 5.0, 3.0), (0.0, 0.0, 0.0), 20.0)
        s.lights.append(distant_light((0.0, -1.0, 0.0), radiance=1.0))
        floor = add_material(s, **white_lambert())
        place(s, quad("floor", (-10.0, 0.0, 10.0), (20.0, 0.0, 0.0), (0.0, 0.0, -20.0)), floor)
        if veil:
            tex = add_texture(s, np.full((1, 1, 1), 0.3, np.float32))
            material = add_material(s, **black(), opacity_texture=tex)
            # far above the floor and out of the camera's view, wide enough to shade all it sees
            place(s, quad("veil", (-10.0, 20.0, 10.0), (20.0, 0.0, 0.0), (0.0, 0.0, -20.0)), material)
        return s

    lit = render_scene(scene(False), spp=4, size=16, max_depth=2).image
    shaded = render_scene(scene(True), spp=64, size=16, max_depth=2).image
    np.testing.assert_allclose(shaded.mean() / lit.mean(), 0.7, rtol=0.03)


def test_scenes_without_coverage_compile_no_alpha_test():
    opaque = _camera_scene(True)
    assert material_features(opaque.materials, opaque.textures) == MaterialFeatures()
    cut = _camera_scene(False)
    assert material_features(cut.materials, cut.textures).alpha
