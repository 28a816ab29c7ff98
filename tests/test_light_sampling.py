"""UsdLux light sampling against its pdf: chi-square per kind and for the set, selection, MIS pairs.

Each light's sampler runs from a fixed point p; its directions are binned and compared with the pdf the
light reports for a BSDF ray along each direction (area lights: intersect, then eval; cones: distant_eval),
so sampling and evaluation are checked against each other, and the pdf's integral against 1 (the quadrature
of the harness over its cells). Small lights are binned inside a cap around them: the cap's
(phi, 1 - cos) is stretched onto the whole sphere (a map of constant Jacobian), so the harness's cells
resolve a sphere of 1e-4 rad as they resolve a hemisphere. Independent truth: the geometry of the lights in
NumPy (cone angles, boundary points, visible fractions), the powers of ``records``' docstring in closed
form, binomial and chi-square statistics of counts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from scenes import rotate_x, rotate_y, translate
from scipy import stats

from warp_ibl.geometry.hit import T_MISS
from warp_ibl.lights.environment import EnvironmentOptions
from warp_ibl.lights.light_set import upload_lights
from warp_ibl.lights.records import AREA_KINDS, KIND_RECT, pack_light
from warp_ibl.lights.selection import build_alias, selection_weights
from warp_ibl.materials.bsdf import make_surface_params
from warp_ibl.scene.description import Environment, Light, Scene
from warp_ibl.testing import bsdf_batch, envmap_batch
from warp_ibl.testing import light_batch as lb
from warp_ibl.testing.chi2 import chi2_directions, sidak_alpha

wp.config.quiet = True

N_SAMPLES = 200_000
FAMILY_ALPHA = 0.01
RES_PHI, RES_COS = 40, 20
SUB = 24  # quadrature points per cell side: a light's edge crosses cells, where the pdf jumps to 0
CAP_MARGIN = 1.1  # the cap's angle over the light's largest angle from the cap's axis
CAP_TILT = 0.2  # a cone's cap is tilted off it by this fraction of its angle (its edge crosses cells)
JUMP = 1.2  # neighbouring quadrature points whose pdfs differ by more than this are refined
REFINE = 8  # quadrature points per sub-cell side next to a light's edge (``edge_refined``)
INTEGRAL_TOL = 5e-3
MISS_SHARE = 1e-3  # samples a ray along their direction may miss (rims, in float32)
PDF_MISMATCH_SHARE = 1e-2  # samples whose eval pdf may differ by 0.2% (grazing)
P0 = np.zeros(3)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotate_z(deg) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    m = np.eye(4)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    return m


def linear(a) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = a
    return m


def angle_between(a, b) -> np.ndarray:
    """Angle between unit a and unit vectors b (k, 3), accurate for tiny angles."""
    a, b = unit(a), unit(np.atleast_2d(b))
    return 2.0 * np.arctan2(np.linalg.norm(b - a, axis=-1), np.linalg.norm(b + a, axis=-1))


def frame_rows(axis) -> np.ndarray:
    """Rows (e1, e2, axis): an orthonormal frame with the axis as +Z."""
    a = unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = unit(np.cross(helper, a))
    return np.stack([e1, np.cross(a, e1), a])


def tilt(axis, angle) -> np.ndarray:
    """The axis turned by ``angle`` radians towards its frame's e1."""
    r = frame_rows(axis)
    return np.cos(angle) * r[2] + np.sin(angle) * r[0]


