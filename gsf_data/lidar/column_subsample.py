"""Which azimuth columns an LD scan keeps: every k-th column from a phase, inside the sweep.

Column c is kept when d = c - phase is in [0, span) (span = width - phase: columns below the
phase wrap past it as unsigned integers) and k divides d, tested as (d * M) mod 2^b <= M - 1
for M = ceil(2^b / k) (Lemire, Kaser & Kurz 2019): a multiply, which vectorizes, where a
table lookup needs a gather and % a division. In b = 64 bits the test is exact for d < 2^32;
in 32 bits for d < 2^16, and AVX2 multiplies 32-bit lanes natively but 64-bit ones only
emulated, so sweeps of up to 2^16 columns take the 32-bit test (4x faster on one scan).
"""

from __future__ import annotations

import numba
import numpy as np

SPAN_32 = 1 << 16  # sweeps of up to this many columns take the 32-bit test


def divisibility_multiple(k: int) -> np.uint64:
    """M = ceil(2^64 / k) mod 2^64 of the 64-bit test (0 for k = 1: every d passes)."""
    multiple: np.uint64 = np.uint64(-(-(2**64) // k) % 2**64)
    return multiple


@numba.njit(cache=True, nogil=True)
def column_flags(
    columns: np.ndarray, k: int, phase: np.int64, span: np.uint64, multiple: np.uint64
) -> np.ndarray:
    """(N,) uint8: 1 where column c of (N,) integer `columns` is kept (see the module);
    multiple: `divisibility_multiple(k)`."""
    n = columns.shape[0]
    on = np.empty(n, np.uint8)
    if span <= np.uint64(SPAN_32):
        m32 = np.uint32((((1 << 32) + k - 1) // k) & 0xFFFFFFFF)
        span32, phase32 = np.uint32(span), np.int32(phase)
        for i in range(n):
            d32 = np.uint32(np.int32(columns[i]) - phase32)
            on[i] = (d32 < span32) & (np.uint32(d32 * m32) <= np.uint32(m32 - np.uint32(1)))
    else:
        for i in range(n):
            d = np.uint64(np.int64(columns[i]) - phase)
            on[i] = (d < span) & (d * multiple <= multiple - np.uint64(1))
    return on
