"""The ring of every point of a scan in firing order, given the rings' elevations: a Viterbi
pass over the points (`ring_recovery.from_firing_order` finds the columns and the table).

Most ROS drivers and nuScenes write a spinning LiDAR's points firing column after firing
column, each column's lasers in elevation order; returns are missing where a laser saw
nothing, and a stray return (off the ego's own body) can sit anywhere, so the rings are the
most likely path through the columns rather than a rank within each.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def firing_rings(signed: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N,) int64 the most likely ring of every point of a firing-order scan (Viterbi).

    signed: (N,) radians, each point's elevation signed so that a column rises; table: (B,)
    radians ascending, the rings' elevations in the same sign.

    A point either continues its column on a higher ring (skipped rings cost SKIP each: those
    beams saw nothing) or, where its elevation falls below the previous point's, starts a new
    column (NEW_COLUMN, plus SKIP per missing lowest ring);
    each point costs its elevation error in ring spacings, capped so that a stray return (off
    the ego's own body, say) costs no more than a skipped ring and cannot derail its column.
    """
    n, beams = signed.shape[0], table.shape[0]
    spacing = (table[-1] - table[0]) / max(beams - 1, 1)
    skip, new_column, cap = 0.3, 1.0, 2.0
    cost = np.empty(beams)
    for r in range(beams):
        cost[r] = min(abs(signed[0] - table[r]) / spacing, cap) + skip * r
    came = np.empty((n, beams), np.int16)  # previous ring, or -1 - previous for a new column
    nxt = np.empty(beams)
    for i in range(1, n):
        falls = signed[i] < signed[i - 1]  # a column only ever starts where elevation falls back
        best_all, arg_all = np.inf, 0
        for r in range(beams):
            if cost[r] < best_all:
                best_all, arg_all = cost[r], r
        running, arg = np.inf, -1
        for r in range(beams):
            emit = min(abs(signed[i] - table[r]) / spacing, cap)
            # continue the column from any lower ring r0: cost[r0] + skip * (r - r0 - 1)
            if r > 0 and cost[r - 1] + skip * (-(r - 1)) < running:
                running, arg = cost[r - 1] - skip * (r - 1), r - 1
            stay = running + skip * (r - 1) if arg >= 0 else np.inf
            start = best_all + new_column + skip * r if falls else np.inf
            if stay <= start:
                nxt[r], came[i, r] = stay + emit, arg
            elif start < np.inf:
                nxt[r], came[i, r] = start + emit, -1 - arg_all
            else:  # unreachable: ring r cannot follow anything here
                nxt[r], came[i, r] = np.inf, 0
        cost[:] = nxt
    ring = np.empty(n, np.int64)
    r = int(np.argmin(cost))
    for i in range(n - 1, -1, -1):
        ring[i] = r
        if i > 0:
            prev = came[i, r]
            r = prev if prev >= 0 else -1 - prev
    return ring
