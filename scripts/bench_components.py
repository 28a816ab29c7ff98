"""Cost of the path tracer's building blocks, in ns per call on one CPU thread.

    python scripts/bench_components.py [--env FILE]

Each kernel calls one building block 100 times per thread on fresh random inputs; the best of 5 launches
is reported, with a random-direction baseline for reference. It answers "what limits the throughput": the
numbers add up to the cost of a bounce (intersect + NEE + BSDF sampling). Light samples: each UsdLux kind's
own sample from a point on the race floor, and a light set's queries with 1 or 100 sphere lights beside
the environment (its light pool filled, as in a render): the NEE sample (alias pick, the kind's sample, the
pmf), and the area-light hit and occlusion tests of rays leaving the floor upwards. Materials (issue 12): a
bilinear texture lookup (plain, and with a uv transform, mirror wrap, scale and bias), the alpha test of one hit
(a cut-out's opacity lookup and threshold, or a stochastic draw), a normal map (lookup, tangent frame, side test),
and the alpha-tested nearest hit against the plain one on a scene of cut-out cards; the clear coat and the
thin-walled slab through the kernel variants a scene with them compiles.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]

from warp_ibl.geometry.hit import T_MISS, Hit  # noqa: E402
from warp_ibl.geometry.scene_geometry import GeometryData, make_scene_queries, upload_geometry  # noqa: E402
from warp_ibl.geometry.shapes import AXIS_RECT, ROUND_SPHERE, ShapesData, make_shape_funcs, shape_kinds, upload_shapes  # noqa: E402
from warp_ibl.lights.default_env import load_environment, make_default_environment  # noqa: E402
from warp_ibl.lights.environment import EnvironmentOptions  # noqa: E402
from warp_ibl.lights.envmap import (  # noqa: E402
    EnvData,
    build_env_tables,
    env_eval,
    env_sample,
    pooled_sample,
    upload_env,
)
from warp_ibl.lights.light_set import LightsData, light_set_funcs, upload_lights  # noqa: E402
from warp_ibl.lights.records import LightRecord, pack_light  # noqa: E402
from warp_ibl.materials.alpha import make_alpha_queries, surface_present  # noqa: E402
from warp_ibl.materials.bsdf import SurfaceParams, bsdf_funcs, make_surface_params  # noqa: E402
from warp_ibl.materials.normal_map import mapped_normal  # noqa: E402
from warp_ibl.materials.preview_surface import MaterialRecord, build_material_array  # noqa: E402
from warp_ibl.materials.textures import TextureData, texture_sample, upload_textures  # noqa: E402
from warp_ibl.scene.description import Light, Material, MeshInstance, Scene, Texture, TriangleMesh  # noqa: E402
from warp_ibl.testing.envmap_batch import light_pool  # noqa: E402
from warp_ibl.testing.light_batch import record_sample  # noqa: E402
from warp_ibl.usd.loader import load_scene  # noqa: E402

CALLS = 100
ONE_LIGHT_RADIUS = 0.5  # the one-light set's sphere; N lights have radius ONE_LIGHT_RADIUS / sqrt(N)
MANY_LIGHTS = 100  # sphere lights in the many-light set (scripts/bench_lights.py renders the same)
LIGHT_GRID_Y = 3.5  # height of the many-light grid over the race floor
LIGHT_GRID_X, LIGHT_GRID_Z = (-4.0, 4.0), (-3.0, 3.0)  # its extent, centred on the race spheres
EMIT_DOWN = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])  # local -Z (rect, disk) to world -Y


@wp.func
def direction_from(u: wp.vec3) -> wp.vec3:
    return wp.normalize(u - wp.vec3(0.5))


def loop_kernel(data_type, body):
    """A kernel calling ``body(data, u) -> vec3`` CALLS times per thread on fresh uniform u in [0, 1)^3.

    The random numbers are drawn here and passed in: Warp passes an RNG state to a function by value.
    """

    @wp.kernel(enable_backward=False, module="unique")
    def kernel(data: data_type, out: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        rng = wp.rand_init(1, i)
        acc = wp.vec3(0.0)
        for _k in range(CALLS):
            acc += body(data, wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng)))
        out[i] = acc

    return kernel


# The race scene's camera and a wedge of directions towards its spheres and floor.
@wp.func
def race_ray(u: wp.vec3) -> wp.vec3:
    return wp.normalize(wp.vec3(u[0] - 0.5, u[1] - 0.7, -1.0))


@wp.func
def baseline_body(data: int, u: wp.vec3) -> wp.vec3:
    return direction_from(u)


def bsdf_bodies(coat: bool, thin_walled: bool):
    """(sample body, eval/pdf body) over the kernel variant a scene with (or without) a coat / thin walls compiles."""
    eval_pdf, sample, _ = bsdf_funcs(coat, thin_walled)

    @wp.func
    def bsdf_sample_body(s: SurfaceParams, u: wp.vec3) -> wp.vec3:
        return sample(s, wp.vec3(0.0, 1.0, 0.0), wp.normalize(wp.vec3(0.3, 0.9, 0.1)), u).weight

    @wp.func
    def bsdf_eval_pdf_body(s: SurfaceParams, u: wp.vec3) -> wp.vec3:
        f, pdf = eval_pdf(s, wp.vec3(0.0, 1.0, 0.0), wp.normalize(wp.vec3(0.3, 0.9, 0.1)), direction_from(u))
        return f * pdf

    return bsdf_sample_body, bsdf_eval_pdf_body


@wp.func
def env_sample_body(env: EnvData, u: wp.vec3) -> wp.vec3:
    ls = env_sample(env, wp.vec2(u[0], u[1]))
    return ls.radiance / ls.pdf


@wp.func
def pooled_sample_body(pool: wp.array(dtype=wp.vec4), u: wp.vec3) -> wp.vec3:
    ls = pooled_sample(pool, wp.vec2(u[0], u[1]))
    return ls.radiance / ls.pdf


@wp.func
def env_eval_body(env: EnvData, u: wp.vec3) -> wp.vec3:
    e = env_eval(env, direction_from(u))
    return e.radiance * e.pdf


# The shape funcs the renderer compiles for race.usda: round spheres and an axis-aligned rectangle, no uv.
RACE_KINDS = (ROUND_SPHERE, AXIS_RECT)
race_intersect, race_occluded = make_shape_funcs(RACE_KINDS, with_uv=False)


@wp.func
def intersect_body(data: ShapesData, u: wp.vec3) -> wp.vec3:
    h = race_intersect(data, wp.vec3(0.0, 1.5, 6.0), race_ray(u), 1.0e30)
    return wp.vec3(h.t, h.uv[0], h.normal[0])


@wp.func
def occluded_body(data: ShapesData, u: wp.vec3) -> wp.vec3:
    if race_occluded(data, wp.vec3(0.0, 1.5, 6.0), race_ray(u), 1.0e30):
        return wp.vec3(1.0)
    return wp.vec3(0.0)


# Light samples from a point on the race floor; s.direction * s.pdf stays finite when a sample fails.
FLOOR_POINT = wp.constant(wp.vec3(0.3, 0.0, 0.8))


@wp.struct
class LightInputs:
    rec: LightRecord
    tex: TextureData


@wp.func
def light_sample_body(data: LightInputs, u: wp.vec3) -> wp.vec3:
    s = record_sample(data.rec, data.tex, FLOOR_POINT, wp.vec2(u[0], u[1]))  # the kind's sample, by rec.kind
    return s.direction * s.pdf


@wp.struct
class SetInputs:
    lights: LightsData
    tex: TextureData


@wp.func
def upward(u: wp.vec3) -> wp.vec3:
    """A random direction into the upper hemisphere (+Y)."""
    d = direction_from(u)
    return wp.vec3(d[0], wp.abs(d[1]), d[2])


def set_bodies(key) -> dict:
    """Loop bodies of a light set's queries for this key: the NEE sample (pick + sample + pmf), the area lights
    a BSDF ray from the floor may hit (every ray asks) and whether they block a shadow ray (every NEE asks)."""
    sample, _escaped, hit, occluded = light_set_funcs(key)

    @wp.func
    def sample_body(data: SetInputs, u: wp.vec3) -> wp.vec3:
        s = sample(data.lights, data.tex, FLOOR_POINT, u[2], wp.vec2(u[0], u[1]))
        return s.direction * s.pdf

    @wp.func
    def hit_body(data: SetInputs, u: wp.vec3) -> wp.vec3:
        s = hit(data.lights, data.tex, FLOOR_POINT, upward(u), T_MISS)
        return wp.vec3(s.distance, s.pdf, 0.0)

    @wp.func
    def occluded_body(data: SetInputs, u: wp.vec3) -> wp.vec3:
        if occluded(data.lights, FLOOR_POINT, upward(u), T_MISS, -1):
            return wp.vec3(1.0)
        return wp.vec3(0.0)

    return {"sample": sample_body, "hit": hit_body, "occluded": occluded_body}


def light_translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def sphere_grid(count: int, radius: float) -> list[Light]:
    """``count`` small sphere lights on a grid over the race floor (scripts/bench_lights.py's many lights)."""
    side = int(np.ceil(np.sqrt(count)))
    cells = (np.arange(side) + 0.5) / side  # cell centres: one light sits over the middle of the spheres
    xs = LIGHT_GRID_X[0] + cells * (LIGHT_GRID_X[1] - LIGHT_GRID_X[0])
    zs = LIGHT_GRID_Z[0] + cells * (LIGHT_GRID_Z[1] - LIGHT_GRID_Z[0])
    spots = [(x, LIGHT_GRID_Y, z) for x in xs for z in zs][:count]
    return [Light(kind="sphere", world_from_light=light_translate(*c), radius=radius, radiance=(10.0,) * 3)
            for c in spots]  # fmt: skip


def light_rows(env_desc, pool, bounds) -> list[tuple[str, float]]:
    """ns per light sample: each kind alone, then light sets of 1 and 100 spheres beside the environment."""
    tex = upload_textures([], "cpu")
    emit_down = light_translate(0.0, 3.0, 0.0) @ EMIT_DOWN
    kinds = [
        ("sphere", Light(kind="sphere", world_from_light=light_translate(0.0, 3.0, 0.0), radius=0.5)),
        ("rect", Light(kind="rect", world_from_light=emit_down, width=1.0, height=0.5)),
        ("disk", Light(kind="disk", world_from_light=emit_down, radius=0.5)),
        ("cylinder", Light(kind="cylinder", world_from_light=light_translate(0.0, 3.0, 0.0), length=1.0, radius=0.1)),
        ("distant, 10 degree cone", Light(kind="distant", angle=10.0)),
        ("point (treatAsPoint)", Light(kind="sphere", world_from_light=light_translate(0.0, 3.0, 0.0),
                                       treat_as_point=True)),
    ]  # fmt: skip
    rows = []
    kernel = loop_kernel(LightInputs, light_sample_body)
    for name, light in kinds:
        data = LightInputs()
        data.rec = pack_light(light).record
        data.tex = tex
        rows.append((f"light sample, {name}", time_kernel(kernel, [data])))
    for count in (1, MANY_LIGHTS):
        radius = ONE_LIGHT_RADIUS / np.sqrt(count)  # the same total area, hence power
        upload = upload_lights(Scene(environment=env_desc, lights=sphere_grid(count, radius)), "cpu",
                               EnvironmentOptions(), bounds)  # fmt: skip
        environment = upload.data.environment
        environment.pool = pool
        environment.use_pool = 1
        upload.data.environment = environment  # struct fields are copied on assignment: set it whole
        data = SetInputs()
        data.lights = upload.data
        data.tex = tex
        lights = f"{count} sphere{'s' if count > 1 else ''} + env"
        for query, body in set_bodies(upload.key).items():
            rows.append((f"light set {query}, {lights}", time_kernel(loop_kernel(SetInputs, body), [data])))
    return rows


TEXTURE_SIZE = 1024  # texels per side of the benchmark textures (RGBA float: 16 MiB, past the caches)
CARDS = 64  # cut-out cards in the alpha-tested query's scene


@wp.struct
class MaterialInputs:
    materials: wp.array(dtype=MaterialRecord)
    tex: TextureData


@wp.func
def lookup_plain_body(data: MaterialInputs, u: wp.vec3) -> wp.vec3:
    c = texture_sample(data.tex, 0, wp.vec2(u[0], u[1]))
    return wp.vec3(c[0], c[1], c[3])


@wp.func
def lookup_transformed_body(data: MaterialInputs, u: wp.vec3) -> wp.vec3:
    c = texture_sample(data.tex, 1, wp.vec2(u[0], u[1]))
    return wp.vec3(c[0], c[1], c[3])


@wp.func
def material_hit(material: int, u: wp.vec3) -> Hit:
    h = Hit()
    h.t = 1.0
    h.normal = wp.vec3(0.0, 1.0, 0.0)
    h.geo_normal = wp.vec3(0.0, 1.0, 0.0)
    h.uv = wp.vec2(u[0], u[1])
    h.material = material
    h.tangent = wp.vec4(1.0, 0.0, 0.0, 1.0)
    return h


@wp.func
def alpha_cutout_body(data: MaterialInputs, u: wp.vec3) -> wp.vec3:
    if surface_present(data.materials, data.tex, material_hit(0, u), int(u[2] * 1.0e6), 0):
        return wp.vec3(1.0)
    return wp.vec3(0.0)


@wp.func
def alpha_stochastic_body(data: MaterialInputs, u: wp.vec3) -> wp.vec3:
    if surface_present(data.materials, data.tex, material_hit(1, u), int(u[2] * 1.0e6), 0):
        return wp.vec3(1.0)
    return wp.vec3(0.0)


@wp.func
def normal_map_body(data: MaterialInputs, u: wp.vec3) -> wp.vec3:
    return mapped_normal(data.materials, data.tex, material_hit(2, u), wp.normalize(wp.vec3(0.3, 0.9, 0.1)))


def material_inputs() -> MaterialInputs:
    """Two RGBA textures (the second transformed, mirrored, scaled and biased) and three materials: a cut-out, a
    stochastic 50% veil and a normal map, all reading them."""
    img = np.random.default_rng(2).random((TEXTURE_SIZE, TEXTURE_SIZE, 4)).astype(np.float32)
    textures = [
        Texture(img, "plain"),
        Texture(img, "transformed", scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0), wrap_s="mirror", wrap_t="clamp",
                uv_transform=(0.8, -0.6, 0.1, 0.6, 0.8, 0.2)),
    ]  # fmt: skip
    materials = [
        Material(opacity_texture=0, opacity_channel=3, opacity_threshold=0.5),
        Material(opacity=0.5),
        Material(normal_texture=1),
    ]
    data = MaterialInputs()
    data.materials = build_material_array(materials, "cpu")
    data.tex = upload_textures(textures, "cpu")
    return data


