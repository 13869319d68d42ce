from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gsf_data.store.boxes import Boxes
from gsf_model.encoders.voxelize import voxelize
from gsf_model.heads.afdet import AFDetConfig, AFDetHead, yaw_bins
from gsf_model.heads.centerpoint import CenterPointConfig, CenterPointHead
from gsf_model.heads.centre_head import CentreHead
from gsf_model.heads.occupancy import OccupancyHead, occupancy_grid
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

BEV = CartesianSpace((-20.0, -20.0, -2.0), (20.0, 20.0, 6.0), (0.5, 0.5, 8.0))
CLASSES = ("car", "truck", "pedestrian")


def _boxes(valid: list[bool] | None = None) -> Boxes:
    centres = np.array([[5.3, -2.1, 0.8], [-12.7, 8.45, 1.6], [0.2, 15.9, 0.9], [9.0, 9.0, 0.8]])
    dims = np.array([[4.5, 1.8, 1.6], [8.0, 2.5, 3.2], [0.6, 0.7, 1.8], [4.2, 1.7, 1.5]])
    yaw = np.array([0.3, -2.9, 3.1, -math.pi])
    return Boxes.create(
        np.array(["a", "b", "c", "d"], object),
        np.array(["car", "truck", "pedestrian", "car"], object),
        centres,
        dims,
        yaw,
        valid=None if valid is None else np.array(valid),
    )


def _head(kind: str, **config: float) -> CentreHead:
    if kind == "afdet":
        return AFDetHead(BEV, 4, CLASSES, AFDetConfig(**config))  # type: ignore[arg-type]
    return CenterPointHead(BEV, 4, CLASSES, CenterPointConfig(**config))  # type: ignore[arg-type]


