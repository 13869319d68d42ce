"""Counter-based random numbers: a pure function of (key, counter), safe in numba kernels.

Results never depend on how work is split across workers or in which order points are
visited, because every draw is addressed by its own counter (e.g. the point index) under a key
derived from (seed, log, frame, stream). Built on the SplitMix64 finaliser.
"""

from __future__ import annotations

import hashlib

import numba
import numpy as np
import numpy.typing as npt

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_INV_2_53 = 1.0 / 9007199254740992.0
# normals draw from a salted copy of the key, so uniform(k, c) and normal(k, c) never share bits
_NORMAL_SALT = np.uint64(0xD1B54A32D192ED03)


def stream_key(*parts: int | str) -> np.uint64:
    """A 64-bit key naming one random stream, e.g. stream_key(seed, "log-0003", frame, "lidar")."""
    text = "\x1f".join(str(p) for p in parts).encode()
    key: np.uint64 = np.uint64(
        int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little")
    )
    return key


@numba.njit(cache=True, inline="always")
def mix64(x: np.uint64) -> np.uint64:
    """SplitMix64 finaliser: a bijective avalanche mix of a 64-bit word."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    mixed: np.uint64 = x ^ (x >> np.uint64(31))
    return mixed


@numba.njit(cache=True, inline="always")
def uniform(key: np.uint64, counter: np.uint64) -> float:
    """A float64 uniform in [0, 1) for (key, counter)."""
    bits = mix64(key + (counter + np.uint64(1)) * _GOLDEN)
    return float(bits >> np.uint64(11)) * _INV_2_53


# Acklam's rational approximation of the standard normal quantile (relative error < 1.2e-9):
# no transcendental functions in the central 95 % of draws, which keeps hot kernels cheap.
_A = (
    -3.969683028665376e01,
    2.209460984245205e02,
    -2.759285104469687e02,
    1.383577518672690e02,
    -3.066479806614716e01,
    2.506628277459239e00,
)
_B = (
    -5.447609879822406e01,
    1.615858368580409e02,
    -1.556989798598866e02,
    6.680131188771972e01,
    -1.328068155288572e01,
)
_C = (
    -7.784894002430293e-03,
    -3.223964580411365e-01,
    -2.400758277161838e00,
    -2.549732539343734e00,
    4.374664141464968e00,
    2.938163982698783e00,
)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
_P_LOW = 0.02425


@numba.njit(cache=True, inline="always")
def _is_tail(p: float) -> bool:
    return p < _P_LOW or p > 1.0 - _P_LOW


@numba.njit(cache=True, inline="always")
def _central_quantile(p: float) -> float:
    """normal_quantile for p in [_P_LOW, 1 - _P_LOW]: one rational function, no branch."""
    q = p - 0.5
    r = q * q
    return (
        (((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5])
        * q
        / (((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0)
    )


@numba.njit(cache=True, inline="always")
def _tail_quantile(p: float) -> float:
    """normal_quantile for p outside [_P_LOW, 1 - _P_LOW]."""
    q = float(np.sqrt(-2.0 * np.log(min(p, 1.0 - p))))
    x = (((((_C[0] * q + _C[1]) * q + _C[2]) * q + _C[3]) * q + _C[4]) * q + _C[5]) / (
        (((_D[0] * q + _D[1]) * q + _D[2]) * q + _D[3]) * q + 1.0
    )
    return x if p < 0.5 else -x


@numba.njit(cache=True, inline="always")
def normal_quantile(p: float) -> float:
    """The standard normal quantile (inverse CDF) at p in (0, 1)."""
    return _tail_quantile(p) if _is_tail(p) else _central_quantile(p)


@numba.njit(cache=True, inline="always")
def normal(key: np.uint64, counter: np.uint64) -> float:
    """A standard normal for (key, counter): the quantile of a uniform of the salted key."""
    # shift into the open interval (0, 1) so the quantile stays finite
    return normal_quantile(uniform(key ^ _NORMAL_SALT, counter) + 0.5 * _INV_2_53)


@numba.njit(cache=True)
def uniform_array(key: np.uint64, n: int) -> npt.NDArray[np.float64]:
    """(n,) float64 uniforms for counters 0..n-1 (vectorised form, e.g. for tests)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = uniform(key, np.uint64(i))
    return out


@numba.njit(cache=True, error_model="numpy")
def fill_normals(key: np.uint64, first: np.uint64, stride: np.uint64, out: np.ndarray) -> None:
    """out[k] = normal(key, first + stride * k) for each k of the (n,) float64 `out`, the
    same values bit for bit, several times faster: the central approximation for every draw
    in one branch-free loop (which vectorises), then the tails (about 5 % of draws) redone
    from a list of where they are. A branch per draw, as in normal(), keeps a loop scalar
    and costs ~10 ns a draw; this ~2-3 ns."""
    salted = key ^ _NORMAL_SALT
    n = out.shape[0]
    p = np.empty(n)
    for k in range(n):
        u = uniform(salted, first + stride * np.uint64(k)) + 0.5 * _INV_2_53
        p[k] = u
        out[k] = _central_quantile(u)
    tails = np.empty(n, np.int64)
    count = 0
    for k in range(n):  # a store every draw and a conditional count: no branch to mispredict
        tails[count] = k
        count += _is_tail(p[k])
    for j in range(count):
        k = tails[j]
        out[k] = _tail_quantile(p[k])


@numba.njit(cache=True)
def normal_array(key: np.uint64, n: int) -> npt.NDArray[np.float64]:
    """(n,) float64 standard normals for counters 0..n-1."""
    out = np.empty(n)
    fill_normals(key, np.uint64(0), np.uint64(1), out)
    return out
