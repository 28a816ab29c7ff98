"""Which paths make a scene's largest samples: the integrator's FIREFLY_LOG record, summed by path class.

    python scripts/bench_fireflies.py [--scene default] [--size 128] [--spp 256] [--threshold 50] [--seed 0]
                                      [--top 15]
    python scripts/bench_fireflies.py --floor [--unscaled] [--size 64] [--spp 1024]
    python scripts/bench_fireflies.py --lobes
    python scripts/bench_fireflies.py --per-sample [--scene default] [--size 128] [--spp 16] [--seeds 32]

A child process sets ``warp_ibl.renderer.integrator.FIREFLY_LOG`` before its kernel is built and renders the
scene of ``scripts/bench_error.py``'s suite on one thread; every contribution whose largest channel exceeds
``--threshold`` is printed by the kernel (``FF`` lines). Here they are grouped by path class (the event: NEE,
escaped ray or area light; the materials and the lobes of the vertices before it) and each class's share of
the image's relMSE is estimated against the suite's converged reference (the same cache and key as
bench_equal_time, made on first use): a contribution c to a pixel of N samples adds about (c / N)^2 / (ref^2
+ 0.01) / pixels. The largest single contributions are listed with their path.

``--floor``: the default scene's floor (UsdPreviewSurface, diffuse 0.45, ior 1.5, roughness 0.8) in warp_ibl, in
Mitsuba as ``warp_ibl.testing.mitsuba_scene`` converts it, and in the formula of OpenUSD's own implementation
(Storm's ``previewSurface.glslfx``: diffuse / pi (1 - F(e.h)) plus a Schlick-GGX lobe): directional albedo and
f cos towards the sky's sun, then the floor's mean radiance at max depth 2 (direct light) in both renderers.

``--lobes``: how well warp_ibl samples the floor: per viewing angle, the second moment of its sample weight
E[w^2] / E[w]^2 (1 would be sampling exactly proportional to f cos) with its lobe-selection probability, with the
best constant probability found by a scan, and with 0.5; and the same moment of Mitsuba's converted roughplastic.

``--per-sample``: the error per sample of both renderers, independent of the machine's load: ``--seeds`` renders
of ``--spp`` each (warp_ibl with its default sampler, Mitsuba with ``independent``), relMSE against each one's
converged reference (bench_equal_time's cache), printed as the mean over seeds (fireflies make it heavy-tailed),
the median, and the mean x spp.
"""

import argparse
import collections
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KINDS = {1: "NEE", 2: "escaped", 3: "area light"}
LOBES = {0: "diffuse", 1: "spec", 2: "delta", 3: "spec-delta", 4: "trans", 5: "spec-trans", 6: "delta-trans",
         7: "spec-delta-trans"}  # fmt: skip


def parse_line(line: str) -> dict | None:
    parts = line.split()
    if len(parts) != 15 or parts[0] != "FF":
        return None
    x, y, sample, depth, kind = (int(p) for p in parts[1:6])
    mats, lobes = int(parts[6], 16), int(parts[7], 8)
    m, mis, w0, w1, rr, pdf_b, pdf_l = (float(p) for p in parts[8:15])
    return dict(x=x, y=y, sample=sample, depth=depth, kind=kind, mats=mats, lobes=lobes, value=m, mis=mis, w0=w0,
                w1=w1, rr=rr, pdf_bsdf=pdf_b, pdf_light=pdf_l)  # fmt: skip


def digits(code: int, base: int, count: int) -> list[int]:
    out = []
    for _ in range(count):
        out.append(code % base)
        code //= base
    return out[::-1]


def describe(rec: dict, names: list[str]) -> str:
    """'Floor:diffuse > Chrome:delta > escaped' style path text (first vertex first)."""
    n_lobes = rec["depth"]  # vertices with a sampled lobe before the event's segment
    lobes = digits(rec["lobes"], 8, n_lobes)
    n_mats = n_lobes + (1 if rec["kind"] == 1 else 0)  # NEE: the vertex it samples from has no lobe yet
    mats = digits(rec["mats"], 16, n_mats)
    steps = []
    for i, m in enumerate(mats):
        name = names[m - 1] if 0 < m <= len(names) else f"mat{m - 1}"
        steps.append(f"{name}:{LOBES.get(lobes[i], lobes[i])}" if i < len(lobes) else name)
    return " > ".join(steps + [KINDS.get(rec["kind"], str(rec["kind"]))])