class Cap:
    """The cap of half-angle ``half`` around ``axis``, stretched onto the sphere: (phi, 1 - cos) ->
    (phi, (1 - cos') = 2 (1 - cos) / (1 - cos half)); solid angle scales by 2 / (1 - cos half)."""

    def __init__(self, axis, half: float):
        self.rows = frame_rows(axis)
        self.one_minus = 2.0 if half >= math.pi else 2.0 * math.sin(0.5 * half) ** 2

    def to_test(self, world) -> tuple[np.ndarray, int]:
        """Test-frame directions of world directions inside the cap, and how many lay outside."""
        local = unit(np.asarray(world, dtype=np.float64) @ self.rows.T)
        omc = 0.5 * ((local[:, 0] ** 2 + local[:, 1] ** 2) + (local[:, 2] - 1.0) ** 2)  # 1 - cos, no cancellation
        inside = omc <= self.one_minus * (1.0 + 1e-9)
        c = np.clip(1.0 - 2.0 * omc[inside] / self.one_minus, -1.0, 1.0)
        s = np.sqrt(np.maximum(0.0, 1.0 - c * c))
        phi = np.arctan2(local[inside, 1], local[inside, 0])
        return np.stack([s * np.cos(phi), s * np.sin(phi), c], axis=1), int((~inside).sum())

    def to_world(self, test) -> np.ndarray:
        omc = 0.5 * (1.0 - test[:, 2]) * self.one_minus
        s = np.sqrt(np.maximum(0.0, omc * (2.0 - omc)))
        phi = np.arctan2(test[:, 1], test[:, 0])
        return np.stack([s * np.cos(phi), s * np.sin(phi), 1.0 - omc], axis=1) @ self.rows

    def pdf(self, world_pdf):
        """The test-frame pdf of a world pdf callable, refined at the light's edges (``edge_refined``)."""
        return edge_refined(lambda t: world_pdf(self.to_world(t)) * (0.5 * self.one_minus))


def edge_refined(pdf, res_phi=RES_PHI, res_cos=RES_COS, sub=SUB, fine=REFINE):
    """``pdf`` on the harness's quadrature grid (``chi2_directions``: res * sub points per axis, phi major),
    each point where it jumps (to 0 or by more than ``JUMP`` to a neighbour, and their neighbours) replaced
    by the mean of ``fine`` x ``fine`` points in its sub-cell.

    The pdf jumps at a light's edge and, at a cylinder's silhouette, grows like 1 / sqrt(distance) (it is
    d^2 / (A cos_l) with cos_l -> 0 there): the harness's midpoint rule alone misses either by percents in
    the cells they cross, which 200 000 samples resolve."""
    n_phi, n_cos = res_phi * sub, res_cos * sub
    offsets = (np.arange(fine) + 0.5) / fine - 0.5
    off_phi, off_cos = (o.ravel() for o in np.meshgrid(offsets * 2.0 * np.pi / n_phi, offsets * 2.0 / n_cos))

    def refined(t: np.ndarray) -> np.ndarray:
        dens = np.asarray(pdf(t), dtype=np.float64)
        if len(t) != n_phi * n_cos:
            return dens
        grid = dens.reshape(n_phi, n_cos)
        edge = np.zeros(grid.shape, dtype=bool)
        for a, b in ((grid, np.roll(grid, 1, axis=0)), (grid[:, 1:], grid[:, :-1])):  # phi wraps, cos does not
            jump = np.maximum(a, b) > JUMP * np.minimum(a, b)
            if a.shape == grid.shape:
                edge |= jump | np.roll(jump, -1, axis=0)
            else:
                edge[:, 1:] |= jump
                edge[:, :-1] |= jump
        grown = edge | np.roll(edge, 1, axis=0) | np.roll(edge, -1, axis=0)
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        idx = np.flatnonzero(grown.ravel())
        if not len(idx):
            return dens
        phi = np.arctan2(t[idx, 1], t[idx, 0])[:, None] + off_phi[None, :]
        cos = np.clip(t[idx, 2][:, None] + off_cos[None, :], -1.0, 1.0)
        sin = np.sqrt(np.maximum(0.0, 1.0 - cos * cos))
        pts = np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], axis=-1).reshape(-1, 3)
        dens[idx] = np.asarray(pdf(pts), dtype=np.float64).reshape(len(idx), -1).mean(axis=1)
        return dens

    return refined