def _perfect_outputs(head: CentreHead, targets: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Outputs a perfect network would give: the target heatmap and, where the targets say,
    the regression channels that decode to the boxes."""
    heat = torch.from_numpy(targets["heatmap"]).clamp(1e-4, 1 - 1e-4)
    _, nx, ny = BEV.shape
    regression = torch.zeros(head.regression_channels, nx * ny)
    if isinstance(head, CenterPointHead):
        for m in np.flatnonzero(targets["mask"]):
            regression[:, targets["index"][m]] = torch.from_numpy(targets["regression"][m])
    else:
        for n in np.flatnonzero(targets["offset_mask"]):
            regression[0:2, targets["offset_index"][n]] = torch.from_numpy(targets["offset"][n])
        for m in np.flatnonzero(targets["mask"]):
            z, length, width, height, *bins = targets["centre"][m]
            channels = [z, length, width, height]
            for b in range(2):
                inside, sin, cos = bins[3 * b : 3 * b + 3]
                channels += [-5.0 * inside, 5.0 * inside, sin, cos]
            regression[2:, targets["index"][m]] = torch.tensor(channels)
    return {
        "heatmap": torch.logit(heat)[None],
        "regression": regression.reshape(1, head.regression_channels, nx, ny),
        "pose": Pose.identity(1).matrix,
    }


HEAD_KINDS = pytest.mark.parametrize("kind", ["afdet", "centerpoint"])


@HEAD_KINDS
def test_encode_decode_round_trip(kind: str) -> None:
    head = _head(kind, score_threshold=0.5)
    boxes = _boxes()
    targets = head.make_targets().encode(boxes)
    assert targets["mask"].sum() == 4
    assert np.all(targets["heatmap"].max(axis=(1, 2)) == 1.0)
    det = head.decode(_perfect_outputs(head, targets))[0]
    assert len(det.label) == 4
    order = np.argsort(det.boxes[:, 0])
    want = np.argsort(boxes.x)
    assert [CLASSES[k] for k in det.label[order]] == list(boxes.category[want])
    np.testing.assert_allclose(
        det.boxes[order, :6], np.c_[boxes.centres, boxes.dims][want], atol=1e-5
    )
    dyaw = np.angle(np.exp(1j * (det.boxes[order, 6] - boxes.yaw[want])))
    np.testing.assert_allclose(dyaw, 0, atol=1e-5)
    assert np.all((det.boxes[:, 6] >= -math.pi) & (det.boxes[:, 6] < math.pi))


@HEAD_KINDS
def test_decode_applies_the_head_pose(kind: str) -> None:
    head = _head(kind, score_threshold=0.5)
    boxes = _boxes()
    outputs = _perfect_outputs(head, head.make_targets().encode(boxes))
    pose = Pose.from_xyz_yaw(torch.tensor([[10.0, 0.0, 0.0]]), torch.tensor([math.pi / 2]))
    outputs["pose"] = pose.matrix
    det = head.decode(outputs)[0]
    moved = pose.apply(torch.from_numpy(boxes.centres)[None])[0].numpy()
    got = det.boxes[np.argsort(det.boxes[:, 0])][:, :3]
    np.testing.assert_allclose(got, moved[np.argsort(moved[:, 0])], atol=1e-5)


@HEAD_KINDS
def test_invalid_boxes_give_no_loss(kind: str) -> None:
    head = _head(kind)
    targets = head.make_targets().encode(_boxes(valid=[True, False, True, True]))
    assert targets["mask"].sum() == 3
    assert targets["heatmap"][1].max() == 0 and targets["ignore"][1].any()
    batch = {k: torch.from_numpy(v)[None] for k, v in targets.items()}
    torch.manual_seed(0)
    features = Grid(torch.randn(1, 4, 1, 80, 80), BEV, Pose.identity(1))
    outputs = head(features)
    base = head.loss(outputs, batch)
    assert set(base) == {"heatmap", "offset", "z", "size", "yaw"}
    assert all(bool(torch.isfinite(v)) for v in base.values())
    # changing the logits only where the invalid truck lies leaves every loss unchanged
    poked = dict(outputs)
    poked["heatmap"] = outputs["heatmap"] + 5.0 * batch["ignore"].float()
    for k, v in head.loss(poked, batch).items():
        assert torch.allclose(v, base[k]), k


def test_afdet_heatmap_is_1_0_8_and_1_over_d_inside_the_box_and_0_outside() -> None:
    head = AFDetHead(BEV, 4, CLASSES)
    box = Boxes.create(
        np.array(["a"], object), np.array(["car"], object),
        np.array([[0.25, 0.25, 0.8]]), np.array([[3.9, 1.9, 1.5]]), np.array([0.0]),
    )  # fmt: skip
    plane = head.make_targets().encode(box)["heatmap"][0]
    i = j = 40  # the centre cell: (0.25 + 20) / 0.5
    assert plane[i, j] == 1.0
    assert plane[i + 1, j] == pytest.approx(0.8) and plane[i, j - 1] == pytest.approx(0.8)
    assert plane[i + 3, j] == pytest.approx(1 / 3) and plane[i + 2, j + 1] == pytest.approx(
        1 / math.sqrt(5)
    )
    # 3.9 m x 1.9 m: cell centres within 1.95 m along x and 0.95 m along y of the centre
    assert plane[i + 4, j] == 0 and plane[i - 3, j] > 0 and plane[i, j + 2] == 0
    assert (plane > 0).sum() == 7 * 3


def test_afdet_offsets_cover_the_neighbourhood_and_the_nearer_centre_wins() -> None:
    head = AFDetHead(BEV, 4, CLASSES, AFDetConfig(offset_radius=2))
    boxes = Boxes.create(
        np.array(["a", "b"], object), np.array(["car", "car"], object),
        np.array([[0.3, 0.3, 0.8], [2.3, 0.3, 0.8]]), np.array([[4.0, 2.0, 1.5]] * 2),
        np.array([0.0, 0.0]),
    )  # fmt: skip
    targets = head.make_targets().encode(boxes)
    cells = targets["offset_index"][targets["offset_mask"]]
    assert len(cells) == len(set(cells)) == 25 + 25 - 5  # squares 4 cells apart share a column
    _, _, ny = BEV.shape
    by_cell = dict(zip(cells.tolist(), targets["offset"][targets["offset_mask"]], strict=True))
    # centres at cells u = 40.6 and 44.6: cell 42 is in both squares and nearer the first
    np.testing.assert_allclose(by_cell[42 * ny + 40], [40.6 - 42, 0.6], atol=1e-5)
    np.testing.assert_allclose(by_cell[43 * ny + 40], [44.6 - 43, 0.6], atol=1e-5)


@pytest.mark.parametrize("yaw", [-math.pi, -2.0, -math.pi / 2, 0.0, 0.4, math.pi / 2, 3.0])
def test_afdet_yaw_bins_hold_every_angle_and_decode_it(yaw: float) -> None:
    inside1, sin1, cos1, inside2, sin2, cos2 = yaw_bins(yaw)
    assert inside1 or inside2
    for inside, sin, cos, centre in (
        (inside1, sin1, cos1, -math.pi / 2),
        (inside2, sin2, cos2, math.pi / 2),
    ):
        if inside:
            assert math.cos(math.atan2(sin, cos) + centre - yaw) == pytest.approx(1.0)


def test_occupancy_target_and_head() -> None:
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 2.0), (1.0, 1.0, 0.5))
    points = np.random.default_rng(0).uniform(-5, 5, (300, 3))
    occupied = occupancy_grid(points, space)
    want = np.zeros(space.shape, bool)
    for x, y, z in points:
        i, j, k = int(np.floor(x + 4)), int(np.floor(y + 4)), int(np.floor((z + 2) / 0.5))
        if 0 <= i < 8 and 0 <= j < 8 and 0 <= k < 8:
            want[k, i, j] = True
    np.testing.assert_array_equal(occupied, want)
    backbone_space = CartesianSpace((-8.0, -8.0, -2.0), (8.0, 8.0, 6.0), (0.5, 0.5, 8.0))
    head = OccupancyHead(space, backbone_space, in_channels=3)
    grid = Grid(torch.randn(2, 3, 1, 32, 32), backbone_space, Pose.identity(2))
    outputs = head(grid)
    assert outputs["logits"].shape == (2, 8, 8, 8)
    loss = head.loss(outputs, {"occupancy": torch.from_numpy(np.stack([occupied, occupied]))})
    assert torch.isfinite(loss["occupancy"])


def test_occupancy_target_cells_are_the_voxelizers() -> None:
    """A point within rounding of a cell face is occupied in the cell the LiDAR encoder's
    voxelizer puts it in (both use voxelize's float32 cell rule)."""
    space = CartesianSpace((-51.2, -51.2, -2.0), (51.2, 51.2, 6.0), (0.32, 0.32, 0.5))
    rng = np.random.default_rng(1)
    faces = np.array(space.range_min) + rng.integers(0, 40, (2000, 3)) * np.array(space.resolution)
    points = (faces + rng.choice([-1e-6, 0.0, 1e-6], (2000, 3))).astype(np.float32)
    voxels = voxelize(points, space, max_points_per_voxel=1, max_voxels=10_000)
    want = np.zeros(space.shape, bool)
    z, x, y = voxels.coordinates.T
    want[z, x, y] = True
    np.testing.assert_array_equal(occupancy_grid(points, space), want)
