"""Ring recovery for any spinning LiDAR (16 to 128 beams, any point order), and its refusal
of clouds that do not come from one: real VLP-16, VLP-32C and Hesai XT16 scans, KITTI, and
synthetic scans of known beam tables with lasers set off the optical centre."""

from __future__ import annotations

import numpy as np
import pytest
from real_data import real_file

from gsf_data.lidar.ld_simulation import LdScanSimulator, LdSpec
from gsf_data.lidar.ring_recovery import (
    BeamTableMismatchError,
    NotSpinningLidarError,
    from_beam_table,
    recover_rings,
    ring_confidence,
)
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration

# the published VLP-32C vertical angles (degrees), which the real scan reproduces
VLP32C = np.array(
    [
        *(-25, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4, -3.667, -3.333),
        *(-3, -2.667, -2.333, -2, -1.667, -1.333, -1, -0.667, -0.333, 0, 0.333, 0.667, 1),
        *(1.333, 1.667, 2.333, 3.333, 4.667, 7, 10.333, 15),
    ]
)
VLP16 = np.arange(-15.0, 16.0, 2.0)
# Pandar40-like: 0.33 deg from -6 to +2, 1 deg outside
PANDAR40 = np.concatenate([np.arange(-16.0, -6.5), np.linspace(-6, 2, 25), [3, 4, 5, 6, 7]])
# Pandar64-like: 0.167 deg from -6 to +2, wider outside (up to 6 deg)
PANDAR64 = np.concatenate(
    [[-25, -19, -14, -13, -12, -11, -10, -9, -8, -7], np.linspace(-6, 2, 49), [3, 5, 7, 11, 15]]
)
OS1_64 = np.linspace(-22.5, 22.5, 64)
OS2_128 = np.linspace(-11.25, 11.25, 128)  # uniform, 0.18 deg


def _dense_128() -> np.ndarray:
    """128 beams, 0.1 deg apart from -4 to +4 deg, spacing growing towards -25 and +15."""
    up = np.cumsum(np.geomspace(0.15, 1.6, 16))
    down = np.cumsum(np.geomspace(0.15, 2.0, 31))
    return np.concatenate([-4 - down * 21 / down[-1], np.linspace(-4, 4, 81), 4 + up * 11 / up[-1]])


DENSE_128 = np.sort(_dense_128())
TABLES = {
    "vlp16": VLP16,
    "vlp32c": VLP32C,
    "pandar40": PANDAR40,
    "os1_64": OS1_64,
    "pandar64": PANDAR64,
    "dense128": DENSE_128,
    "os2_128": OS2_128,
}