def cards_scene(cut: bool) -> Scene:
    """CARDS parallel unit quads stacked along -z in front of the camera ray wedge, cut out in a fine checker."""
    checker = (np.indices((64, 64)).sum(axis=0) % 2).astype(np.float32)
    img = np.stack([checker] * 4, axis=-1)
    pts, tris, uvs = [], [], []
    for k in range(CARDS):
        z = -2.0 - 0.1 * k
        base = len(pts)
        pts += [(-4.0, -3.0, z), (4.0, -3.0, z), (4.0, 3.0, z), (-4.0, 3.0, z)]
        tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        uvs += [(0, 0), (1, 0), (1, 1), (0, 0), (1, 1), (0, 1)]
    n = np.tile((0.0, 0.0, 1.0), (3 * len(tris), 1)).astype(np.float32)
    mesh = TriangleMesh("cards", np.array(pts, np.float32), np.array(tris, np.int32), n, np.array(uvs, np.float32))
    material = Material(opacity_texture=0, opacity_channel=3, opacity_threshold=0.5) if cut else Material()
    return Scene(materials=[material], textures=[Texture(img, "checker")], meshes=[mesh],
                 instances=[MeshInstance(0)])  # fmt: skip


@wp.struct
class CardsInputs:
    geometry: GeometryData
    materials: wp.array(dtype=MaterialRecord)
    tex: TextureData