def cap_around(p, points, axis) -> Cap:
    """A cap around ``axis`` holding every direction from p to ``points`` (boundary points of a convex light,
    whose largest angle from the axis lies on them; the axis must point well inside the light, whose edge
    would otherwise pass the cap's pole, where the cells are too thin for the quadrature) or, with
    ``points`` a float, the cone of that half-angle around the axis, tilted off it."""
    if np.isscalar(points):
        spread = float(points)
        tilted = tilt(axis, CAP_TILT * spread)
        return Cap(tilted, min(math.pi, CAP_MARGIN * (spread + CAP_TILT * spread)))
    dirs = unit(np.asarray(points) - p)
    return Cap(axis, min(math.pi, CAP_MARGIN * float(angle_between(axis, dirs).max())))


def expected_counts(pmf, n: int) -> np.ndarray:
    """n draws of a (float32) pmf, in float64 summing to n (scipy's chisquare checks the sums)."""
    p = np.asarray(pmf, dtype=np.float64)
    return p / p.sum() * n


def uniform(n: int, seed: int, dim: int = 2) -> np.ndarray:
    return np.random.default_rng(seed).random((n, dim), dtype=np.float32)


# ---------------------------------------------------------------------------------------------
# The lights, seen from P0, and the geometry that bounds their directions
# ---------------------------------------------------------------------------------------------

EMIT_DOWN = rotate_x(-90.0)  # local -Z (the emission axis of rect, disk, distant) onto world -Y
SHEAR_SCALE = np.array([[2.0, 0.7, 0.4], [0.0, 0.5, 0.3], [0.0, 0.0, 1.5]])  # non-uniform scale and shear


def sphere_case(distance, radius, direction=(0.3, 1.0, -0.2)):
    c = distance * unit(direction)
    light = Light(kind="sphere", world_from_light=translate(*c), radius=radius, radiance=(2.0,) * 3)
    return light, lambda: cap_around(P0, math.asin(radius / distance), c)


def planar_boundary(rec, count=2048) -> np.ndarray:
    c, u, v = (np.array(getattr(rec, f), dtype=np.float64) for f in ("center", "axis_u", "axis_v"))
    if rec.kind == KIND_RECT:  # its corners
        return np.array([c + su * u + sv * v for su in (-1, 1) for sv in (-1, 1)])
    t = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    return c + np.cos(t)[:, None] * u + np.sin(t)[:, None] * v


def planar_case(kind, m, **size):
    light = Light(kind=kind, world_from_light=m, radiance=(3.0,) * 3, **size)

    def cap():
        rec = pack_light(light).record
        return cap_around(P0, planar_boundary(rec), np.array(rec.center))

    return light, cap


def cylinder_boundary(rec, count=2048) -> np.ndarray:
    c, h, n = (np.array(getattr(rec, f), dtype=np.float64) for f in ("center", "axis_u", "normal"))
    r = frame_rows(n)
    t = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ring = rec.radius * (np.cos(t)[:, None] * r[0] + np.sin(t)[:, None] * r[1])
    return np.concatenate([c + h + ring, c - h + ring])


CYLINDER_M = translate(0.3, 1.5, -0.2) @ rotate_y(30.0) @ rotate_z(20.0)


def cylinder_case():
    light = Light(kind="cylinder", world_from_light=CYLINDER_M, length=2.0, radius=0.3, radiance=(4.0,) * 3)

    def cap():
        rec = pack_light(light).record
        return cap_around(P0, cylinder_boundary(rec), np.array(rec.center))

    return light, cap


def cone_case(angle):
    m = rotate_y(35.0) @ rotate_x(-60.0)
    light = Light(kind="distant", world_from_light=m, radiance=(1.0,) * 3, angle=angle)
    return light, lambda: cap_around(P0, math.radians(angle) / 2, m[:3, :3] @ np.array([0.0, 0.0, 1.0]))


def cylinder_visible_fraction(rec, p) -> float:
    """Share of the side facing p: at every axial position the arc with cos(phi - phi_p) > r / D."""
    q = p - np.array(rec.center)
    n = np.array(rec.normal)
    dist = np.linalg.norm(q - n * (q @ n))
    return math.acos(min(1.0, rec.radius / dist)) / math.pi