def _spinning_scan(
    table_deg: np.ndarray,
    seed: int = 0,
    order: str = "shuffled",
    offsets: str = "stack",
    columns: int = 2048,
    height: float = 1.8,
    sensor_seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z (N,) metres and ring (N,) of a spinning LiDAR scan `height` above flat ground,
    among buildings 12-70 m away and a dozen boxes (cars) 4-20 m away.

    Each laser fires from its own origin above the optical centre: "stack", offsets rising
    from -2 to +2 cm with elevation plus 3 mm of scatter (emitters behind one lens);
    "blocks", two halves 8 cm apart (HDL-64E); "random", uniform within 1 cm. Each laser
    fires at its own azimuth offset (within 1 deg); 2 cm range noise, 5 % dropouts and 0.1 %
    dust returns at 0.8-4 m. order: "shuffled", "column" (firing columns, lowest beam
    first), "packet" (columns with the lasers interleaved as a VLP-16 fires them), "row"
    (beam after beam), "distance", or "organised" (rows from the top beam, NaN for no return).
    sensor_seed: draws the lasers' offsets apart from the scene (another scan of one sensor);
    None: from `seed`, with the scene.
    """
    rng = np.random.default_rng(seed)
    unit = rng if sensor_seed is None else np.random.default_rng(sensor_seed)
    el = np.deg2rad(np.sort(table_deg))
    b = len(el)
    if offsets == "stack":
        h = np.linspace(-0.02, 0.02, b) + 0.003 * unit.standard_normal(b)
    elif offsets == "blocks":
        h = np.where(np.arange(b) < b // 2, -0.04, 0.04) + 0.003 * unit.standard_normal(b)
    else:
        h = unit.uniform(-0.01, 0.01, b)
    az = np.deg2rad(-180 + (np.arange(columns) + 0.5) * 360 / columns)[None, :]
    az = az + np.deg2rad(unit.uniform(-1, 1, b))[:, None]
    e = np.broadcast_to(el[:, None], az.shape)
    d = np.stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)], -1)
    o = np.zeros(d.shape)
    o[..., 2] = h[:, None]
    down = d[..., 2] < 0
    t = np.where(down, (-height - o[..., 2]) / np.where(down, d[..., 2], -1.0), np.inf)
    sector = ((az + np.pi) / (2 * np.pi) * 24).astype(np.int64) % 24
    wall_r, wall_h = rng.uniform(12, 70, 24)[sector], rng.uniform(3, 25, 24)[sector]
    tw = wall_r / np.cos(e)
    zw = o[..., 2] + tw * d[..., 2]
    t = np.where((zw < wall_h) & (zw > -height) & (tw < t), tw, t)
    for _ in range(12):
        centre = rng.uniform(-20, 20, 2)
        while np.hypot(*centre) < 4:
            centre = rng.uniform(-20, 20, 2)
        half = rng.uniform([0.8, 0.8, 0.6], [2.4, 1.2, 1.0])
        low = np.array([centre[0] - half[0], centre[1] - half[1], -height])
        high = np.array([centre[0] + half[0], centre[1] + half[1], -height + 2 * half[2]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (low - o) / d, (high - o) / d
        near = np.nanmax(np.minimum(t1, t2), -1)
        far = np.nanmin(np.maximum(t1, t2), -1)
        t = np.where((far >= near) & (near > 0) & (near < t), near, t)
    ring = np.broadcast_to(np.arange(b)[:, None], az.shape)
    keep = np.isfinite(t) & (t < 120) & (rng.random(az.shape) > 0.05)
    p = o + (t + 0.02 * rng.standard_normal(t.shape))[..., None] * d
    if order == "organised":
        p = np.where(keep[..., None], p, np.nan)[::-1].reshape(-1, 3)
        return p[:, 0], p[:, 1], p[:, 2], ring[::-1].reshape(-1).astype(np.int16)
    column = np.broadcast_to(np.arange(columns)[None, :], az.shape)
    p, ring, column = p[keep], ring[keep], column[keep]
    dust = rng.integers(0, b * columns, len(p) // 1000)
    dr, dc = np.unravel_index(dust, az.shape)
    p = np.concatenate([p, o[dr, dc] + rng.uniform(0.8, 4, len(dust))[:, None] * d[dr, dc]])
    ring, column = np.concatenate([ring, dr]), np.concatenate([column, dc])
    if order == "shuffled":
        perm = rng.permutation(len(p))
    elif order == "column":
        perm = np.lexsort((ring, column))
    elif order == "packet":
        fired = np.argsort(np.argsort(np.arange(b) % 2 * b + np.arange(b)))
        perm = np.lexsort((fired[ring], column))
    elif order == "row":
        perm = np.lexsort((column, ring))
    else:
        perm = np.argsort(np.linalg.norm(p, axis=1))
    return p[perm, 0], p[perm, 1], p[perm, 2], ring[perm].astype(np.int16)


def _pcd(name: str) -> dict[str, np.ndarray]:
    pcd_file = pytest.importorskip("gsf_data.convert.pcd_file")
    return pcd_file.read_pcd(real_file(f"pcd/{name}")).fields


def _xyz(fields: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return fields["x"], fields["y"], fields["z"]


def test_real_vlp16_rings_match_its_laser_ids() -> None:
    fields = _pcd("velodyne_vlp16.pcd")
    x, y, z = _xyz(fields)
    # channel is the laser: ring = rank of its elevation among the lasers present
    channel = fields["channel"].astype(np.int64)
    lasers = np.unique(channel)
    elevation_of = {c: np.median(np.arcsin(fields["elevation"][channel == c])) for c in lasers}
    rank = {c: k for k, c in enumerate(sorted(lasers, key=elevation_of.__getitem__))}
    truth = np.array([rank[c] for c in channel])
    recovered = recover_rings(x, y, z)
    assert recovered.method == "elevation_clusters"
    # 15 of 16 lasers returned; the absent one (-15 deg) lies beyond the end of the fan,
    # so rings count from the lowest present beam, -13 deg
    assert recovered.num_rings == len(lasers) == 15 and recovered.missing_rings == ()
    np.testing.assert_allclose(np.rad2deg(recovered.elevations), np.arange(-13, 16, 2), atol=0.05)
    assert np.mean(recovered.ring == truth) >= 0.99
    assert recovered.confidence >= 0.99
    assert recovered.summary() == "15 rings (elevation_clusters, confidence 1.00)"
    shuffled = np.random.default_rng(0).permutation(len(x))
    again = recover_rings(x[shuffled], y[shuffled], z[shuffled])
    assert np.mean(again.ring == truth[shuffled]) >= 0.99


def test_real_vlp32c_elevations_match_the_published_table() -> None:
    x, y, z = _xyz(_pcd("velodyne_vlp32.pcd"))
    recovered = recover_rings(x, y, z)
    assert recovered.num_rings == 32 and recovered.confidence >= 0.99
    assert np.abs(np.rad2deg(recovered.elevations) - VLP32C).max() < 0.1
    assert abs(recovered.beam_spacing_deg - 0.333) < 0.01
    # the published table gives the same rings
    table = from_beam_table(x, y, z, np.deg2rad(VLP32C))
    assert np.mean(table.ring == recovered.ring) >= 0.99


def test_real_hesai_xt16_matches_its_factory_table() -> None:
    x, y, z = _xyz(_pcd("hesai_xt16.pcd"))
    factory = np.loadtxt(real_file("pcd/PandarXT16.csv"), delimiter=",", skiprows=1)
    table = np.deg2rad(factory[:, 1])  # channel order: +15 deg first
    recovered = recover_rings(x, y, z)
    assert recovered.method == "elevation_clusters" and recovered.num_rings == 16
    assert np.abs(recovered.elevations - np.sort(table)).max() < np.deg2rad(0.1)
    calibrated = recover_rings(x, y, z, table)
    assert calibrated.method == "beam_table"
    np.testing.assert_allclose(calibrated.elevations, np.sort(table))
    assert np.mean(calibrated.ring == recovered.ring) >= 0.99


@pytest.mark.parametrize("name", TABLES)
def test_synthetic_scans_in_scrambled_order(name: str) -> None:
    table = TABLES[name]
    x, y, z, ring = _spinning_scan(table, seed=1)
    recovered = recover_rings(x, y, z)
    assert recovered.method == "elevation_clusters"
    assert recovered.num_rings == len(table)
    assert np.abs(np.rad2deg(recovered.elevations) - table).max() < 0.02
    assert np.mean(recovered.ring == ring) >= 0.99
    assert recovered.confidence >= 0.99
    assert abs(recovered.beam_spacing_deg - np.diff(table).min()) < 0.01


@pytest.mark.parametrize("offsets", ["blocks", "random"])
@pytest.mark.parametrize("name", ["vlp32c", "pandar64", "dense128"])
def test_synthetic_scans_whatever_the_lasers_offsets(name: str, offsets: str) -> None:
    x, y, z, ring = _spinning_scan(TABLES[name], seed=2, offsets=offsets)
    recovered = recover_rings(x, y, z)
    assert recovered.num_rings == len(TABLES[name])
    assert np.mean(recovered.ring == ring) >= 0.99


@pytest.mark.parametrize("order", ["column", "packet", "row", "distance", "organised"])
def test_synthetic_scans_in_any_point_order(order: str) -> None:
    x, y, z, ring = _spinning_scan(PANDAR64, seed=3, order=order)
    recovered = recover_rings(x, y, z)
    assert recovered.num_rings == 64
    assert len(recovered.ring) == len(x)
    returned = np.isfinite(x)  # an organised cloud's no-returns have no ring to find
    assert np.mean(recovered.ring[returned] == ring[returned]) >= 0.99


def test_a_beam_without_returns_inside_the_fan_keeps_its_number() -> None:
    x, y, z, ring = _spinning_scan(VLP16, seed=4, columns=1800)
    silent = ring != 8  # the +1 deg laser saw nothing
    recovered = recover_rings(x[silent], y[silent], z[silent])
    assert recovered.num_rings == 16 and recovered.missing_rings == (8,)
    assert abs(np.rad2deg(recovered.elevations[8]) - 1.0) < 0.05
    assert np.mean(recovered.ring == ring[silent]) >= 0.99
    assert recovered.summary().endswith(", without returns: ring 8")


@pytest.mark.parametrize("name", ["dense128", "pandar64"])
def test_beam_tables_in_any_order_with_uneven_spacing(name: str) -> None:
    table = TABLES[name]
    x, y, z, ring = _spinning_scan(table, seed=5)
    shuffled = np.random.default_rng(5).permutation(table)
    recovered = recover_rings(x, y, z, np.deg2rad(shuffled))
    assert recovered.method == "beam_table" and recovered.num_rings == len(table)
    np.testing.assert_allclose(recovered.elevations, np.deg2rad(table))
    assert np.mean(recovered.ring == ring) >= 0.99


def test_beam_tables_with_near_duplicate_elevations() -> None:
    # pairs of beams 0.1 deg apart among beams 2 deg apart, lasers centimetres apart
    table = np.sort(np.concatenate([VLP16, [-0.9, 1.1, 3.1, 5.1]]))
    x, y, z, ring = _spinning_scan(table, seed=6, offsets="random", columns=1800)
    recovered = recover_rings(x, y, z, np.deg2rad(table))
    assert recovered.num_rings == 20
    assert np.mean(recovered.ring == ring) >= 0.99
    assert abs(recovered.beam_spacing_deg - 0.1) < 1e-6


def test_confidence_tells_how_many_returns_sit_on_wrong_rings() -> None:
    x, y, z, ring = _spinning_scan(VLP32C, seed=7, columns=1800)
    rng = np.random.default_rng(7)
    assert ring_confidence(x, y, z, ring) >= 0.99
    wrong = ring.copy()
    scrambled = rng.random(len(ring)) < 0.1
    wrong[scrambled] = rng.integers(0, 32, scrambled.sum())
    assert 0.85 <= ring_confidence(x, y, z, wrong) <= 0.93
    assert ring_confidence(x, y, z, 31 - ring) == 0.0  # ring 0 must be the lowest


def _directions(az: np.ndarray, el: np.ndarray, seed: int) -> tuple[np.ndarray, ...]:
    """Returns along directions (radians) off flat ground 1.8 m below or a wall at 25 m."""
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    t = 25.0 / np.maximum(np.cos(el), 1e-3)
    t = np.minimum(t, np.where(d[:, 2] < 0, -1.8 / np.minimum(d[:, 2], -1e-9), np.inf))
    p = (t + 0.02 * np.random.default_rng(seed).standard_normal(len(t)))[:, None] * d
    return p[:, 0], p[:, 1], p[:, 2]


def _livox_rosette(n: int = 100_000) -> tuple[np.ndarray, ...]:
    """A non-repetitive rosette over a 38.4 deg circular field of view (Livox Mid-40)."""
    t = np.linspace(0.0, 0.1, n)
    half = np.deg2rad(19.2)
    az = half * 0.5 * (np.cos(2 * np.pi * 1793.7 * t) + np.cos(2 * np.pi * 1301.3 * t))
    el = half * 0.5 * (np.sin(2 * np.pi * 1793.7 * t) - np.sin(2 * np.pi * 1301.3 * t))
    return _directions(az, el, 0)


def _mems_raster(n: int = 100_000) -> tuple[np.ndarray, ...]:
    """A MEMS raster: fast sinusoidal sweep over 120 deg, elevation ramping over 25 deg."""
    t = np.linspace(0.0, 0.1, n)
    return _directions(np.deg2rad(60) * np.sin(2 * np.pi * 1200 * t), np.deg2rad(250 * t - 12.5), 1)


def _random_directions(n: int = 100_000) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(2)
    return _directions(rng.uniform(-np.pi, np.pi, n), np.arcsin(rng.uniform(-1, 1, n)), 2)


@pytest.mark.parametrize("cloud", [_livox_rosette, _mems_raster, _random_directions])
def test_clouds_not_from_a_spinning_lidar_are_refused(cloud) -> None:
    x, y, z = cloud()
    with pytest.raises(NotSpinningLidarError, match="elevations are not banded") as error:
        recover_rings(x, y, z)
    assert "spinning LiDAR" in str(error.value) and "beam table" in str(error.value)
    # a beam table does not make such a cloud a spinning LiDAR's: its beams explain too little
    with pytest.raises(NotSpinningLidarError, match=r"the beam table's 16 beams explain \d+%"):
        recover_rings(x, y, z, np.deg2rad(VLP16))


@pytest.mark.parametrize(
    ("scan", "table", "beams"),
    [
        ("hesai_xt16.pcd", VLP32C, 32),  # another sensor's table, with more beams
        ("velodyne_vlp32.pcd", VLP16, 16),  # with fewer beams (the XT16's fan)
        ("hesai_xt16.pcd", [-10.0, 10.0], 2),  # a table of two beams
    ],
)
def test_a_beam_table_of_another_sensor_is_refused(scan: str, table, beams: int) -> None:
    x, y, z = _xyz(_pcd(scan))
    with pytest.raises(BeamTableMismatchError, match=rf"the nearest of the table's {beams} "):
        recover_rings(x, y, z, np.deg2rad(np.asarray(table, float)))


def test_a_cloud_too_small_to_tell_is_refused() -> None:
    x, y, z, _ = _spinning_scan(VLP16, seed=8, columns=1800)
    with pytest.raises(NotSpinningLidarError, match=r"800 usable returns.*too few"):
        recover_rings(x[:800], y[:800], z[:800])
    assert recover_rings(x[:0], y[:0], z[:0]).method == "empty"


def test_ld_simulation_names_the_sensor_whose_rings_cannot_be_recovered() -> None:
    x, y, z = (a.astype(np.float32) for a in _livox_rosette(20_000))
    scan = LidarScan(x, y, z, np.ones_like(x), None, None, 0)
    calibration = SensorCalibration(sensor="livox_front", kind="lidar", ego_from_sensor=np.eye(4))
    simulator = LdScanSimulator(LdSpec(pd_map="none"), calibration, None)
    with pytest.raises(NotSpinningLidarError, match=r"LiDAR 'livox_front': .*not banded"):
        simulator(scan, np.uint64(0))


def test_kitti_rings_are_the_same_in_any_point_order() -> None:
    points = np.fromfile(real_file("kitti/training/velodyne/000000.bin"), np.float32).reshape(-1, 4)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    in_order = recover_rings(x, y, z)
    assert in_order.method == "scan_order" and in_order.num_rings == 64
    shuffled = np.random.default_rng(9).permutation(len(x))
    anyhow = recover_rings(x[shuffled], y[shuffled], z[shuffled])
    assert anyhow.method == "elevation_clusters" and anyhow.num_rings == 64
    assert np.mean(anyhow.ring == in_order.ring[shuffled]) >= 0.99


@pytest.mark.parametrize("name", ["vlp32c", "pandar64", "dense128"])
def test_the_beams_of_one_scan_ring_the_next_scans(name: str) -> None:
    """The beams found in a log's first scan (RingModel) give a later scan of the same sensor,
    another scene and noise draw, its rings without searching again, with or without a table."""
    table = TABLES[name]
    x, y, z, _ = _spinning_scan(table, seed=3, sensor_seed=9)
    later_x, later_y, later_z, truth = _spinning_scan(table, seed=4, sensor_seed=9)
    for recovered in (recover_rings(x, y, z), recover_rings(x, y, z, np.deg2rad(table))):
        assert recovered.model is not None
        ring, confidence = recovered.model.rings(later_x, later_y, later_z)
        assert np.mean(ring == truth) >= 0.99 and confidence >= 0.98
        same, _ = recovered.model.rings(x, y, z)
        assert np.mean(same == recovered.ring) >= 0.999