def cards_bodies(intersect):
    """Loop bodies of the plain and the alpha-tested nearest hit over the cards, for a scene's ``intersect``."""
    alpha_intersect, _ = make_alpha_queries(intersect)

    @wp.func
    def plain_body(data: CardsInputs, u: wp.vec3) -> wp.vec3:
        d = wp.normalize(wp.vec3(u[0] - 0.5, u[1] - 0.5, -1.0))
        return wp.vec3(intersect(data.geometry, wp.vec3(0.0), d, 1.0e30, 0.0).t, 0.0, 0.0)

    @wp.func
    def alpha_body(data: CardsInputs, u: wp.vec3) -> wp.vec3:
        d = wp.normalize(wp.vec3(u[0] - 0.5, u[1] - 0.5, -1.0))
        h = alpha_intersect(data.geometry, data.materials, data.tex, wp.vec3(0.0), d, 1.0e30, 0.0, 7)
        return wp.vec3(h.t, 0.0, 0.0)

    return plain_body, alpha_body


def cards_rows() -> list[tuple[str, float]]:
    """ns per nearest-hit query on the cards: plain (opaque cards) and alpha-tested (cut-out cards)."""
    rows = []
    for cut in (False, True):
        scene = cards_scene(cut)
        geometry = upload_geometry(scene, "cpu")
        plain_body, alpha_body = cards_bodies(make_scene_queries(geometry)[0])
        data = CardsInputs()
        data.geometry = geometry.data
        data.materials = build_material_array(scene.materials, "cpu")
        data.tex = upload_textures(scene.textures, "cpu")
        if cut:
            name = f"alpha-tested nearest hit, {CARDS} checker cut-out cards"
            rows.append((name, time_kernel(loop_kernel(CardsInputs, alpha_body), [data], threads=2000)))
        else:
            name = f"plain nearest hit, {CARDS} opaque cards"
            rows.append((name, time_kernel(loop_kernel(CardsInputs, plain_body), [data], threads=2000)))
    return rows


