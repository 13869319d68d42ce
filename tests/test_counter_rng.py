"""Counter-based random numbers (gsf_data/counter_rng.py): the bulk normal draws are the
scalar ones bit for bit, and the normal quantile is Acklam's approximation."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from gsf_data.counter_rng import (
    _A,
    _B,
    _C,
    _D,
    _P_LOW,
    fill_normals,
    normal,
    normal_array,
    normal_quantile,
    stream_key,
)


@numba.njit(cache=True)
def _scalar_normals(key: np.uint64, first: int, stride: int, n: int) -> np.ndarray:
    out = np.empty(n)
    for k in range(n):
        out[k] = normal(key, np.uint64(first + stride * k))
    return out


@pytest.mark.parametrize(("first", "stride"), [(0, 1), (0, 2), (1, 2), (12_345, 7)])
def test_fill_normals_are_normal_bit_for_bit(first: int, stride: int) -> None:
    key = stream_key(0, "log-0001", 3, "lidar")
    n = 300_000
    bulk = np.empty(n)
    fill_normals(key, np.uint64(first), np.uint64(stride), bulk)
    scalar = _scalar_normals(key, first, stride, n)
    assert np.array_equal(bulk.view(np.uint64), scalar.view(np.uint64))
    # both branches of the quantile were taken: about 2 x 2.425 % of the draws are tails
    tails = np.abs(bulk) > 1.97
    assert 0.04 < tails.mean() < 0.058
    assert abs(bulk.mean()) < 0.01 and abs(bulk.std() - 1.0) < 0.01
    assert np.array_equal(normal_array(key, 1000), _scalar_normals(key, 0, 1, 1000))


def test_fill_normals_of_nothing() -> None:
    out = np.empty(0)
    fill_normals(np.uint64(1), np.uint64(0), np.uint64(2), out)
    assert out.shape == (0,)


def _acklam(p: float) -> float:
    """Acklam's rational approximation written out in plain Python, as published."""
    if p < _P_LOW or p > 1 - _P_LOW:
        q = math.sqrt(-2 * math.log(min(p, 1 - p)))
        x = (((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) / (
            (((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1
        )
        return x if p < 0.5 else -x
    q = p - 0.5
    r = q * q
    num = (((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]) * q
    return num / (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1)


def test_normal_quantile_is_acklams_approximation() -> None:
    grid = [1e-12, 1e-6, 0.001, 0.02, _P_LOW, 0.1, 0.3, 0.5, 0.7, 0.9, 1 - _P_LOW, 0.99, 0.999]
    for p in grid:
        assert normal_quantile(p) == pytest.approx(_acklam(p), rel=1e-15, abs=1e-15)
    # its quantiles are the normal's to Acklam's 1.2e-9 (relative)
    for p, z in [(0.975, 1.959963984540054), (0.5, 0.0), (0.001, -3.090232306167814)]:
        assert normal_quantile(p) == pytest.approx(z, rel=2e-9, abs=1e-12)
