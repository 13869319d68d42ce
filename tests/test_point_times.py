"""Per-point times from the drivers' time fields (lidar/point_times.py): each convention's
unit and origin, and the fields that are not a sweep's times."""

from __future__ import annotations

import numpy as np

from gsf_data.lidar.point_times import sweep_time_offsets, time_offsets_ns

STAMP = 1_700_000_000_123_456_789
N = 3600


def turn() -> tuple[np.ndarray, np.ndarray]:
    azimuth = np.linspace(-np.pi, np.pi, N, endpoint=False)
    return 10 * np.cos(azimuth), 10 * np.sin(azimuth)


def test_each_driver_convention() -> None:
    offsets = np.linspace(0, 99_000_000, N).round().astype(np.int64)  # ns over a turn
    cases = {
        "velodyne float seconds after the sweep": (offsets / 1e9).astype(np.float32),
        "ouster uint32 ns after the sweep": offsets.astype(np.uint32),
        "hesai float64 epoch seconds": (STAMP + offsets) / 1e9,
        "livox uint64 epoch ns": (STAMP + offsets).astype(np.uint64),
    }
    for name, field in cases.items():
        got = time_offsets_ns(field, STAMP)
        assert got is not None and got.dtype == np.int32, name
        # float32 seconds hold ~7 digits (~6 us at 0.1 s); float64 epoch seconds ~0.3 us
        np.testing.assert_allclose(got, offsets, atol=10_000, err_msg=name)
    exact = time_offsets_ns(cases["livox uint64 epoch ns"], STAMP)
    assert exact is not None and np.array_equal(exact, offsets)


def test_times_that_cannot_be_offsets_are_not_kept() -> None:
    assert time_offsets_ns(np.array([0.0, np.nan]), STAMP) is None
    # epoch seconds an hour away from the scan's time do not fit int32 ns
    assert time_offsets_ns(np.array([STAMP / 1e9 + 3600.0]), STAMP) is None
    assert time_offsets_ns(np.zeros(0), STAMP) is not None


def test_a_packet_clock_is_not_a_sweep_time() -> None:
    """A field that spans ~1 ms while the points go all the way round is each packet's own
    clock (the shared VLP-16 PCD's time_stamp), not when the points were measured."""
    x, y = turn()
    packet = np.tile(np.arange(2_304, 1_306_369, 2_304), N // 567 + 1)[:N].astype(np.uint32)
    assert sweep_time_offsets(packet, STAMP, x, y) is None
    sweep = np.linspace(0, 0.099, N)
    kept = sweep_time_offsets(sweep, STAMP, x, y)
    assert kept is not None and kept.max() == 99_000_000
    # a narrow sector of a turn may take a few ms: kept
    narrow = sweep_time_offsets(np.linspace(0, 0.002, 100), STAMP, x[:100], y[:100])
    assert narrow is not None
    assert sweep_time_offsets(None, STAMP, x, y) is None
