"""A small, fast, explicitly seeded random number generator for the compiled loops.

xoshiro256** (Blackman & Vigna 2018) for uniform 64-bit integers, SplitMix64 to
expand a seed into its state, and the Box-Muller transform for normal deviates.
The state is owned by the caller, so a run's noise depends only on its seed: no
global random state, and every member of a parallel batch has its own stream.

State: ``s`` uint64 array of 4 (xoshiro state) and ``c`` float64 array of 2
(``c[0]`` = 1 if ``c[1]`` holds the second deviate of the last Box-Muller pair).
"""
import numpy as np
from numba import njit, uint64

from ..errors import PiezoValueError, require_int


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
def rng_normal(s, c):
    """Standard normal deviate (Box-Muller; the second value of each pair is cached in ``c``)."""
    if c[0] != 0.0:
        c[0] = 0.0
        return c[1]
    u1 = 1.0 - rng_uniform(s)  # (0, 1]
    u2 = rng_uniform(s)
    r = np.sqrt(-2.0 * np.log(u1))
    a = 2.0 * np.pi * u2
    c[0] = 1.0
    c[1] = r * np.sin(a)
    return r * np.cos(a)


def new_state(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A fresh generator state (s, c) for ``seed`` (an integer, 0 <= seed < 2**63)."""
    seed = require_int("seed", seed, minimum=0)
    if seed > np.iinfo(np.int64).max:
        raise PiezoValueError(f"seed: expected a value below 2**63, got {seed}")
    s = np.zeros(4, dtype=np.uint64)
    c = np.zeros(2)
    rng_seed(s, c, int(seed))
    return s, c
