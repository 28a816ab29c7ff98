"""Padded, shuffled, Owen-scrambled 2D Sobol points: the ``sobol`` sampler of the path loop.

Each pair of path dimensions (pixel jitter, light sample, BSDF direction, ...) gets its own 2D point from the
first two dimensions of the Sobol sequence, which form a (0, 2)-sequence: the first 2^m points of it put
exactly one point in every elementary interval of area 2^-m (every 2^a x 2^b grid of cells, a + b = m).

- Owen scrambling (nested uniform scrambling) keeps that property and makes the points random (unbiased,
  uniform in the square); it is done with Laine and Karras' hash on the bit-reversed value, as in Burley,
  "Practical Hash-based Owen Scrambling" (JCGT 2020).
- Shuffling: the sample index is itself Owen-scrambled (a random permutation of every aligned block of 2^m
  indices), with a seed per pixel and dimension pair, so pairs are decorrelated from each other ("padding",
  pbrt-v4's PaddedSobolSampler) and a prefix of any power-of-two length is still a (0, m, 2)-net.

Generator matrices: dimension 0 is the van der Corput sequence (bit reversal of the index); dimension 1's
direction numbers are the columns of Pascal's triangle mod 2, v_0 = 2^31 and v_k = v_{k-1} ^ (v_{k-1} >> 1).
Nothing else (no tables) is needed.
"""

import warp as wp

# 2^-32: a 32-bit fixed-point fraction to [0, 1). Values are first rounded to 24 bits so the float32 result
# stays below 1 (0xFFFFFF * 2^-24 = 1 - 2^-24).
TO_UNIT_24 = wp.constant(1.0 / 16777216.0)

# Laine-Karras permutation constants (Burley 2020, listing 2).
LK_1 = wp.constant(wp.uint32(0x6C50B47C))
LK_2 = wp.constant(wp.uint32(0xB82F1E52))
LK_3 = wp.constant(wp.uint32(0xC7AFE638))
LK_4 = wp.constant(wp.uint32(0x8D22F6E6))

# A 32-bit integer hash (Wellons' "lowbias32"): decorrelates the seeds of pixels and dimension pairs.
HASH_M1 = wp.constant(wp.uint32(0x7FEB352D))
HASH_M2 = wp.constant(wp.uint32(0x846CA68B))
# Odd constants that keep the two dimensions' and the shuffle's seeds apart.
SEED_SHUFFLE = wp.constant(wp.uint32(0x9E3779B9))
SEED_DIM0 = wp.constant(wp.uint32(0x85EBCA6B))
SEED_DIM1 = wp.constant(wp.uint32(0xC2B2AE35))


@wp.func
def hash_u32(x: wp.uint32) -> wp.uint32:
    x = x ^ (x >> wp.uint32(16))
    x = x * HASH_M1
    x = x ^ (x >> wp.uint32(15))
    x = x * HASH_M2
    x = x ^ (x >> wp.uint32(16))
    return x


@wp.func
def reverse_bits(x: wp.uint32) -> wp.uint32:
    x = ((x >> wp.uint32(1)) & wp.uint32(0x55555555)) | ((x & wp.uint32(0x55555555)) << wp.uint32(1))
    x = ((x >> wp.uint32(2)) & wp.uint32(0x33333333)) | ((x & wp.uint32(0x33333333)) << wp.uint32(2))
    x = ((x >> wp.uint32(4)) & wp.uint32(0x0F0F0F0F)) | ((x & wp.uint32(0x0F0F0F0F)) << wp.uint32(4))
    x = ((x >> wp.uint32(8)) & wp.uint32(0x00FF00FF)) | ((x & wp.uint32(0x00FF00FF)) << wp.uint32(8))
    return (x >> wp.uint32(16)) | (x << wp.uint32(16))


@wp.func
def laine_karras(x: wp.uint32, seed: wp.uint32) -> wp.uint32:
    """A random permutation of 32-bit words in which each bit depends only on itself and lower bits (Laine
    and Karras 2011). On a bit-reversed fraction it is a nested uniform (Owen) scramble: each bit of the
    fraction flips with a hash of the bits above it."""
    x = x + seed
    x = x ^ (x * LK_1)
    x = x ^ (x * LK_2)
    x = x ^ (x * LK_3)
    x = x ^ (x * LK_4)
    return x


@wp.func
def sobol_dim1_reversed(index: wp.uint32) -> wp.uint32:
    """Dimension 1 of the Sobol sequence, bit-reversed: the XOR of the reversed direction numbers of the set
    bits of ``index`` (v_0 = 1, v_k = v_{k-1} ^ (v_{k-1} << 1): Pascal's triangle mod 2).

    Bit i of v_k is C(k, i) mod 2, which by Lucas' theorem is 1 exactly when i's bits are a subset of k's. So bit
    i of the result is the XOR of the index's bits j whose positions contain i's bits: a superset sum over the
    5-bit positions, done one position bit at a time (each step folds bit j + 2^b onto bit j where j lacks b).
    Five shift-mask-XORs instead of a loop over the (Owen-shuffled, so all 32) index bits."""
    x = index
    x = x ^ ((x >> wp.uint32(1)) & wp.uint32(0x55555555))
    x = x ^ ((x >> wp.uint32(2)) & wp.uint32(0x33333333))
    x = x ^ ((x >> wp.uint32(4)) & wp.uint32(0x0F0F0F0F))
    x = x ^ ((x >> wp.uint32(8)) & wp.uint32(0x00FF00FF))
    return x ^ ((x >> wp.uint32(16)) & wp.uint32(0x0000FFFF))


@wp.func
def combine_seed(seed: wp.uint32, k: wp.uint32) -> wp.uint32:
    """A cheap seed derivation (boost's hash_combine, as Burley 2020 uses it between dimensions)."""
    return seed ^ (k + SEED_SHUFFLE + (seed << wp.uint32(6)) + (seed >> wp.uint32(2)))


@wp.func
def pixel_seed(seed: int, pixel: int) -> wp.uint32:
    """A pixel's seed: fixed over passes (the sample index moves along the sequence instead)."""
    return hash_u32(hash_u32(wp.uint32(seed)) ^ wp.uint32(pixel))


@wp.func
def sobol_2d(pixel_seed: wp.uint32, pair: int, index: int) -> wp.vec2:
    """Point ``index`` of dimension pair ``pair`` of a pixel: uniform in [0, 1)^2 over seeds, and the first
    2^m indices of one (pixel, pair) form a (0, m, 2)-net.

    Written in the bit-reversed domain, where the Owen scrambles are plain Laine-Karras permutations: the
    shuffled index's reversal is dimension 0's fraction, so four bit reversals do the work of seven."""
    seed = hash_u32(pixel_seed + wp.uint32(pair) * SEED_SHUFFLE)
    dim0 = laine_karras(reverse_bits(wp.uint32(index)), seed)  # = reverse(shuffled index): dimension 0
    shuffled = reverse_bits(dim0)
    x = reverse_bits(laine_karras(shuffled, combine_seed(seed, SEED_DIM0)))  # owen_scramble(dim0)
    y = reverse_bits(laine_karras(sobol_dim1_reversed(shuffled), combine_seed(seed, SEED_DIM1)))
    return wp.vec2(float(x >> wp.uint32(8)) * TO_UNIT_24, float(y >> wp.uint32(8)) * TO_UNIT_24)