def probe(args) -> None:
    """Child: render with FIREFLY_LOG and print the FF lines (the kernel's printf) and a JSON line on stderr."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import warp_ibl.renderer.integrator as integrator

    integrator.FIREFLY_LOG = float(args.threshold)
    import bench_error as be

    from warp_ibl.renderer.passes import PreparedScene, render_prepared

    bs = {b.name: b for b in be.suite()}[args.scene]
    prepared = PreparedScene(bs.build())
    settings = be.warp_settings(args.size, spp=args.spp, seed=args.seed)
    settings.threads = 1
    res = render_prepared(prepared, settings)
    np.save(args.image_out, res.image)
    names = [m.name.rsplit("/", 1)[-1] for m in prepared.scene.materials]
    sys.stderr.write("JSON " + json.dumps({"names": names, "spp": res.spp, "seconds": res.seconds}) + "\n")


def reference(scene: str, size: int) -> np.ndarray:
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_error as be

    from warp_ibl.renderer.passes import PreparedScene

    bs = {b.name: b for b in be.suite()}[scene]
    mode = be.MODES["full"]
    cap = bs.ref_cap_s or mode["ref_cap_s"]
    key = be.reference_key(bs.name, bs.files, "warp_ibl", size, mode["ref_spp"], cap)
    path = be.CACHE / f"{key}.npz"
    if not path.is_file():
        prepared = PreparedScene(bs.build())
        return be.cached_reference(
            key, lambda n, seed: be.warp_half(prepared, size, n, seed, cap), mode["ref_spp"], False
        ).image
    return np.load(path)["image"]


FLOOR = dict(diffuse_color=(0.45, 0.45, 0.42), ior=1.5, roughness=0.8, metallic=0.0)
SUN_THETA = 55.0  # the built-in sky's sun is 35 degrees up


def _dirs(theta_deg, phi_deg) -> np.ndarray:
    t, p = np.radians(np.asarray(theta_deg, float)), np.radians(np.asarray(phi_deg, float))
    t, p = np.broadcast_arrays(t, p)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)


def storm_preview_surface(wo: np.ndarray, wi: np.ndarray, base: float, ior: float, roughness: float) -> np.ndarray:
    """f cos_i of OpenUSD's reference GLSL (usdImaging previewSurface.glslfx, evaluateLight, metallic 0): diffuse
    base / pi (1 - F), specular F D G / (4 cos_i cos_o) with Schlick F(e.h) from F0 = ((1 - ior)/(1 + ior))^2 to
    F90 = 1, GGX D with alpha = roughness^2 and Schlick-GGX G (k = alpha / 2); its EPSILON guards left out."""
    h = wo + wi
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    ndl, nde, ndh, edh = wi[:, 2], wo[:, 2], h[:, 2], np.sum(h * wo, -1)
    r = (1.0 - ior) / (1.0 + ior)
    f = r * r + (1.0 - r * r) * np.maximum(0.0, 1.0 - edh) ** 5
    a = roughness * roughness
    d = a * a / (np.pi * (ndh**2 * (a * a - 1.0) + 1.0) ** 2)
    k = 0.5 * a
    g = nde / (nde * (1.0 - k) + k) * ndl / (ndl * (1.0 - k) + k)
    return (base / np.pi * (1.0 - f) + f * d * g / (4.0 * ndl * nde)) * ndl


def floor_report(args) -> None:
    """The floor's three models side by side, then its direct-light radiance in both renderers' renders."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_error as be

    from warp_ibl.materials.bsdf import make_surface_params
    from warp_ibl.renderer.passes import PreparedScene, RenderSettings, render_prepared
    from warp_ibl.scene.description import Material
    from warp_ibl.testing import mitsuba_scene as ms
    from warp_ibl.testing.bsdf_batch import eval_pdf_batch

    mi, variant = ms.setup_mitsuba()
    if args.unscaled:  # the conversion before CONVERSION_VERSION 2: the base colour as Mitsuba's diffuse reflectance
        ms.plastic_diffuse_scale = lambda *a: np.ones(3)
    mat = Material(**FLOOR)
    alpha = FLOOR["roughness"] ** 2
    s = make_surface_params(base_color=FLOOR["diffuse_color"], alpha=alpha, ior=FLOOR["ior"])
    converted = mi.load_dict(ms.bsdf_dict(mat)["bsdf"])
    rng = np.random.default_rng(1)
    u = rng.random((200_000, 2))
    wi = _dirs(np.degrees(np.arccos(u[:, 0])), 360.0 * u[:, 1])  # uniform over the hemisphere: pdf 1 / (2 pi)
    n = np.array([0.0, 0.0, 1.0])
    base = FLOOR["diffuse_color"][1]

    def models(wo, wis):
        w = eval_pdf_batch(s, n, wo, wis)[0][:, 1].astype(np.float64)
        m = ms._bsdf_eval_local(mi, variant, converted, np.broadcast_to(wo, wis.shape), wis)
        return w, m, storm_preview_surface(np.broadcast_to(wo, wis.shape), wis, base, FLOOR["ior"], FLOOR["roughness"])

    print(f"floor {FLOOR}; Mitsuba: {ms.bsdf_dict(mat)['bsdf']['type']} as converted ({variant})")
    print("\n| cos_o | albedo warp_ibl | Mitsuba | Storm (OpenUSD GLSL) |\n|---|---|---|---|")
    for theta in (85.0, 75.0, 60.0, 45.0, 0.0):
        w, m, st = models(_dirs(theta, 0.0)[0], wi)
        print(f"| {np.cos(np.radians(theta)):.2f} | {2 * np.pi * w.mean():.3f} | {2 * np.pi * m.mean():.3f} | "
              f"{2 * np.pi * st.mean():.3f} |")  # fmt: skip
    print(f"\nf cos towards the sun ({90 - SUN_THETA:.0f} deg up), viewer at theta_o, azimuth from the sun's phi:")
    print("| theta_o | phi | warp_ibl | Mitsuba | Storm | warp_ibl / Mitsuba | warp_ibl / Storm |")
    print("|---|---|---|---|---|---|---|")
    for theta in (80.0, 70.0, 45.0):
        for phi in (0.0, 90.0, 180.0):
            w, m, st = models(_dirs(theta, 0.0)[0], _dirs(SUN_THETA, phi))
            print(f"| {theta:.0f} | {phi:.0f} | {w[0]:.4f} | {m[0]:.4f} | {st[0]:.4f} | {w[0] / m[0]:.2f} | "
                  f"{w[0] / st[0]:.2f} |")  # fmt: skip
    bs = {b.name: b for b in be.suite()}["default"]
    scene = bs.build()
    prepared = PreparedScene(scene)
    settings = RenderSettings(width=args.size, height=args.size, spp=args.spp, max_depth=2, aovs=("albedo",))
    res = render_prepared(prepared, settings)
    floor = np.all(np.abs(res.aovs["albedo"] - np.asarray(FLOOR["diffuse_color"], np.float32)) < 1e-3, axis=2)
    conv = ms.scene_to_mitsuba(scene, prepared.camera, args.size, args.size, max_depth=2)
    mimg = ms.render_mitsuba(conv, args.spp)[0]
    wv, mv = res.image[floor][:, 1], mimg[floor][:, 1]
    ratio = wv / np.maximum(mv, 1e-6)
    print(
        f"\nmax depth 2, {args.size} px, {args.spp} spp, {int(floor.sum())} floor pixels: mean radiance warp_ibl "
        f"{wv.mean():.4f}, Mitsuba {mv.mean():.4f}, ratio of means {wv.mean() / mv.mean():.3f}; per pixel "
        f"median {np.median(ratio):.3f}, 10-90% {np.percentile(ratio, 10):.3f}-{np.percentile(ratio, 90):.3f}"
    )