CASES = {
    "sphere-near": sphere_case(1.5, 1.0),
    "sphere-far": sphere_case(20.0, 1.0),
    "sphere-tiny-far": sphere_case(10.0, 1.0e-3, direction=(0.0, 0.0, 1.0)),
    "sphere-tiny-oblique": sphere_case(10.0, 1.0e-3),
    "rect-oblique": planar_case(
        "rect", translate(1.5, 1.2, 0.4) @ rotate_y(30.0) @ rotate_x(-50.0), width=2.0, height=1.0
    ),
    "rect-shear": planar_case(
        "rect", translate(-0.4, 2.0, 0.7) @ EMIT_DOWN @ rotate_z(25.0) @ linear(SHEAR_SCALE), width=1.0, height=1.4
    ),
    "disk-ellipse": planar_case(
        "disk", translate(0.5, 1.5, -1.0) @ rotate_x(-120.0) @ linear(np.diag([2.0, 0.5, 1.0])), radius=0.6
    ),
    "cylinder": cylinder_case(),
    **{f"cone-{a:g}": cone_case(a) for a in (0.53, 20.0, 170.0, 250.0, 360.0)},
}
NUM_CHI2 = len(CASES) + 3  # + the set's directions, the set's picks, the alias table's picks
ALPHA = sidak_alpha(FAMILY_ALPHA, NUM_CHI2)


def run_case(name, seed=1):
    light, cap_of = CASES[name]
    packed = pack_light(light)
    rec = packed.record
    u = uniform(N_SAMPLES, seed)
    s = lb.sample_light(rec, P0, u)
    valid = s["pdf"] > 0.0
    cap = cap_of()
    test_dirs, outside = cap.to_test(s["dirs"][valid])
    res = chi2_directions(test_dirs, cap.pdf(lambda d: lb.light_pdf(rec, P0, d)[0]), N_SAMPLES, res_phi=RES_PHI,
                          res_cos=RES_COS, sub=SUB)  # fmt: skip
    return rec, s, valid, res, outside


@pytest.mark.parametrize("name", list(CASES))
def test_light_sampling_matches_its_pdf(name):
    """Chi-square of each kind's samples against its own eval pdf; the pdf integrates to the share of the
    light the point sees (1, the cylinder's facing side); samples reach the light where intersect says."""
    rec, s, valid, res, outside = run_case(name)
    assert outside == 0, f"{outside} samples outside the cap that holds the light"
    assert res.passed(ALPHA), res.message
    expected = cylinder_visible_fraction(rec, P0) if name == "cylinder" else 1.0
    assert res.pdf_integral == pytest.approx(expected, abs=INTEGRAL_TOL)
    assert valid.mean() == pytest.approx(expected, abs=4.0 * math.sqrt(expected * (1 - expected) / N_SAMPLES) + 1e-9)
    dirs = s["dirs"][valid]
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-5)
    pdf, t = lb.light_pdf(rec, P0, dirs)
    found = pdf > 0.0
    assert found.mean() > 1.0 - MISS_SHARE, f"{(~found).sum()} samples the light's eval does not see"
    if rec.kind in AREA_KINDS:
        dist = s["distance"][valid][found]
        rel = np.abs(t[found] - dist) / dist
        assert np.quantile(rel, 0.999) < 1e-3 and np.median(rel) < 1e-5
    else:
        assert np.all(s["distance"] >= T_MISS) and np.all(t >= T_MISS)
    # Sample and eval report the same pdf, up to float32 at grazing angles (a cylinder's silhouette, where
    # cos_l comes from the sampled point or the hit point).
    mismatch = ~np.isclose(pdf[found], s["pdf"][valid][found], rtol=2e-3)
    assert mismatch.mean() < PDF_MISMATCH_SHARE, f"{mismatch.sum()} samples whose eval pdf differs"


