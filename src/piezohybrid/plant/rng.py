"""A small, fast, explicitly seeded random number generator for the compiled loops.

xoshiro256** (Blackman & Vigna 2018) for uniform 64-bit integers, SplitMix64 to
expand a seed into its state, and the ziggurat method (Marsaglia & Tsang 2000,
256 layers) for normal deviates: one 64-bit draw gives the layer (8 bits), the
sign (1 bit) and a 53-bit uniform; about 99 % of draws are accepted by one
comparison, the rest by the exact wedge test or, in the base layer, by
Marsaglia's exact tail method, so the deviates are exactly standard normal up to
the 53-bit resolution of the uniforms.
The state is owned by the caller, so a run's noise depends only on its seed: no
global random state, and every member of a parallel batch has its own stream.

State: ``s`` uint64 array of 4 (xoshiro state) and ``c`` float64 array of 2
(kept for the engine's signature; the ziggurat needs no cached deviate, and
:func:`rng_seed` zeroes it).
"""
import math

import numpy as np
from numba import njit, uint64

from ..errors import PiezoValueError, require_int

#: Number of ziggurat layers (the low 8 bits of a draw pick one).
ZIG_LAYERS = 256
#: Start of the tail, x_1 = r of the 256-layer normal ziggurat (Marsaglia & Tsang 2000).
ZIG_R = 3.6541528853610088


def _ziggurat_tables(n: int = ZIG_LAYERS, r: float = ZIG_R) -> tuple[np.ndarray, np.ndarray, float]:
    """Layer edges x_0 > x_1 = r > ... > x_n = 0 and heights f_i = exp(-x_i^2/2) of the normal ziggurat.

    Every layer has the area v = r f(r) + integral_r^inf f (the base strip with
    the tail); layer 0 is given the width x_0 = v / f(r). Returns (x, f, v).
    """
    fr = math.exp(-0.5 * r * r)
    v = r * fr + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
    x = np.zeros(n + 1)
    x[0] = v / fr
    x[1] = r
    for i in range(1, n - 1):
        x[i + 1] = math.sqrt(-2.0 * math.log(v / x[i] + math.exp(-0.5 * x[i] * x[i])))
    x[n] = 0.0
    return x, np.exp(-0.5 * x * x), v


ZIG_X, ZIG_F, ZIG_V = _ziggurat_tables()
_ZX = ZIG_X      # module globals are frozen into the compiled kernels as constants
_ZF = ZIG_F


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _rotl(x, k):
    return (x << uint64(k)) | (x >> uint64(64 - k))


@njit(cache=True, _nrt=False, error_model="numpy")
def rng_seed(s, c, seed):
    """Fill the state ``s`` (uint64[4]) and cache ``c`` (float64[2]) from ``seed`` with SplitMix64."""
    z = uint64(seed)
    for i in range(4):
        z = z + uint64(0x9E3779B97F4A7C15)
        x = z
        x = (x ^ (x >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> uint64(27))) * uint64(0x94D049BB133111EB)
        s[i] = x ^ (x >> uint64(31))
    c[0] = 0.0
    c[1] = 0.0


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def rng_next(s):
    """Next 64-bit integer of xoshiro256**."""
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    s3 = s[3]
    result = _rotl(s1 * uint64(5), 7) * uint64(9)
    t = s1 << uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    s[0] = s0
    s[1] = s1
    s[2] = s2
    s[3] = s3
    return result


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def rng_uniform(s):
    """Uniform deviate in [0, 1) with 53 random bits."""
    return (rng_next(s) >> uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def zig_layer(u):
    """One 64-bit draw ``u`` split for the ziggurat: (layer i, sign, candidate x = U * x_i).

    The low 8 bits pick the layer, bit 8 the sign, the top 53 bits the uniform.
    """
    i = np.int64(u & uint64(0xFF))
    neg = (u & uint64(0x100)) != uint64(0)
    return i, neg, (u >> uint64(11)) * (1.0 / 9007199254740992.0) * _ZX[i]


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _zig_draw(s):
    """The next draw of state ``s`` split by :func:`zig_layer` (keeps the 64-bit draw inside compiled code)."""
    return zig_layer(rng_next(s))


@njit(cache=True, _nrt=False, error_model="numpy")
def _normal_slow(s, i, x, neg):
    """The rare ziggurat cases: tail (layer 0) or wedge test, then redraw until accepted."""
    while True:
        if i == 0:
            # Marsaglia's tail method: r + a with a ~ Exp-tilted, exact for the normal beyond r
            while True:
                a = -math.log(1.0 - rng_uniform(s)) / ZIG_R
                b = -math.log(1.0 - rng_uniform(s))
                if b + b > a * a:
                    break
            x = ZIG_R + a
            return -x if neg else x
        y = _ZF[i] + rng_uniform(s) * (_ZF[i + 1] - _ZF[i])
        if y < math.exp(-0.5 * x * x):
            return -x if neg else x
        # rejected: a fresh draw
        i, neg, x = _zig_draw(s)
        if x < _ZX[i + 1]:
            return -x if neg else x


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def rng_normal(s, c):
    """Standard normal deviate (256-layer ziggurat; ``c`` is unused, see the module docstring)."""
    i, neg, x = _zig_draw(s)
    if x < _ZX[i + 1]:
        return -x if neg else x
    return _normal_slow(s, i, x, neg)


def new_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A fresh generator state (s, c) for ``seed`` (an integer, 0 <= seed < 2**63)."""
    seed = require_int("seed", seed, minimum=0)
    if seed > np.iinfo(np.int64).max:
        raise PiezoValueError(f"seed: expected a value below 2**63, got {seed}")
    s = np.zeros(4, dtype=np.uint64)
    c = np.zeros(2)
    rng_seed(s, c, int(seed))
    return s, c