def spec_probability(s, cos_o: float) -> float:
    """warp_ibl's probability of sampling the floor's specular lobe at this cos_o (bsdf.opaque_spec_probability)."""
    import warp as wp

    from warp_ibl.materials.bsdf import SurfaceParams, opaque_spec_probability

    @wp.kernel(enable_backward=False)
    def probability(s: SurfaceParams, cos_o: float, out: wp.array(dtype=float)):
        out[0] = opaque_spec_probability(s, cos_o)

    out = wp.zeros(1, dtype=float)
    wp.launch(probability, 1, inputs=[s, float(cos_o), out])
    return float(out.numpy()[0])


def lobes_report() -> None:
    """Second moments of the floor's sample weights: warp_ibl's lobe choice against the best constant one."""
    from warp_ibl.materials.bsdf import make_surface_params
    from warp_ibl.scene.description import Material
    from warp_ibl.testing import mitsuba_scene as ms
    from warp_ibl.testing.bsdf_batch import eval_pdf_batch, sample_batch

    alpha = FLOOR["roughness"] ** 2
    s = make_surface_params(base_color=FLOOR["diffuse_color"], alpha=alpha, ior=FLOOR["ior"])
    rng = np.random.default_rng(0)
    m = 1_000_000
    u = rng.random((m, 2))
    ct = np.sqrt(u[:, 0])
    wi = _dirs(np.degrees(np.arccos(ct)), 360.0 * u[:, 1])  # cosine-distributed: q_cos = cos / pi
    q_cos = ct / np.pi
    n = np.array([0.0, 0.0, 1.0])
    mi, variant = ms.setup_mitsuba()
    converted = mi.load_dict(ms.bsdf_dict(Material(**FLOOR))["bsdf"])
    print("| cos_o | albedo | warp_ibl p_spec | E[w^2]/E[w]^2 | best constant p: moment | p = 0.5 | Mitsuba |")
    print("|---|---|---|---|---|---|---|")
    for co in (0.1, 0.2, 0.3, 0.5, 0.8, 1.0):
        wo = _dirs(np.degrees(np.arccos(co)), 0.0)[0]
        f, pdf = eval_pdf_batch(s, n, wo, wi)
        f, pdf = f[:, 1].astype(np.float64), pdf.astype(np.float64)
        probe = sample_batch(s, n, wo, rng.random((200_000, 3)))
        w_probe = np.where(probe["valid"], probe["weight"][:, 1], 0.0)
        albedo = float(np.mean(f / q_cos))
        p_spec = spec_probability(s, co)
        q_spec = np.maximum(pdf - (1.0 - p_spec) * q_cos, 0.0) / max(p_spec, 1e-6)

        def moment(p, f=f, q_spec=q_spec, albedo=albedo):
            q = (1.0 - p) * q_cos + p * q_spec
            return float(np.mean(f * f / (q * q_cos))) / albedo**2

        scan = np.linspace(0.02, 0.98, 49)
        vals = [moment(p) for p in scan]
        best = int(np.argmin(vals))
        own = float(np.mean(w_probe**2)) / float(np.mean(w_probe)) ** 2
        mw = _mitsuba_weights(mi, variant, converted, wo, rng)
        mits = float(np.mean(mw**2)) / float(np.mean(mw)) ** 2
        print(f"| {co:.1f} | {albedo:.3f} | {p_spec:.3f} | {own:.3f} | {scan[best]:.2f}: {vals[best]:.3f} | "
              f"{moment(0.5):.3f} | {mits:.3f} |")  # fmt: skip