def test_a_point_inside_a_sphere_light_gets_no_sample_and_no_pdf():
    light, _ = CASES["sphere-near"]
    rec = pack_light(light).record
    inside = np.array(rec.center) + 0.5 * rec.radius * unit([1.0, 2.0, 3.0])
    s = lb.sample_light(rec, inside, uniform(1000, 2))
    assert not s["pdf"].any()
    pdf, t = lb.light_pdf(rec, inside, unit(np.random.default_rng(3).normal(size=(1000, 3))))
    assert np.all(t < T_MISS) and not pdf.any()


# ---------------------------------------------------------------------------------------------
# The light set: selection, the mixture pdf, MIS pairs
# ---------------------------------------------------------------------------------------------

SET_BOUNDS = (np.full(3, -4.0), np.full(3, 4.0))
SKY_RES = (32, 16)


def gradient_sky() -> Environment:
    """A smooth sky, brighter overhead and towards +X: its pdf varies slowly inside the test's cells."""
    w, h = SKY_RES
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    lum = 0.05 + 0.6 * np.cos(0.5 * np.pi * v)[:, None] ** 2 * (1.2 + np.cos(2 * np.pi * u))[None, :]
    return Environment(image=np.repeat(lum[..., None], 3, axis=2).astype(np.float32), name="gradient")


def set_lights() -> list[Light]:
    """Lights of different power and kind around P0, none hiding another from it (their directions are
    disjoint), with a point light (a delta: NEE alone finds it)."""
    return [
        Light(kind="sphere", world_from_light=translate(3.0, 1.0, 0.0), radius=0.8, radiance=(5.0,) * 3),
        Light(kind="sphere", world_from_light=translate(-2.0, 2.0, 1.0), radius=0.4, radiance=(20.0,) * 3),
        Light(
            kind="rect",
            world_from_light=translate(0.0, 3.0, 0.0) @ EMIT_DOWN @ rotate_z(20.0),
            width=1.5,
            height=1.0,
            radiance=(3.0,) * 3,
        ),
        Light(kind="disk", world_from_light=translate(0.0, 0.5, 3.0), radius=0.7, radiance=(2.0,) * 3),
        Light(
            kind="cylinder", world_from_light=translate(0.0, -2.0, -2.5), length=2.0, radius=0.3, radiance=(4.0,) * 3
        ),
        Light(kind="distant", world_from_light=rotate_y(-90.0), angle=20.0, radiance=(2.0,) * 3),
        Light(
            kind="sphere",
            world_from_light=translate(1.0, -1.0, 2.0),
            radius=0.1,
            treat_as_point=True,
            radiance=(50.0,) * 3,
        ),
    ]


def set_upload(lights=None, environment=True):
    scene = Scene(lights=set_lights() if lights is None else lights,
                  environment=gradient_sky() if environment else None)  # fmt: skip
    return upload_lights(scene, "cpu", EnvironmentOptions(), SET_BOUNDS)


def mixture_pdf(upload, dirs) -> np.ndarray:
    """sum_i pmf_i pdf_i(d), from the set's own BSDF-side queries (what MIS weighs with)."""
    seen = lb.set_seen(upload, P0, dirs)
    return seen["hit_pdf"] + seen["escaped_pdf"].sum(axis=1)


def independent_mixture(upload, lights, dirs) -> np.ndarray:
    """The same sum from each light's own pdf and the set's pmf table."""
    pmf = upload.data.pmf.numpy()
    total = np.zeros(len(dirs))
    for i, light in enumerate(lights):
        total += pmf[i] * lb.light_pdf(pack_light(light).record, P0, dirs)[0]
    return total + pmf[upload.data.env_slot] * envmap_batch.env_pdf_numpy(gradient_sky(), dirs)


