"""Where a scene's render time goes, by Python source line of the generated kernel, sampled with ``perf``.

    python scripts/profile_kernel.py [SCENE] [--env HDR] [--size 256] [--spp 32] [--top 25] [--threads 1]

SCENE is a USD stage (default usd_scenes/race.usda) or the name of a scene of ``scripts/bench_error.py``'s suite
(``furnace``, ``teapot_studio``, ``lights_100``, ...). The trace kernel is compiled with debug line tables
(clang's line-tables-only debug info, same optimization, so a separate kernel-cache entry), the render is
sampled by ``perf record`` (Linux perf, at 1999 Hz), and every sample in the JIT-loaded kernel is mapped back
through the object file's DWARF line table (``addr2line -i``) to the generated C++ line, and from there to the
Python line the code generator wrote beside it (``<L n>`` comments). Samples outside the kernel (Python, the
light-pool fill, libm, the OS) are reported as such.

Printed: the share of samples per category (BVH traversal and triangle tests, SDF marching, shapes, BSDF,
lights and the environment, textures, sampler, camera, the path loop itself, libm, outside the kernel), then
the top Python functions (inlined frames attributed to the innermost named @wp.func) and lines.
This is a sampling profile of optimized code: inlining and reordering blur line attribution; shares are
trustworthy to a few percent, single lines less so.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"

SAMPLE_HZ = 1999
DEBUG_LINE_FLAGS = " -debug-info-kind=line-tables-only -dwarf-version=4"  # clang frontend (cc1) flags
# Category of a sample, from the innermost source function's name or file (first match wins).
CATEGORIES = (
    # The per-scene generated SDF functions (sdf_stats_bvh_*, sdf_occluded_bvh_*) walk the SDF item BVH: SDF work,
    # though their names match the mesh pattern below; they are made at run time, so no package names them.
    ("SDF march", re.compile(r"^sdf_")),
    ("mesh BVH and triangles", re.compile(r"mesh_query|bvh|triangle|tri_|mesh|instance|big_")),
    ("SDF march", re.compile(r"sdf|march|field|csg|curve|solid")),
    ("lights and environment", re.compile(r"light|env|latlong|pool|alias|cdf|dome|escaped|column_bin|row_bin")),
    (
        "shapes (ray tests)",
        re.compile(
            r"shape|sphere|cube|cylinder|cone|capsule|plane|rect|nearest|occluded|"
            r"intersect|_one$|quadric|disk"
        ),
    ),
    (
        "BSDF",
        re.compile(
            r"bsdf|ggx|fresnel|lambert|dielectric|coat|thin_|lobe|microfacet|smith|albedo|opaque|"
            r"to_world|to_local|frame"
        ),
    ),
    ("textures and materials", re.compile(r"texture|surface_at|uv|texel|bilinear|alpha|normal_map|material")),
    ("sampler", re.compile(r"sobol|rand|scramble|owen|pcg|hash|laine|seed|reverse_bits")),
    ("camera", re.compile(r"camera")),
)


def load_scene(name: str, env: str | None):
    from warp_ibl.api import with_environment
    from warp_ibl.usd.loader import load_scene as load

    if not Path(name).suffix:  # a scene of scripts/bench_error.py's suite (furnace, teapot_studio, ...)
        sys.path.insert(0, str(ROOT / "scripts"))
        import bench_error

        suite = {bs.name: bs for bs in bench_error.suite()}
        if name not in suite:
            raise SystemExit(f"{name}: not a stage file nor one of {', '.join(suite)}")
        return suite[name].build()
    scene = load(Path(name))
    return with_environment(scene, env) if env else scene


def kernel_symbols(obj: str, handle: str, llvm) -> dict[str, int]:
    """Absolute address of each text section of the loaded object, from the symbols Warp's JIT can look up."""
    out = subprocess.run(["objdump", "-t", obj], capture_output=True, text=True, check=True).stdout
    sections: dict[str, int] = {}
    for line in out.splitlines():
        parts = line.split()
        # "<value> <flags...> <section> <size> <name>": function symbols defined in a text section
        if len(parts) < 5 or " F " not in line or not parts[-3].startswith((".text", ".ltext")):
            continue
        value, section, name = int(parts[0], 16), parts[-3], parts[-1]
        if section in sections:
            continue
        addr = llvm.wp_lookup(handle.encode(), name.encode())
        if addr:
            sections[section] = addr - value
    return sections