def _mitsuba_weights(mi, variant, bsdf, wo, rng, m: int = 200_000) -> np.ndarray:
    import drjit as dr

    if variant.startswith("scalar"):
        return np.array([np.nan])
    si = dr.zeros(mi.SurfaceInteraction3f, m)
    si.wi = mi.Vector3f(*(float(c) for c in wo))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    u = rng.random((m, 3)).astype(np.float32)
    _, w = bsdf.sample(mi.BSDFContext(), si, mi.Float(u[:, 0]), mi.Point2f(u[:, 1], u[:, 2]))
    return np.asarray(w, dtype=np.float64).reshape(3, -1)[1]


def per_sample_report(args) -> None:
    """relMSE at a fixed spp over many seeds, warp_ibl and Mitsuba, each against its own reference."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import bench_equal_time as bet

    be = bet.be
    from warp_ibl.renderer.passes import PreparedScene, render_prepared
    from warp_ibl.testing.mitsuba_scene import render_mitsuba, scene_to_mitsuba, setup_mitsuba

    _, variant = setup_mitsuba()
    bs = {b.name: b for b in be.suite()}[args.scene]
    scene = bs.build()
    extra = None
    parallel = bet.parallel_suns(scene)
    if parallel is not None:
        scene, extra = parallel, {"distant_lights": "parallel"}
    prepared = PreparedScene(scene, "cpu")
    conv = scene_to_mitsuba(scene, prepared.camera, args.size, args.size, max_depth=be.MAX_DEPTH)
    wref, mref = bet.references(bs, prepared, scene, conv, variant, args.size, extra)
    rows = {f"warp_ibl {args.warp_sampler or 'default sampler'}": [], f"mitsuba {variant} independent": []}
    for seed in range(args.seeds):
        cfg = {"sampler": args.warp_sampler} if args.warp_sampler else None
        res = render_prepared(prepared, be.warp_settings(args.size, spp=args.spp, seed=SEED_BASE + seed, cfg=cfg))
        rows[next(iter(rows))].append(be.error_metrics(res.image, wref)["relmse"])
        if not args.no_mitsuba:
            img = render_mitsuba(conv, args.spp, seed=SEED_BASE + seed)[0]
            rows[f"mitsuba {variant} independent"].append(be.error_metrics(img, mref)["relmse"])
    print(f"{args.scene}, {args.size} px, {args.spp} spp, {args.seeds} seeds (floors: warp_ibl {wref.floor:.3g}, "
          f"Mitsuba {mref.floor:.3g})")  # fmt: skip
    print("| renderer | relMSE mean | median | mean x spp |\n|---|---|---|---|")
    for name, vals in rows.items():
        if not vals:
            continue
        print(f"| {name} | {np.mean(vals):.4g} | {np.median(vals):.4g} | {np.mean(vals) * args.spp:.4g} |")


SEED_BASE = 500


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="default")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--threshold", type=float, default=50.0, help="log contributions above this (largest channel)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--floor", action="store_true", help="compare the default floor's models (see above)")
    ap.add_argument("--lobes", action="store_true", help="the floor's sampling: second moments of its weights")
    ap.add_argument("--per-sample", action="store_true", help="relMSE at --spp over --seeds, both renderers")
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--warp-sampler", default=None, help="--per-sample: warp_ibl's sampler (default: its default)")
    ap.add_argument("--no-mitsuba", action="store_true", help="--per-sample: warp_ibl only")
    ap.add_argument("--unscaled", action="store_true", help="--floor with the plastic's diffuse reflectance unscaled")
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--image-out", default="/tmp/bench_fireflies_image.npy", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe:
        probe(args)
        return 0
    if args.floor:
        floor_report(args)
        return 0
    if args.lobes:
        lobes_report()
        return 0
    if args.per_sample:
        per_sample_report(args)
        return 0
    cmd = [sys.executable, __file__, "--probe", "--scene", args.scene, "--size", str(args.size), "--spp",
           str(args.spp), "--threshold", str(args.threshold), "--seed", str(args.seed), "--image-out",
           args.image_out]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True)
    info = [ln for ln in out.stderr.splitlines() if ln.startswith("JSON ")]
    if out.returncode != 0 or not info:
        print(out.stderr[-3000:])
        return 1
    meta = json.loads(info[-1][5:])
    names, spp = meta["names"], meta["spp"]
    recs = [r for r in (parse_line(ln) for ln in out.stdout.splitlines()) if r is not None]
    ref = reference(args.scene, args.size)
    image = np.load(args.image_out)
    ref_max = ref.max(axis=2)
    denom = ref.astype(np.float64) ** 2 + 0.01
    d = ((image.astype(np.float64) - ref) ** 2 / denom).mean(axis=2)
    total = float(d.mean())
    npix = d.size
    flat = np.sort(d.ravel())[::-1]
    print(f"{args.scene} {args.size} px, {spp} spp, seed {args.seed}, {meta['seconds']:.1f} s: relMSE {total:.4g}; "
          f"top 10 pixels hold {flat[:10].sum() / max(d.sum(), 1e-30):.0%}; {len(recs)} contributions above "
          f"{args.threshold:g}")  # fmt: skip
    classes: dict[str, list] = collections.defaultdict(lambda: [0, 0.0, 0.0])
    for r in recs:
        r["path"] = describe(r, names)
        # Its share of the squared error: (c / N)^2 over the pixel's denominator (3 channels ~ the largest one).
        r["rel"] = (r["value"] / spp) ** 2 / float(denom[r["y"], r["x"]].mean()) / npix
        r["ratio"] = r["value"] / max(float(ref_max[r["y"], r["x"]]), 1e-6)
        c = classes[r["path"]]
        c[0] += 1
        c[1] += r["rel"]
        c[2] = max(c[2], r["value"])
    print("\n| path (first vertex first) | contributions | share of relMSE | largest |")
    print("|---|---|---|---|")
    for path, (count, rel, largest) in sorted(classes.items(), key=lambda kv: -kv[1][1])[: args.top]:
        print(f"| {path} | {count} | {rel / max(total, 1e-30):.1%} | {largest:.4g} |")
    print("\nthe contributions with the largest share of relMSE: value, x the reference pixel, MIS weight, first")
    print("two BSDF weights, 1/q (roulette), the last vertex's pdfs (BSDF: a delta lobe's is its probability; light)")
    for r in sorted(recs, key=lambda r: -r["rel"])[: args.top]:
        print(f"  {r['value']:9.4g} {r['ratio']:8.1f}x  mis {r['mis']:.3g}  w0 {r['w0']:.3g} w1 {r['w1']:.3g} "
              f"rr {r['rr']:.3g} pdf_bsdf {r['pdf_bsdf']:.3g} pdf_light {r['pdf_light']:.3g}  ({r['x']},{r['y']}) "
              f"{r['path']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