def test_set_samples_follow_the_mixture_of_the_lights_pdfs_with_the_selection_pmf():
    upload = set_upload()
    lights = set_lights()
    pmf = upload.data.pmf.numpy()
    u = uniform(N_SAMPLES, 5, dim=3)
    s = lb.set_sample(upload, P0, u[:, 0], u[:, 1:])
    # Every light is picked as often as its pmf says (chi-square on the counts of s.light).
    counts = np.bincount(s["light"], minlength=len(pmf))
    assert stats.chisquare(counts, expected_counts(pmf, counts.sum())).pvalue >= ALPHA
    point = len(lights) - 1
    assert np.all(s["delta"] == (s["light"] == point)) and np.all(s["pdf"][s["delta"]] == pytest.approx(pmf[point]))
    smooth = ~s["delta"] & (s["pdf"] > 0.0)
    rows = frame_rows([0.3, -0.5, 0.8])  # a test frame whose poles lie on no light
    res = chi2_directions(s["dirs"][smooth] @ rows.T, edge_refined(lambda t: mixture_pdf(upload, t @ rows)), N_SAMPLES,
                          res_phi=RES_PHI, res_cos=RES_COS, sub=SUB)  # fmt: skip
    assert res.passed(ALPHA), res.message
    assert res.pdf_integral == pytest.approx(smooth.mean(), abs=INTEGRAL_TOL)
    cyl = pack_light(lights[4]).record
    assert res.pdf_integral == pytest.approx(1.0 - pmf[point] - pmf[4] * (1 - cylinder_visible_fraction(cyl, P0)),
                                             abs=INTEGRAL_TOL)  # fmt: skip
    # The set's hit / escaped agree with each light's own pdf times its pmf, everywhere.
    dirs = unit(np.random.default_rng(6).normal(size=(50_000, 3)))
    np.testing.assert_allclose(mixture_pdf(upload, dirs), independent_mixture(upload, lights, dirs), rtol=1e-4,
                               atol=1e-7)  # fmt: skip


def closed_form_power(light: Light, radius: float) -> float:
    """records' power estimate, from the description: pi A L (area lights), pi sin^2(t) L pi R^2 (a cone),
    4 pi I with I = pi r^2 L (a point light); luminance of a grey L is L."""
    L = light.radiance[0]
    if light.treat_as_point:
        return 4.0 * math.pi * math.pi * light.radius**2 * L
    area = {"sphere": lambda: 4 * math.pi * light.radius**2, "rect": lambda: light.width * light.height,
            "disk": lambda: math.pi * light.radius**2,
            "cylinder": lambda: 2 * math.pi * light.radius * light.length}  # fmt: skip
    if light.kind == "distant":
        return math.pi * math.sin(math.radians(light.angle) / 2) ** 2 * L * math.pi * radius**2
    return math.pi * area[light.kind]() * L


def test_set_pmf_is_half_by_power_and_half_uniform():
    upload = set_upload()
    radius = 0.5 * float(np.linalg.norm(SET_BOUNDS[1] - SET_BOUNDS[0]))
    powers = [closed_form_power(light, radius) for light in set_lights()]
    sky = gradient_sky()
    w, h = SKY_RES
    rows = np.cos(np.pi * np.arange(h + 1) / h)
    omega = 2 * np.pi / w * (rows[:-1] - rows[1:])
    powers.append(float((sky.image[..., 0] * omega[:, None]).sum()) / 4.0 * math.pi * radius**2)
    p = np.array(powers) / sum(powers)
    np.testing.assert_allclose(upload.data.pmf.numpy(), 0.5 * p + 0.5 / len(p), rtol=1e-5)


