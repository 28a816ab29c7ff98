"""Importance-sampled lat-long environment maps (USD DomeLight convention).

The convention (USD DomeLight: +Y up, u = 0 at -Z, 0.25 at +X, v = 0 the top row) is ``lights.latlong``'s.
Pixel (row i, column j) covers u in [j/W, (j+1)/W) and v in [i/H, (i+1)/H); radiance is the nearest
texel's value (piecewise constant over the sphere), times the dome's ``scale``.

Sampling. Texel (i, j) is chosen with probability proportional to luminance * sin(theta at the row
centre), which is exactly proportional to luminance * the texel's solid angle
``Omega_i = (2 pi / W) (cos theta_i - cos theta_{i+1})`` (since cos a - cos b = 2 sin((a+b)/2) sin((b-a)/2)).
Inside the texel the direction is uniform in (phi, cos theta), i.e. uniform in solid angle, so the
solid-angle pdf is piecewise constant, ``p_omega = pmf_ij / Omega_i``, the same shape as the radiance
lookup: L / p is exactly constant inside every texel (zero variance for a one-texel sun). In (u, v)
terms this is ``p_omega = p_uv / (2 pi^2 sin theta)`` with p_uv the density of the sampler over the
unit square (d omega = 2 pi^2 sin theta du dv); the seed design's "multiply by sin theta, divide by
4 pi r^2" is not a density change at all and puts E[L / p] off by orders of magnitude. Pole rows have
Omega_i > 0, so nothing divides by sin(theta) -> 0.

CDFs are built on the host in float64 and uploaded as float32. The pdf is computed from the *rounded*
float32 CDFs (on the device from their differences, on the host as the ``pdf`` table in float64), so it
is the probability the device sampler really has of choosing each texel (a texel whose bin rounds to
zero width gets pdf 0 and is never chosen: MIS then leaves it to BSDF sampling, without bias). Bins are
inverted with "largest i with cdf[i] <= u", so a zero-width bin is never chosen. An all-black map falls
back to weights sin(theta_c), which makes the
pdf 1 / (4 pi) everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..renderer.sobol import pixel_seed, sobol_2d
from ..scene.description import Environment
from .latlong import TWO_PI, latlong_direction, latlong_uv, texel_of

LUMINANCE = (0.2126, 0.7152, 0.0722)  # Rec.709 / sRGB primaries

U_MAX = wp.constant(0.99999994)  # largest float32 below 1


# --------------------------------------------------------------------------------------------
# Host side: tables in NumPy
# --------------------------------------------------------------------------------------------


@dataclass
class EnvTables:
    """Everything the device needs to light with and sample an environment, as NumPy arrays.

    ``radiance`` is the sanitized image times the dome's scale; ``pdf`` the solid-angle pdf of
    ``env_sample`` per texel (float32, from the rounded CDFs); ``marginal_cdf`` picks a row,
    ``conditional_cdf[i]`` a column in row i (both float32, first entry 0, last 1);
    ``cos_edges[i] = cos(pi i / H)`` bounds row i; the ``*_guide`` tables start each CDF inversion
    near its answer (see ``cdf_guide``). ``world_from_dome`` is the orthonormal rotation.
    ``radiance_integral`` is the integral of the radiance over the sphere per channel (the map's
    "power": sum of texel value x texel solid angle), ``uniform`` tells the all-black fallback.
    """

    name: str
    radiance: np.ndarray  # (H, W, 3) float32
    pdf: np.ndarray  # (H, W) float32
    marginal_cdf: np.ndarray  # (H + 1,) float32
    conditional_cdf: np.ndarray  # (H, W + 1) float32
    cos_edges: np.ndarray  # (H + 1,) float32
    marginal_guide: np.ndarray  # (H + 1,) int32, see cdf_guide
    conditional_guide: np.ndarray  # (H, W + 1) int32
    world_from_dome: np.ndarray  # (3, 3) float64, orthogonal
    texel_solid_angle: np.ndarray  # (H,) float64, solid angle of one texel in each row
    radiance_integral: np.ndarray  # (3,) float64
    uniform: bool = False
    warnings: list[str] = field(default_factory=list)
    sampling_footprint: int = 0  # bytes of texel cache lines holding SAMPLING_MASS of env_sample's probability

    @property
    def height(self) -> int:
        return self.radiance.shape[0]

    @property
    def width(self) -> int:
        return self.radiance.shape[1]


def rotation_part(m: np.ndarray) -> np.ndarray:
    """The orthogonal factor of a 4x4 (or 3x3) matrix's linear part (polar decomposition).

    Scale and shear of the dome's transform do not change directions' meaning; a reflection is kept
    (a mirrored dome shows a mirrored sky). A singular matrix gives the identity.
    """
    a = np.asarray(m, dtype=np.float64)[:3, :3]
    if not np.all(np.isfinite(a)):
        return np.eye(3)
    u, s, vt = np.linalg.svd(a)
    if s[-1] <= 1e-12 * max(s[0], 1e-300):
        return np.eye(3)
    return u @ vt


def radiance_host(tables: EnvTables, world_dirs: np.ndarray) -> np.ndarray:
    """Nearest-texel radiance (dome scale included) for world directions (..., 3), in NumPy on the host:
    the same texel ``env_radiance`` picks on the device (for the viewer's sky and host-side checks)."""
    local = np.asarray(world_dirs, dtype=np.float64) @ tables.world_from_dome  # rows: dome_from_world @ d
    i, j = texel_of(local, tables.width, tables.height)
    return tables.radiance[i, j]


def _cdf_from_weights(w: np.ndarray) -> np.ndarray:
    """Normalized CDFs along the last axis (float64, leading 0, trailing exactly 1).

    A row whose weights are all zero gets a uniform CDF (it is never chosen by the marginal, but stays
    finite)."""
    n = w.shape[-1]
    c = np.concatenate([np.zeros(w.shape[:-1] + (1,)), np.cumsum(w, axis=-1)], axis=-1)
    total = c[..., -1:]
    uniform = np.broadcast_to(np.arange(n + 1, dtype=np.float64) / n, c.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(total > 0.0, c / np.where(total > 0.0, total, 1.0), uniform)
    c[..., -1] = 1.0
    return c


def _sanitize(image: np.ndarray, name: str, warnings: list[str]) -> np.ndarray:
    """(H, W, 3) float64 with NaN/Inf/negative values set to 0 (counted in a warning)."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[0] == 0 or img.shape[1] == 0 or img.shape[2] == 0:
        warnings.append(f"environment '{name}': image of shape {np.shape(image)} is not (H, W, C); using black")
        return np.zeros((1, 1, 3))
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    elif img.shape[2] == 2:
        img = np.concatenate([img, img[..., :1]], axis=2)
    img = np.array(img[..., :3])
    finite = np.isfinite(img)
    bad = ~finite | (img < 0.0)
    n_bad = int(bad.any(axis=2).sum())
    if n_bad:
        n_nonfinite = int((~finite).any(axis=2).sum())
        negative = finite & (img < 0.0)
        most_negative = float(img[negative].min()) if negative.any() else 0.0
        img[bad] = 0.0
        # Real HDRIs often hold tiny negatives (compression ringing): say how big they were.
        warnings.append(
            f"environment '{name}': {n_bad} texel(s) with NaN, Inf or negative values were set to 0 "
            f"({n_nonfinite} NaN/Inf, {n_bad - n_nonfinite} only negative, most negative {most_negative:.3g})"
        )
    return img


def cdf_guide(cdf: np.ndarray) -> np.ndarray:
    """Guide table of CDFs along the last axis: ``guide[..., k]`` = the largest bin i with
    ``cdf[..., i] <= k / n`` (n bins, k = 0..n).

    A sample u in [k/n, (k+1)/n) lies in a bin between ``guide[k]`` and ``guide[k + 1]``, so the
    device searches a range of a bin or two instead of the whole CDF (a binary search over 1024
    entries costs ~10 dependent, unpredictable loads). Built from the float32 CDF the device uses.
    """
    n = cdf.shape[-1] - 1
    levels = (np.arange(n + 1, dtype=np.float64) / n).astype(np.float32)
    flat = cdf.reshape(-1, n + 1)
    guide = np.empty(flat.shape, dtype=np.int32)
    for r in range(flat.shape[0]):
        guide[r] = np.clip(np.searchsorted(flat[r], levels, side="right") - 1, 0, n - 1)
    return guide.reshape(cdf.shape)


def build_env_tables(env: Environment) -> EnvTables:
    """Sanitize the map, apply the dome's scale, and build the sampling tables (NumPy only)."""
    warnings: list[str] = []
    name = env.name
    img = _sanitize(env.image, name, warnings)
    scale = np.asarray(env.scale, dtype=np.float64).reshape(-1)
    if scale.size == 1:
        scale = np.repeat(scale, 3)
    scale = scale[:3]
    if not np.all(np.isfinite(scale)) or np.any(scale < 0.0):
        warnings.append(f"environment '{name}': scale {tuple(scale)} is not finite and non-negative; clamped")
        scale = np.where(np.isfinite(scale), np.maximum(scale, 0.0), 0.0)
    f32_max = float(np.finfo(np.float32).max)
    radiance = np.minimum(img * scale, f32_max)
    h, w = radiance.shape[:2]

    # Row edges and texel solid angles, exact in float64.
    theta_edges = np.pi * np.arange(h + 1) / h
    cos_edges = np.cos(theta_edges)
    cos_edges[0], cos_edges[-1] = 1.0, -1.0
    omega_row = (2.0 * np.pi / w) * (cos_edges[:-1] - cos_edges[1:])
    sin_centre = np.sin(np.pi * (np.arange(h) + 0.5) / h)

    lum = radiance @ np.asarray(LUMINANCE)
    weights = lum * sin_centre[:, None]  # proportional to luminance x texel solid angle
    uniform = not weights.sum() > 0.0
    if uniform:
        weights = np.broadcast_to(sin_centre[:, None], (h, w)).copy()

    cond64 = _cdf_from_weights(weights)
    marg64 = _cdf_from_weights(weights.sum(axis=1))
    cond32 = cond64.astype(np.float32)
    marg32 = marg64.astype(np.float32)
    # The probabilities the float32 sampler really has (see module docstring).
    p_row = np.diff(marg32.astype(np.float64))
    p_col = np.diff(cond32.astype(np.float64), axis=1)
    pmf = p_row[:, None] * p_col
    pdf = (pmf / omega_row[:, None]).astype(np.float32)

    radiance_integral = (radiance * omega_row[:, None, None]).sum(axis=(0, 1))
    footprint = sampling_footprint(pmf)
    return EnvTables(
        name=name,
        radiance=np.ascontiguousarray(radiance, dtype=np.float32),
        pdf=np.ascontiguousarray(pdf),
        marginal_cdf=marg32,
        conditional_cdf=np.ascontiguousarray(cond32),
        cos_edges=cos_edges.astype(np.float32),
        marginal_guide=cdf_guide(marg32),
        conditional_guide=np.ascontiguousarray(cdf_guide(cond32)),
        world_from_dome=rotation_part(env.world_from_dome),
        texel_solid_angle=omega_row,
        radiance_integral=radiance_integral,
        uniform=uniform,
        warnings=warnings,
        sampling_footprint=footprint,
    )


# The share of env_sample's probability whose texel cache lines make its footprint (sampling_footprint).
SAMPLING_MASS = 0.9
CACHE_LINE = 64


def sampling_footprint(pmf: np.ndarray) -> int:
    """Bytes of the device texel array's cache lines (``EnvData.texels``: W + 1 vec4 a row, 64-byte lines) that
    hold SAMPLING_MASS of the probability of texel pmf (H, W): how much memory env_sample's draws keep reading.
    The lights of studio.exr: 24 KB (they stay in cache); forest.exr, city.exr: 2.7-3.7 MB (mostly misses)."""
    h, w = pmf.shape
    per_line = CACHE_LINE // 16
    line = (np.arange(h)[:, None] * (w + 1) + np.arange(w)[None, :]) // per_line
    mass = np.sort(np.bincount(line.ravel(), weights=pmf.ravel()))[::-1]
    lines = int(np.searchsorted(np.cumsum(mass), SAMPLING_MASS * mass.sum())) + 1
    return min(lines, len(mass)) * CACHE_LINE


# --------------------------------------------------------------------------------------------
# Device side
# --------------------------------------------------------------------------------------------


@wp.struct
class EnvData:
    """Device copy of ``EnvTables`` (see there), laid out for few cache misses per query.

    ``texels[i, j]`` = (radiance r, g, b, conditional_cdf[i, j]) for j < width, and (0, 0, 0, 1) at
    j = width: radiance and the CDF a sample searches share cache lines, so ``env_sample`` touches the
    guide and one or two lines of texels. The solid-angle pdf is not stored: it is computed from the CDFs,
    ``(marginal[i + 1] - marginal[i]) (cdf[i, j + 1] - cdf[i, j]) / row_solid_angle[i]``, which is exactly
    the probability the sampler has (the same formula in ``env_sample`` and ``env_eval``)."""

    texels: wp.array2d(dtype=wp.vec4)  # (height, width + 1)
    marginal_cdf: wp.array(dtype=float)
    cos_edges: wp.array(dtype=float)
    row_solid_angle: wp.array(dtype=float)  # solid angle of one texel of row i
    marginal_guide: wp.array(dtype=wp.int32)
    conditional_guide: wp.array(dtype=wp.uint16)  # 2 bytes a slot: the rows sampled most stay in L2
    width: int
    height: int
    world_from_dome: wp.mat33
    dome_from_world: wp.mat33


@wp.struct
class EnvSample:
    """A sampled world direction with the radiance arriving from it and its solid-angle pdf."""

    direction: wp.vec3
    radiance: wp.vec3
    pdf: float


def upload_env(tables: EnvTables, device=None) -> EnvData:
    """Copy the tables to ``device`` (None: Warp's default device)."""
    d = EnvData()
    h, w = tables.height, tables.width
    texels = np.zeros((h, w + 1, 4), dtype=np.float32)
    texels[:, :w, :3] = tables.radiance
    texels[:, :, 3] = tables.conditional_cdf
    d.texels = wp.array(texels, dtype=wp.vec4, device=device)
    d.marginal_cdf = wp.array(tables.marginal_cdf, dtype=float, device=device)
    d.cos_edges = wp.array(tables.cos_edges, dtype=float, device=device)
    d.row_solid_angle = wp.array(tables.texel_solid_angle.astype(np.float32), dtype=float, device=device)
    d.marginal_guide = wp.array(tables.marginal_guide, dtype=wp.int32, device=device)
    if w > 65536:
        raise ValueError(f"environment '{tables.name}': {w} columns; at most 65536 are supported")
    d.conditional_guide = wp.array(tables.conditional_guide.ravel().astype(np.uint16), dtype=wp.uint16, device=device)
    d.width = w
    d.height = h
    r = tables.world_from_dome.astype(np.float32)
    d.world_from_dome = wp.mat33(*r.ravel().tolist())
    d.dome_from_world = wp.mat33(*r.T.ravel().tolist())
    return d


@wp.func
def _find_marginal_bin(env: EnvData, u: float) -> int:
    """Largest row i with marginal_cdf[i] <= u (marginal_cdf[0] = 0 <= u): zero-width bins are skipped.

    The guide table brackets the answer; the bracket is widened by one slot on each side so float32
    rounding of u * n can never put the answer outside it.
    """
    n = env.height
    k = wp.clamp(int(u * float(n)), 0, n - 1)
    lo = env.marginal_guide[wp.max(k - 1, 0)]
    hi = env.marginal_guide[wp.min(k + 2, n)]
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if env.marginal_cdf[mid] <= u:
            lo = mid
        else:
            hi = mid - 1
    return lo


@wp.func
def _find_column_bin(env: EnvData, i: int, u: float) -> int:
    """Largest column j with cdf[i, j] <= u, searched in row i of the texels (see _find_marginal_bin)."""
    n = env.width
    row = i * (n + 1)
    k = wp.clamp(int(u * float(n)), 0, n - 1)
    lo = int(env.conditional_guide[row + wp.max(k - 1, 0)])
    hi = int(env.conditional_guide[row + wp.min(k + 2, n)])
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if env.texels[i, mid][3] <= u:
            lo = mid
        else:
            hi = mid - 1
    return lo


@wp.func
def _texel_pdf(env: EnvData, i: int, c0: float, c1: float) -> float:
    """Solid-angle pdf of texel (i, j) whose conditional CDF runs from c0 to c1 (see EnvData)."""
    p_row = env.marginal_cdf[i + 1] - env.marginal_cdf[i]
    return p_row * (c1 - c0) / env.row_solid_angle[i]


@wp.func
def env_texel(env: EnvData, d: wp.vec3) -> wp.vec2i:
    """(row, column) of the texel seen in world direction d (any length; the zero vector is finite)."""
    # u in [0, 1]: u = 1 (from atan2 = -pi) wraps to column 0 below.
    uv = latlong_uv(env.dome_from_world * d)
    u = uv[0]
    v = uv[1]
    j = int(u * float(env.width))
    if j >= env.width:
        j = j - env.width
    j = wp.clamp(j, 0, env.width - 1)
    i = wp.clamp(int(v * float(env.height)), 0, env.height - 1)
    return wp.vec2i(i, j)


@wp.func
def env_radiance(env: EnvData, d: wp.vec3) -> wp.vec3:
    """Radiance arriving from world direction d (nearest texel, dome scale included)."""
    ij = env_texel(env, d)
    t = env.texels[ij[0], ij[1]]
    return wp.vec3(t[0], t[1], t[2])


@wp.func
def env_eval(env: EnvData, d: wp.vec3) -> EnvSample:
    """Radiance and pdf for direction d from one texel lookup (for a ray that escaped: MIS needs both)."""
    ij = env_texel(env, d)
    i = ij[0]
    t = env.texels[i, ij[1]]
    s = EnvSample()
    s.direction = d
    s.radiance = wp.vec3(t[0], t[1], t[2])
    s.pdf = _texel_pdf(env, i, t[3], env.texels[i, ij[1] + 1][3])
    return s


@wp.func
def env_pdf(env: EnvData, d: wp.vec3) -> float:
    """Solid-angle pdf of ``env_sample`` producing world direction d."""
    return env_eval(env, d).pdf


@wp.func
def env_sample(env: EnvData, u: wp.vec2) -> EnvSample:
    """Sample a world direction with pdf proportional to the texel luminance (u uniform in [0, 1)^2).

    u.x picks the row and, through what is left of it, cos theta inside the row; u.y the column and
    phi. The returned radiance and pdf are the chosen texel's (the same values env_radiance/env_pdf
    give for the direction, except for float rounding exactly on a texel edge).
    """
    w = env.width
    ux = wp.clamp(u[0], 0.0, U_MAX)
    uy = wp.clamp(u[1], 0.0, U_MAX)

    i = _find_marginal_bin(env, ux)
    c0 = env.marginal_cdf[i]
    c1 = env.marginal_cdf[i + 1]
    tv = float(0.5)
    if c1 > c0:
        tv = wp.clamp((ux - c0) / (c1 - c0), 0.0, 1.0)

    j = _find_column_bin(env, i, uy)
    t = env.texels[i, j]
    d0 = t[3]
    d1 = env.texels[i, j + 1][3]
    tu = float(0.5)
    if d1 > d0:
        tu = wp.clamp((uy - d0) / (d1 - d0), 0.0, 1.0)

    # Uniform in solid angle inside the texel: cos theta linear between the row's edges.
    cos_t = wp.lerp(env.cos_edges[i], env.cos_edges[i + 1], tv)
    phi = TWO_PI * (float(j) + tu) / float(w)
    local = latlong_direction(cos_t, phi)

    s = EnvSample()
    s.direction = env.world_from_dome * local
    s.radiance = wp.vec3(t[0], t[1], t[2])
    s.pdf = _texel_pdf(env, i, d0, d1)
    return s


# --------------------------------------------------------------------------------------------
# Light-sample pool: env_sample's draws, made once per pass, read by every path
# --------------------------------------------------------------------------------------------
#
# Inverting the CDFs costs two cache misses on a map larger than L2 (the guide entry, then the texel/CDF
# line), and NEE does it at every bounce. The renderer instead fills a pool of LIGHT_POOL_SIZE env_sample
# draws at the start of each pass and NEE picks the entry of the cell its uniform 2D number falls in. Each
# pick is distributed exactly as env_sample (an entry is a draw uniform over the square, and a uniform number
# picks it), with the same pdf, so every pixel's estimate is unbiased; pools of different passes are
# independent. Paths of one pass share the pool, but two given NEE picks coincide with probability
# 1 / LIGHT_POOL_SIZE, so their correlation is negligible. (Light tiles in Wyman and Panteleev 2021 do the
# same for the same reason.) Renders too small to repay the fill do not use a pool
# (renderer.passes.POOL_MIN_PIXELS). The entries sit at net points, one per cell (POOL_CELLS_Y below), so
# the cell that NEE's 2D number picks keeps the Sobol sampler's stratification: on Teapot under studio.exr
# (256 px, 32 spp) relMSE 0.22x independent numbers at 0.89x the throughput, where a pool indexed by one
# uniform number lost all of the gain (0.98x) and exact inversion cost 0.82x the throughput.

# Entries of a pool (two vec4 each: 32 bytes), which stays in a core's L2 cache while the map does not.
# The threads share one pool per pass (renderer.passes). 2048 entries (64 KB) against 8192 (bench_ab, 2 threads, at
# the same relMSE): race 1.04x paths/s at 256 and 512 px, Teapot under studio.exr 1.04x, under city.exr 1.07x and
# 1.03x. The cells stratify a pixel's light samples over its first 2048 passes (later ones are uniform in their
# cell): race at 64 px and 4096 spp, relMSE 1.008x direct NEE's (bench_ab --error 32768, 3 pairs).
LIGHT_POOL_SIZE = 2048
# The pool is a grid of (n / POOL_CELLS_Y) x POOL_CELLS_Y cells over the unit square of env_sample's u (n a
# power of two, at least POOL_CELLS_Y): entry (ix, iy) holds env_sample at the one point of the pass's
# Owen-scrambled (0, m, 2)-net (n = 2^m Sobol points, renderer.sobol) that lies in that cell. Each point is
# uniform over the square and alone in its cell, so the entry of the cell holding a uniform u is distributed
# exactly as env_sample(u), and a stratified u (the Sobol sampler's) keeps its stratification down to a cell.
POOL_CELLS_Y = 64


@wp.func
def pool_cell(u: wp.vec2, n: int) -> int:
    """The pool entry of the cell holding u (row-major over x, then y)."""
    nx = n // POOL_CELLS_Y
    ix = wp.clamp(int(u[0] * float(nx)), 0, nx - 1)
    iy = wp.clamp(int(u[1] * float(POOL_CELLS_Y)), 0, POOL_CELLS_Y - 1)
    return ix * POOL_CELLS_Y + iy


@wp.func
def _write_pool_entry(env: EnvData, u: wp.vec2, c: int, pool: wp.array(dtype=wp.vec4)):
    """pool[2c] = (direction, pdf), pool[2c + 1] = (radiance, 0) of env_sample(u)."""
    s = env_sample(env, u)
    pool[2 * c] = wp.vec4(s.direction[0], s.direction[1], s.direction[2], s.pdf)
    pool[2 * c + 1] = wp.vec4(s.radiance[0], s.radiance[1], s.radiance[2], 0.0)


@wp.kernel(enable_backward=False)
def fill_light_pool(env: EnvData, seed: int, pool: wp.array(dtype=wp.vec4)):
    """Net point k of the pass (seed): its env_sample goes to the entry of its cell (each cell receives exactly
    one point). The renderer fills the same pool in two steps (``pool_points``, ``fill_pool_cells``)."""
    k = wp.tid()
    u = sobol_2d(pixel_seed(seed, 0), 0, k)
    _write_pool_entry(env, u, pool_cell(u, pool.shape[0] // 2), pool)


# Filling in two steps gives the same pool as fill_light_pool, faster on the CPU (one thread runs a launch's
# indices in order): the net's points are first stored by cell, then sampled cell after cell. Consecutive cells
# share their u.x to 1/128 and go up in u.y, so env_sample reads the CDF rows and texels nearly in order (cache
# lines and the hardware prefetcher are reused) instead of at random over a map larger than the caches.


@wp.kernel(enable_backward=False)
def pool_points(seed: int, start: int, points: wp.array(dtype=wp.vec2)):
    """points[c] = the net point of the pass (seed) in cell c (see fill_light_pool), for net points start + tid
    (a launch may make part of them: the renderer splits a pool over its threads)."""
    k = start + wp.tid()
    u = sobol_2d(pixel_seed(seed, 0), 0, k)
    points[pool_cell(u, points.shape[0])] = u


@wp.kernel(enable_backward=False)
def fill_pool_cells(env: EnvData, start: int, points: wp.array(dtype=wp.vec2), pool: wp.array(dtype=wp.vec4)):
    """The pool entries of cells start + tid from their net points (every cell's ``pool_points`` done first):
    the pool fill_light_pool makes."""
    c = start + wp.tid()
    _write_pool_entry(env, points[c], c, pool)


@wp.func
def pooled_sample(pool: wp.array(dtype=wp.vec4), u: wp.vec2) -> EnvSample:
    """The entry of the cell holding u (u uniform in [0, 1)^2): distributed exactly as env_sample, with its pdf."""
    k = pool_cell(u, pool.shape[0] // 2)
    a = pool[2 * k]
    b = pool[2 * k + 1]
    s = EnvSample()
    s.direction = wp.vec3(a[0], a[1], a[2])
    s.pdf = a[3]
    s.radiance = wp.vec3(b[0], b[1], b[2])
    return s