def material_rows() -> list[tuple[str, float]]:
    data = material_inputs()
    size = f"{TEXTURE_SIZE}^2 RGBA"
    bodies = [
        (f"texture lookup ({size}, bilinear, repeat)", lookup_plain_body),
        (f"texture lookup ({size}, uv transform, mirror/clamp, scale+bias)", lookup_transformed_body),
        ("alpha test, cut-out (opacity lookup + threshold)", alpha_cutout_body),
        ("alpha test, stochastic (constant opacity 0.5)", alpha_stochastic_body),
        ("normal map (lookup + tangent frame)", normal_map_body),
    ]
    return [(name, time_kernel(loop_kernel(MaterialInputs, body), [data])) for name, body in bodies]


def time_kernel(kernel, inputs, threads=20000, repeats=5) -> float:
    out = wp.zeros(threads, dtype=wp.vec3, device="cpu")
    wp.launch(kernel, dim=16, inputs=[*inputs, out], device="cpu")  # compile and warm up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        wp.launch(kernel, dim=threads, inputs=[*inputs, out], device="cpu")
        wp.synchronize_device("cpu")
        best = min(best, time.perf_counter() - t0)
    return best / threads / CALLS * 1e9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    shared_forest = ROOT.parent / "shared" / "hdri" / "forest.exr"
    ap.add_argument("--env", default=str(shared_forest) if shared_forest.is_file() else None)
    args = ap.parse_args()
    env_desc = load_environment(args.env) if args.env else make_default_environment()
    env = upload_env(build_env_tables(env_desc), "cpu")
    race_shapes = load_scene(ROOT / "usd_scenes" / "race.usda").shapes
    assert shape_kinds(race_shapes) == RACE_KINDS
    shapes = upload_shapes(race_shapes, "cpu")
    glass = dict(base_color=(1, 1, 1), dielectric=True)
    materials = {  # name: (parameters, the scene has a coat, the scene has thin walls)
        "Lambert": (make_surface_params(base_color=(0.5, 0.5, 0.5), use_specular_workflow=True, alpha=1.0), 0, 0),
        "coated diffuse": (make_surface_params(base_color=(0.5, 0.5, 0.5), alpha=0.25), 0, 0),
        "rough gold": (make_surface_params(base_color=(1.0, 0.71, 0.29), metallic=1.0, alpha=0.2), 0, 0),
        "smooth glass": (make_surface_params(**glass, alpha=0.0), 0, 0),
        "clear coat 0.05 over rough diffuse": (make_surface_params(alpha=0.25, coat=1.0, coat_alpha=0.05), 1, 0),
        "thin-walled smooth glass": (make_surface_params(**glass, alpha=0.0, thin_walled=True), 0, 1),
        "thin-walled rough glass (alpha 0.1)": (make_surface_params(**glass, alpha=0.1, thin_walled=True), 0, 1),
    }
    rows = [("random direction (baseline)", time_kernel(loop_kernel(int, baseline_body), [0]))]
    for name, (s, coat, thin) in materials.items():
        sample_body, eval_pdf_body = bsdf_bodies(bool(coat), bool(thin))
        rows.append((f"bsdf_sample, {name}", time_kernel(loop_kernel(SurfaceParams, sample_body), [s])))
        rows.append((f"bsdf_eval_pdf, {name}", time_kernel(loop_kernel(SurfaceParams, eval_pdf_body), [s])))
    rows.append((f"env_sample ({env_desc.name})", time_kernel(loop_kernel(EnvData, env_sample_body), [env])))
    pool = light_pool(env, seed=1)
    pool_type = wp.array(dtype=wp.vec4)
    rows.append((f"light pool pick ({env_desc.name})", time_kernel(loop_kernel(pool_type, pooled_sample_body), [pool])))
    rows.append((f"env_eval ({env_desc.name})", time_kernel(loop_kernel(EnvData, env_eval_body), [env])))
    race = "race: 3 spheres + plane"
    rows.append((f"shapes intersect ({race})", time_kernel(loop_kernel(ShapesData, intersect_body), [shapes])))
    rows.append((f"shapes occluded ({race})", time_kernel(loop_kernel(ShapesData, occluded_body), [shapes])))
    rows += light_rows(env_desc, pool, (np.full(3, -5.0), np.full(3, 5.0)))
    rows += material_rows()
    rows += cards_rows()
    width = max(48, max(len(name) for name, _ in rows))
    print(f"{'building block':<{width}} {'ns/call':>8}")
    for name, ns in rows:
        print(f"{name:<{width}} {ns:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
