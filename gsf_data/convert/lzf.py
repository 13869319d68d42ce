"""LZF decompression (liblzf's format, which PCD's binary_compressed uses), a numba kernel.

An LZF stream is control bytes, each starting a literal run (ctrl < 32: ctrl + 1 bytes
copied) or a back-reference (length ctrl >> 5, + a byte when that is 7, + 2 bytes, copied
from `((ctrl & 0x1F) << 8) + next byte + 1` bytes back in the output, possibly overlapping).
"""

from __future__ import annotations

import numba
import numpy as np

LZF_ERRORS = {  # lzf_decompress's codes
    -1: "LZF data decompresses to more bytes than it says",
    -2: "LZF data ends inside a literal run or back-reference",
    -3: "LZF back-reference points before the start of the output",
}


@numba.njit(cache=True)
def lzf_decompress(source: np.ndarray, out: np.ndarray) -> tuple[int, int]:
    """Decompress the LZF stream `source` (uint8) into `out` (uint8, its expected size).

    Returns (bytes written, bytes of source read); bytes written is -1 when the stream would
    overrun `out`, -2 when it ends inside a run, -3 for a back-reference before the start
    (LZF_ERRORS says each in words).
    """
    ip, op = 0, 0
    n_in, n_out = source.size, out.size
    while ip < n_in:
        ctrl = np.int64(source[ip])
        ip += 1
        if ctrl < 32:  # a literal run of ctrl + 1 bytes
            run = ctrl + 1
            if ip + run > n_in:
                return -2, ip - 1
            if op + run > n_out:
                return -1, ip - 1
            out[op : op + run] = source[ip : ip + run]
            ip += run
            op += run
            continue
        at = ip - 1
        length = ctrl >> 5  # a back-reference of length + 2 bytes
        if length == 7:
            if ip >= n_in:
                return -2, at
            length += np.int64(source[ip])
            ip += 1
        if ip >= n_in:
            return -2, at
        ref = op - ((ctrl & 0x1F) << 8) - np.int64(source[ip]) - 1
        ip += 1
        length += 2
        if ref < 0:
            return -3, at
        if op + length > n_out:
            return -1, at
        # byte by byte: the reference may overlap the bytes it produces (a repeating pattern)
        for k in range(length):
            out[op + k] = out[ref + k]
        op += length
    return op, ip
