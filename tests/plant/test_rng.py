"""Tests of the compiled generator (plant/rng.py): xoshiro256** with SplitMix64 seeding and a ziggurat.

Independent expectations: a plain-Python implementation of SplitMix64 and
xoshiro256** (Blackman & Vigna 2018, the published reference algorithm) with
explicit 64-bit masking, written here without looking at the kernel's arithmetic;
the published first SplitMix64 output for seed 0; the ziggurat's tables against
their closed-form definition (equal layer areas v = r f(r) + integral_r^inf f,
Marsaglia & Tsang's r for 256 layers); its accepted fast-path deviates against the
reference uniforms; statistics of 400k deviates against the standard normal's
closed forms (mean, variance, skewness, excess kurtosis with their standard
errors, tail probabilities with binomial bounds, a Kolmogorov-Smirnov test); and
each kernel against its plain-Python form (numba's ``.py_func``).
"""
import math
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


def test_reseeding_restarts_the_stream_and_clears_the_cache():
    s, c = rng.new_state(5)
    first = [rng.rng_normal(s, c) for _ in range(3)]
    c[:] = 7.0
    rng.rng_seed(s, c, 5)
    assert list(c) == [0.0, 0.0]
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


def test_ziggurat_tables_have_equal_layer_areas():
    x, f, v = rng.ZIG_X, rng.ZIG_F, rng.ZIG_V
    n = rng.ZIG_LAYERS
    assert x.shape == (n + 1,) and x[1] == rng.ZIG_R and x[n] == 0.0
    assert np.all(np.diff(x) < 0)                                  # x_0 > x_1 = r > ... > x_n = 0
    np.testing.assert_allclose(f, np.exp(-0.5 * x**2), rtol=0, atol=0)
    # the base strip with the tail, closed form of the normal's unnormalised tail integral
    r = rng.ZIG_R
    assert v == pytest.approx(r * math.exp(-r * r / 2) + math.sqrt(math.pi / 2) * math.erfc(r / math.sqrt(2)),
                              rel=1e-15)
    assert x[0] * f[1] == pytest.approx(v, rel=1e-14)              # layer 0: width v / f(r)
    areas = x[1:n] * (f[2:] - f[1:n])                              # layers 1 .. n-1, the top one reaching f = 1
    np.testing.assert_allclose(areas, v, rtol=1e-9)
    # the rectangles cover the half-curve (integral_0^inf f = sqrt(pi/2)) with the wedges above it
    assert math.sqrt(math.pi / 2) < n * v < 1.01 * math.sqrt(math.pi / 2)


def test_fast_path_deviates_are_the_layer_scaled_reference_uniforms():
    """A draw u gives layer i = u & 255, sign bit 8 and U = (u >> 11) / 2**53; x = U x_i is accepted if x < x_(i+1)."""
    seed = 31337
    ref = RefXoshiro(seed)
    s, c = rng.new_state(seed)
    checked = 0
    for _ in range(2000):
        u = ref.next()
        i = u & 0xFF
        x = (u >> 11) / 2.0**53 * rng.ZIG_X[i]
        if not x < rng.ZIG_X[i + 1]:
            break                                                   # a slow-path draw: the streams part here
        got = rng.rng_normal(s, c)
        assert got == (-x if (u >> 8) & 1 else x)
        checked += 1
    assert checked > 20                                             # ~99 % of draws take the fast path


def test_normal_statistics_against_closed_forms():
    n = 400_000
    z = normals(20240601, n)
    assert np.all(np.isfinite(z))
    # standard errors of the sample moments of a normal: mean 1/sqrt(n), variance sqrt(2/n),
    # skewness sqrt(6/n), excess kurtosis sqrt(24/n); 5 standard errors each
    assert abs(z.mean()) < 5 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 5 * math.sqrt(2 / n)
    assert abs(stats.skew(z)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(z)) < 5 * math.sqrt(24 / n)
    assert stats.kstest(z, stats.norm.cdf).pvalue > 1e-3
    # tails: P(|Z| > a) = erfc(a / sqrt 2), counts within 5 binomial standard deviations;
    # a = r tests the tail method of the base layer, a = 4.5 the far tail
    for a in (1.0, 2.0, 3.0, rng.ZIG_R, 4.5):
        p = math.erfc(a / math.sqrt(2))
        k = int(np.count_nonzero(np.abs(z) > a))
        assert abs(k - n * p) < 5 * math.sqrt(n * p * (1 - p)) + 1, (a, k, n * p)
    # symmetric: as many positive as negative deviates
    assert abs(np.count_nonzero(z > 0) - n / 2) < 5 * math.sqrt(n / 4)
    # successive deviates uncorrelated (standard error 1/sqrt(n))
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 5 / math.sqrt(n)


def test_wedge_and_tail_paths_are_exact():
    """Deviates from the slow paths only: the wedge layers' and the tail's conditional distributions.

    Beyond r the normal conditioned on |Z| > r has P(|Z| > r + d | |Z| > r) = erfc((r+d)/sqrt2) / erfc(r/sqrt2).
    """
    n = 400_000
    z = np.abs(normals(99, n))
    tail = z[z > rng.ZIG_R]
    assert tail.size > 50
    for d in (0.2, 0.5):
        p = math.erfc((rng.ZIG_R + d) / math.sqrt(2)) / math.erfc(rng.ZIG_R / math.sqrt(2))
        k = np.count_nonzero(tail > rng.ZIG_R + d)
        assert abs(k - tail.size * p) < 5 * math.sqrt(tail.size * p * (1 - p)) + 1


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
                assert a == pytest.approx(b, rel=1e-14, abs=1e-15)      # the tail's log may differ by an ulp
            np.testing.assert_array_equal(s1, s2)
            assert c1[0] == c2[0]


# --- the public seeding function's input ---------------------------------------------------------
@pytest.mark.parametrize("seed", [-1, 1.5, 2 ** 63])
def test_new_state_rejects_seeds_outside_its_documented_domain(seed):
    with pytest.raises((PiezoValueError, PiezoTypeError), match="seed"):
        rng.new_state(seed)