@pytest.mark.parametrize("surface", ["diffuse", "rough-metal"])
def test_power_heuristic_weights_of_each_light_sum_to_one(surface):
    """At NEE samples of every light: its NEE weight p^2 / (p^2 + b^2) and the weight b^2 / (b^2 + p'^2) a BSDF
    ray along the same direction gets, with p' the pdf that ray finds (hit / escaped), add up to 1."""
    params = {"diffuse": make_surface_params(base_color=(0.5,) * 3, alpha=1.0),
              "rough-metal": make_surface_params(base_color=(0.9,) * 3, metallic=1.0, alpha=0.6)}[surface]  # fmt: skip
    upload = set_upload()
    n_samples = 50_000
    u = uniform(n_samples, 7, dim=3)
    s = lb.set_sample(upload, P0, u[:, 0], u[:, 1:])
    keep = ~s["delta"] & (s["pdf"] > 0.0)
    dirs, light, p_nee = s["dirs"][keep], s["light"][keep], s["pdf"][keep]
    normal, wo = unit([0.2, 1.0, 0.3]), unit([0.5, 0.6, -0.2])
    b = bsdf_batch.pdf_batch(params, normal, wo, dirs)
    seen = lb.set_seen(upload, P0, dirs)
    lights = set_lights()
    area = np.isin(light, [i for i, x in enumerate(lights) if pack_light(x).kind in AREA_KINDS])
    p_bsdf = np.where(area, seen["hit_pdf"], 0.0)
    for j, slot in enumerate(seen["escaped_slots"]):
        p_bsdf = np.where(light == slot, seen["escaped_pdf"][:, j], p_bsdf)
    total = lb.power_heuristic_batch(p_nee, b) + lb.power_heuristic_batch(b, p_bsdf)
    assert (b > 0).mean() > 0.3  # the BSDF sees most lights: the sums are not trivially 1 + 0
    bad = np.abs(total - 1.0) > 1e-5
    assert bad.mean() < 1e-3, f"{bad.sum()} of {len(total)} pairs do not sum to 1, e.g. {total[bad][:5]}"
    assert set(np.unique(light)) == set(range(len(lights) + 1)) - {len(lights) - 1}  # all but the point light


# ---------------------------------------------------------------------------------------------
# The alias table
# ---------------------------------------------------------------------------------------------

ALIAS_WEIGHTS = [3.0, 0.0, 1.0, 0.5, 0.0, 7.0, 2.0e-3, 0.25, 0.0, 1.0]


def test_alias_table_picks_with_its_pmf_and_never_picks_zero_weights():
    pmf, prob, alias = build_alias(ALIAS_WEIGHTS)
    w = np.array(ALIAS_WEIGHTS)
    np.testing.assert_allclose(pmf, w / w.sum(), rtol=1e-6)
    n = 1_000_000
    picks = lb.alias_pick_batch(prob, alias, np.random.default_rng(8).random(n, dtype=np.float32))
    counts = np.bincount(picks, minlength=len(w))
    zero = w == 0.0
    assert not counts[zero].any()
    assert stats.chisquare(counts[~zero], expected_counts(pmf[~zero], n)).pvalue >= ALPHA
    # Stratified u: the share of each slot is its pmf up to the grid's step; the slots' edges k / N (where a
    # zero-weight slot must hand over) and the ends of [0, 1) included.
    edges = np.arange(len(w), dtype=np.float32) / np.float32(len(w))
    ends = [np.nextafter(np.float32(1), np.float32(0))]
    grid = np.concatenate([(np.arange(n) + 0.5) / n, edges, np.nextafter(edges, np.float32(1)), ends])
    counts = np.bincount(lb.alias_pick_batch(prob, alias, grid), minlength=len(w))
    assert not counts[zero].any()
    np.testing.assert_allclose(counts / len(grid), pmf, atol=len(w) * 4.0 / n)


def test_alias_table_edge_cases():
    for weights in ([0.0, 0.0, 0.0], [1.0], [0.0, 5.0], [1e-30, 1.0, 1e30]):
        pmf, prob, alias = build_alias(weights)
        picks = lb.alias_pick_batch(prob, alias, (np.arange(4096) + 0.5) / 4096)
        counts = np.bincount(picks, minlength=len(weights)) / 4096
        np.testing.assert_allclose(counts, pmf, atol=2.0 / 4096)
    assert np.all(selection_weights([0.0, 2.0, np.inf, -1.0]) == [0.0, 1.0, 0.0, 0.0])