def section_ranges(obj: str) -> list[tuple[str, int]]:
    out = subprocess.run(["objdump", "-h", obj], capture_output=True, text=True, check=True).stdout
    ranges = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 7 and parts[1].startswith((".text", ".ltext")):
            ranges.append((parts[1], int(parts[2], 16)))
    return ranges


NATIVE_QUERIES = ("mesh.h", "bvh.h", "intersect.h", "intersect_tri.h")  # Warp's own ray queries


def clean_name(func: str) -> str:
    """A generated function's Python name: no arguments, namespace, closure path or hash suffix."""
    name = re.sub(r"\(.*", "", func).split("::")[-1]
    name = re.sub(r"<.*", "", name)
    name = name.split("__locals__")[-1]
    name = re.sub(r"_[0-9a-f]{8}(_cpu.*)?$", "", name)
    return re.sub(r"_\d+$", "", name)


# Category of a @wp.func by the warp_ibl package that defines it (checked before the name patterns).
PACKAGE_CATEGORIES = (
    ("warp_ibl.geometry.sdf", "SDF march"),
    ("warp_ibl.geometry.mesh_bvh", "mesh BVH and triangles"),
    ("warp_ibl.geometry.meshes", "mesh BVH and triangles"),
    ("warp_ibl.geometry.shapes", "shapes (ray tests)"),
    ("warp_ibl.lights", "lights and environment"),
    ("warp_ibl.materials.textures", "textures and materials"),
    ("warp_ibl.materials.texture_files", "textures and materials"),
    ("warp_ibl.materials.normal_map", "textures and materials"),
    ("warp_ibl.materials", "BSDF"),
    ("warp_ibl.renderer.sobol", "sampler"),
    ("warp_ibl.renderer.camera", "camera"),
)


def func_packages() -> dict[str, str]:
    """Every @wp.func of warp_ibl by name -> its category, from the module that defines it."""
    import importlib
    import pkgutil

    from warp._src.context import Function  # Warp's @wp.func object (not re-exported by name)

    import warp_ibl

    out: dict[str, str] = {}
    for info in pkgutil.walk_packages(warp_ibl.__path__, "warp_ibl."):
        if any(part in info.name for part in (".viewer", ".cluster", ".testing", "__main__")):
            continue
        try:
            module = importlib.import_module(info.name)
        except Exception:  # an optional dependency missing: its functions fall back to the name patterns
            continue
        cat = next((c for prefix, c in PACKAGE_CATEGORIES if info.name.startswith(prefix)), None)
        if cat is None:
            continue
        for value in vars(module).values():
            if isinstance(value, Function) and getattr(value.func, "__module__", None) == module.__name__:
                out.setdefault(value.key.split(".")[-1], cat)
    return out


FUNC_CATEGORY: dict[str, str] = {}


def categorize(func: str, file: str) -> str:
    if func in FUNC_CATEGORY:
        return FUNC_CATEGORY[func]
    key = f"{func} {Path(file).name}".lower()
    for name, pattern in CATEGORIES:
        if pattern.search(key):
            return name
    return "path loop (trace_pass itself, MIS, roulette, films)"


