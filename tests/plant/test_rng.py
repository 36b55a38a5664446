"""Tests of the compiled generator (plant/rng.py): xoshiro256** with SplitMix64 seeding and Box-Muller.

Independent expectations: a plain-Python implementation of SplitMix64 and
xoshiro256** (Blackman & Vigna 2018, the published reference algorithm) with
explicit 64-bit masking, written here without looking at the kernel's arithmetic;
the published first SplitMix64 output for seed 0; the Box-Muller transform on
the reference uniforms; statistics of 200k deviates (mean, variance, a
Kolmogorov-Smirnov test against scipy.stats.norm); and each kernel against its
plain-Python form (numba's ``.py_func``).
"""
import warnings

import numpy as np
import pytest
from scipy import stats

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant import rng

MASK = (1 << 64) - 1


# --- the reference algorithm, plain Python integers ------------------------------------------
def splitmix64_outputs(seed, n):
    """The first ``n`` outputs of SplitMix64 started at ``seed``."""
    z = seed & MASK
    out = []
    for _ in range(n):
        z = (z + 0x9E3779B97F4A7C15) & MASK
        x = z
        x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
        out.append(x ^ (x >> 31))
    return out


def rotl(x, k):
    return ((x << k) | (x >> (64 - k))) & MASK


class RefXoshiro:
    """xoshiro256** of the reference C code, on Python ints masked to 64 bits."""

    def __init__(self, seed):
        self.s = splitmix64_outputs(seed, 4)

    def next(self):
        s = self.s
        result = (rotl((s[1] * 5) & MASK, 7) * 9) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        return result

    def uniform(self):
        return (self.next() >> 11) / 2.0**53

    def normal_pair(self):
        u1 = 1.0 - self.uniform()
        u2 = self.uniform()
        r = np.sqrt(-2.0 * np.log(u1))
        return r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)


def normals(seed, n):
    s, c = rng.new_state(seed)
    return np.array([rng.rng_normal(s, c) for _ in range(n)])


# --- seeding and the integer stream ------------------------------------------------------------
def test_splitmix64_reference_matches_published_first_output():
    # The SplitMix64 reference (Steele, Lea & Flood 2014; Vigna's splitmix64.c) started at 0.
    assert splitmix64_outputs(0, 1)[0] == 0xE220A8397B1DCDAF


@pytest.mark.parametrize("seed", [0, 1, 42, 123456789, 2**62 + 12345])
def test_seeding_is_splitmix64(seed):
    s, c = rng.new_state(seed)
    assert s.dtype == np.uint64 and s.shape == (4,)
    assert [int(v) for v in s] == splitmix64_outputs(seed, 4)
    assert list(c) == [0.0, 0.0]


@pytest.mark.parametrize("seed", [0, 7, 987654321])
def test_first_20_outputs_equal_reference_xoshiro256starstar(seed):
    s, _ = rng.new_state(seed)
    ref = RefXoshiro(seed)
    got = [int(rng.rng_next(s)) for _ in range(20)]
    assert got == [ref.next() for _ in range(20)]
    assert [int(v) for v in s] == ref.s  # state advanced identically


def test_same_seed_same_stream_different_seed_different_stream():
    a = normals(2024, 1000)
    b = normals(2024, 1000)
    c = normals(2025, 1000)
    np.testing.assert_array_equal(a, b)
    assert not np.any(a == c)  # continuous deviates of independent streams never coincide
    assert abs(np.corrcoef(a, c)[0, 1]) < 0.15


def test_reseeding_restarts_the_stream_and_clears_the_cached_deviate():
    s, c = rng.new_state(5)
    first = [rng.rng_normal(s, c) for _ in range(3)]  # leaves a cached second deviate
    assert c[0] == 1.0
    rng.rng_seed(s, c, 5)
    assert c[0] == 0.0
    assert [rng.rng_normal(s, c) for _ in range(3)] == first


# --- uniform and normal deviates ---------------------------------------------------------------
def test_uniform_is_top_53_bits_over_2_53_and_in_unit_interval():
    s, _ = rng.new_state(99)
    ref = RefXoshiro(99)
    u = np.array([rng.rng_uniform(s) for _ in range(20000)])
    expected = np.array([ref.uniform() for _ in range(20000)])
    np.testing.assert_array_equal(u, expected)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01
    assert abs(u.var() - 1.0 / 12.0) < 0.003


def test_uniform_of_the_largest_integer_stays_below_one():
    # (2**64 - 1) >> 11 = 2**53 - 1, the largest 53-bit mantissa: (2**53 - 1) / 2**53 < 1.
    assert ((MASK >> 11) * (1.0 / 9007199254740992.0)) < 1.0
    assert ((MASK >> 11) / 2.0**53) == 1.0 - 2.0**-53


def test_normals_are_box_muller_pairs_of_the_reference_uniforms():
    seed = 31337
    ref = RefXoshiro(seed)
    expected = []
    for _ in range(50):
        expected += list(ref.normal_pair())
    got = normals(seed, 100)
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-15)


def test_normal_statistics_and_kolmogorov_smirnov():
    z = normals(20240601, 200_000)
    assert np.all(np.isfinite(z))
    # standard error of the mean 1/sqrt(n) = 0.0022, of the variance sqrt(2/n) = 0.0032
    assert abs(z.mean()) < 0.012
    assert abs(z.var() - 1.0) < 0.016
    assert abs(stats.skew(z)) < 0.03
    assert abs(stats.kurtosis(z)) < 0.06
    assert stats.kstest(z, stats.norm.cdf).pvalue > 1e-3
    # the two halves of each Box-Muller pair are uncorrelated
    assert abs(np.corrcoef(z[0::2], z[1::2])[0, 1]) < 0.015


# --- compiled kernels against their plain-Python form -------------------------------------------
def test_compiled_equals_py_func():
    s1, c1 = rng.new_state(77)
    s2 = np.zeros(4, dtype=np.uint64)
    c2 = np.zeros(2)
    with warnings.catch_warnings(), np.errstate(over="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy uint64 scalars warn on the intended wrap
        rng.rng_seed.py_func(s2, c2, 77)
        np.testing.assert_array_equal(s1, s2)
        for i in range(300):
            if i % 3 == 0:
                assert rng.rng_next(s1) == rng.rng_next.py_func(s2)
            elif i % 3 == 1:
                assert rng.rng_uniform(s1) == rng.rng_uniform.py_func(s2)
            else:
                a = rng.rng_normal(s1, c1)
                b = rng.rng_normal.py_func(s2, c2)
                assert a == pytest.approx(b, rel=1e-14, abs=1e-15)
            np.testing.assert_array_equal(s1, s2)
            assert c1[0] == c2[0]


# --- the public seeding function's input ---------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 1.5, 2 ** 63])
def test_new_state_rejects_seeds_outside_its_documented_domain(seed):
    with pytest.raises((PiezoValueError, PiezoTypeError), match="seed"):
        rng.new_state(seed)