def python_line(cpp_lines: list[str], line: int) -> str:
    """The Python source the code generator wrote as a comment at or above a generated C++ line."""
    for i in range(min(line, len(cpp_lines)) - 1, max(line - 40, 0), -1):
        m = re.search(r"//\s?(.*?)\s+<L (\d+)>", cpp_lines[i])
        if m:
            return f"{m.group(1).strip()[:70]}  (L{m.group(2)})"
    return "?"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default=str(ROOT / "usd_scenes" / "race.usda"))
    ap.add_argument("--env", help="HDRI replacing the stage's dome light")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument(
        "--annotate", metavar="TEXT", help="also list the hottest instructions of the Python lines containing TEXT"
    )
    args = ap.parse_args()
    if not shutil.which("perf") or not shutil.which("addr2line"):
        print("profile_kernel needs Linux perf and addr2line (binutils)")
        return 2

    import warp as wp

    wp.config.cpu_compiler_flags = (wp.config.cpu_compiler_flags or "-march=native") + DEBUG_LINE_FLAGS
    from warp_ibl.renderer.passes import PassRunner, PreparedScene, RenderSettings, render_prepared

    FUNC_CATEGORY.update(func_packages())
    prepared = PreparedScene(load_scene(args.scene, args.env))
    settings = RenderSettings(width=args.size, height=args.size, spp=args.spp, threads=args.threads)
    render_prepared(prepared, RenderSettings(width=16, height=16, spp=1, threads=args.threads))  # compile
    runner = PassRunner(prepared, settings)
    kernel = runner.trace_kernel
    module_exec = next(iter(kernel.module.execs.values()))
    runner.close()
    llvm = wp._src.context.runtime.llvm
    obj = module_exec.binary_path
    bases = kernel_symbols(obj, module_exec.handle, llvm)
    sizes = dict(section_ranges(obj))
    if not bases:
        print(f"could not locate the kernel's code in memory ({obj})")
        return 1

    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "perf.data")
        done = threading.Event()
        result = {}

        def work():
            result["r"] = render_prepared(prepared, settings)
            done.set()

        perf = subprocess.Popen(["perf", "record", "-F", str(SAMPLE_HZ), "-p", str(os.getpid()), "-o", data, "-q"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        time.sleep(0.5)  # perf attaches
        thread = threading.Thread(target=work)
        thread.start()
        thread.join()
        perf.send_signal(2)
        perf.wait()
        script = subprocess.run(["perf", "script", "-i", data, "-F", "ip,sym,dso"], capture_output=True, text=True)
    r = result["r"]
    ips = []
    libm_syms: dict[str, int] = collections.Counter()  # libm's samples by function (which transcendental)
    for line in script.stdout.splitlines():
        m = re.match(r"\s*([0-9a-f]+)\s+(.*?)\s*(\([^()]*\))?\s*$", line)
        if m:
            ip, sym, dso = int(m.group(1), 16), m.group(2), m.group(3) or ""
            ips.append((ip, dso))
            if "libm" in dso:
                libm_syms[re.sub(r"\+0x[0-9a-f]+$", "", sym) or "?"] += 1
    # Samples in the kernel's sections become (section, offset); the rest are named by their DSO.
    in_kernel: dict[tuple[str, int], int] = collections.Counter()
    outside: dict[str, int] = collections.Counter()
    for ip, dso in ips:
        for section, base in bases.items():
            if base <= ip < base + sizes.get(section, 0):
                in_kernel[(section, ip - base)] += 1
                break
        else:
            name = Path(dso.strip("()")).name
            if "libm" in name:
                name = "libm"
            elif name.startswith("perf-") or name == "[unknown]":  # JIT code of other modules
                name = "other kernels (light-pool fill, ...)"
            else:
                name = f"outside the kernel: {name or '?'}"
            outside[name] += 1

    cpp = Path(obj).with_name(Path(obj).name.split(".cpu")[0] + ".cpp")
    cpp_lines = cpp.read_text().splitlines() if cpp.exists() else []
    keys = list(in_kernel)
    by_cat: dict[str, int] = collections.Counter()
    by_func: dict[str, int] = collections.Counter()
    by_line: dict[str, int] = collections.Counter()
    annotated: dict[tuple[str, int], int] = collections.Counter()  # --annotate: samples per instruction
    for section in {s for s, _ in keys}:
        offs = [o for s, o in keys if s == section]
        # addr2line -i prints the inline chain, innermost first: function name then file:line per frame.
        cmd = ["addr2line", "-f", "-i", "-C", "-a", "-j", section, "-e", obj] + [hex(o) for o in offs]
        out = subprocess.run(cmd, capture_output=True, text=True).stdout.splitlines()
        chains: dict[int, list[tuple[str, str, int]]] = {}
        current = None
        i = 0
        while i < len(out):
            if out[i].startswith("0x"):
                current = int(out[i], 16)
                chains[current] = []
                i += 1
                continue
            func, where = out[i], out[i + 1] if i + 1 < len(out) else "?:0"
            file, _, line = where.rpartition(":")
            line = int(re.sub(r"\D.*", "", line) or 0)
            chains[current].append((func, file, line))
            i += 2
        for off in offs:
            n = in_kernel[(section, off)]
            chain = chains.get(off) or [("?", "?", 0)]
            # The innermost frame of the generated .cpp is the @wp.func (or the kernel) the code came from; a
            # native frame inside it (mesh.h, bvh.h, ...) is a Warp builtin such as a mesh query.
            # C++ operators (the vector types of a native snippet such as the 4-wide BVH's) belong to the frame
            # that called them.
            gen = next(
                ((f, ln) for f, fl, ln in chain if fl.endswith(".cpp") and not clean_name(f).startswith("operator")),
                ("?", 0),
            )
            owner = clean_name(gen[0])
            native = Path(chain[0][1]).name if not chain[0][1].endswith(".cpp") else ""
            label = f"{owner} -> {clean_name(chain[0][0])} ({native})" if native in NATIVE_QUERIES else owner
            cat = categorize(owner if native not in NATIVE_QUERIES else "mesh_query", native)
            by_cat[cat] += n
            by_func[label] += n
            if cpp_lines:
                by_line[f"{owner}: {python_line(cpp_lines, gen[1])}"] += n
                if args.annotate and args.annotate in f"{owner}: {python_line(cpp_lines, gen[1])}":
                    annotated[(section, off)] += n
    total = sum(in_kernel.values()) + sum(outside.values())
    for k, v in outside.items():
        by_cat[k] += v
    print(f"{Path(args.scene).name}: {args.size}x{args.size}, {r.spp} spp, {r.seconds:.2f} s, "
          f"{r.paths_per_second / 1e6:.2f} M paths/s ({r.threads} threads); {total} samples, "
          f"{sum(in_kernel.values()) / max(total, 1):.0%} in the trace kernel")  # fmt: skip
    print("\n| where | share |\n|---|---|")
    for k, v in sorted(by_cat.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v / total:.1%} |")
    if libm_syms:
        print("\nlibm by function\n| function | share |\n|---|---|")
        for k, v in libm_syms.most_common(args.top):
            print(f"| {k} | {v / total:.1%} |")
    print("\ntop functions (innermost frame)\n| function | share |\n|---|---|")
    for k, v in by_func.most_common(args.top):
        print(f"| {k} | {v / total:.1%} |")
    print("\ntop Python lines of the kernel\n| line | share |\n|---|---|")
    for k, v in by_line.most_common(args.top):
        print(f"| `{k}` | {v / total:.1%} |")
    if annotated:
        print(f"\nhottest instructions of the lines containing {args.annotate!r} (a sample lands on the instruction "
              "after the one that stalled, or on the one waiting for a load)")  # fmt: skip
        listings: dict[str, list[tuple[int, str]]] = {}
        for (section, off), n in annotated.most_common(args.top):
            if section not in listings:
                dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", "-j", section, obj],
                                     capture_output=True, text=True).stdout  # fmt: skip
                rows = (re.match(r"\s*([0-9a-f]+):\s*(.*)", ln) for ln in dis.splitlines())
                listings[section] = [(int(m.group(1), 16), m.group(2)) for m in rows if m]
            rows = listings[section]
            at = next((i for i, (a, _) in enumerate(rows) if a >= off), len(rows))
            print(f"\n{n / total:.1%} at {section}+{off:#x}:")
            for a, text in rows[max(at - 6, 0) : at + 1]:
                print(f"    {'>' if a == off else ' '} {a:x}: {text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
