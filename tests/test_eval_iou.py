"""BEV IoU of rotated boxes: exact cases, hypothesis properties, agreement with shapely."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from gsf_eval.iou import bev_iou_matrix, bev_iou_pairwise

coordinate = st.floats(-60.0, 60.0, allow_nan=False)
size = st.floats(0.1, 12.0, allow_nan=False)
angle = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False)
box = st.tuples(coordinate, coordinate, size, size, angle)
# pairs near each other, so most of them overlap and clipping is exercised
offset = st.floats(-4.0, 4.0, allow_nan=False)


@st.composite
def near_pair(draw: st.DrawFn) -> tuple[tuple[float, ...], tuple[float, ...]]:
    a = draw(box)
    b = (a[0] + draw(offset), a[1] + draw(offset), draw(size), draw(size), draw(angle))
    return a, b


def iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return float(bev_iou_pairwise(np.array([a]), np.array([b]))[0])


def shapely_polygon(b: tuple[float, ...]) -> shapely.Polygon:
    x, y, length, width, yaw = b
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(length / 2, width / 2), (-length / 2, width / 2)]
    corners += [(-length / 2, -width / 2), (length / 2, -width / 2)]
    return shapely.Polygon([(x + c * u - s * v, y + s * u + c * v) for u, v in corners])


def shapely_iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    pa_, pb = shapely_polygon(a), shapely_polygon(b)
    inter = pa_.intersection(pb).area
    return inter / (pa_.area + pb.area - inter)


def test_exact_cases() -> None:
    unit = (0.0, 0.0, 2.0, 2.0, 0.0)
    assert iou(unit, unit) == pytest.approx(1.0, abs=1e-12)
    # half overlap along x: 2 / (4 + 4 - 2)
    assert iou(unit, (1.0, 0.0, 2.0, 2.0, 0.0)) == pytest.approx(2 / 6, abs=1e-12)
    # touching edges and far apart: nothing shared
    assert iou(unit, (2.0, 0.0, 2.0, 2.0, 0.0)) == pytest.approx(0.0, abs=1e-12)
    assert iou(unit, (50.0, 0.0, 2.0, 2.0, 0.0)) == 0.0
    # a square turned by 90 degrees is the same square
    assert iou(unit, (0.0, 0.0, 2.0, 2.0, math.pi / 2)) == pytest.approx(1.0, abs=1e-12)
    # a box and itself turned by 180 degrees: same footprint
    car = (12.0, -3.0, 4.5, 1.9, 0.7)
    assert iou(car, (12.0, -3.0, 4.5, 1.9, 0.7 - math.pi)) == pytest.approx(1.0, abs=1e-12)
    # contained: area ratio
    assert iou(unit, (0.0, 0.0, 1.0, 1.0, 0.3)) == pytest.approx(1 / 4, abs=1e-12)
    # a 4x2 car crossed by the same car at 90 degrees: a 2x2 square in common, 4 / (8 + 8 - 4)
    assert iou((0, 0, 4, 2, 0), (0, 0, 4, 2, math.pi / 2)) == pytest.approx(4 / 12, abs=1e-12)
    # a square turned by 45 degrees inside a larger square's centre: an octagon
    diamond = (0.0, 0.0, 2.0, 2.0, math.pi / 4)
    expected = shapely_iou(unit, diamond)
    assert iou(unit, diamond) == pytest.approx(expected, abs=1e-12)
    assert 0.7 < expected < 0.75


def test_zero_area_boxes_have_no_overlap() -> None:
    assert iou((0, 0, 0, 2, 0), (0, 0, 0, 2, 0)) == 0.0
    assert iou((0, 0, 4, 2, 0), (0, 0, 4, 0, 0)) == 0.0


def test_matrix_matches_pairwise_and_shapes() -> None:
    rng = np.random.default_rng(3)
    a = np.c_[rng.normal(0, 3, (7, 2)), rng.uniform(1, 5, (7, 2)), rng.uniform(-3, 3, 7)]
    b = np.c_[rng.normal(0, 3, (5, 2)), rng.uniform(1, 5, (5, 2)), rng.uniform(-3, 3, 5)]
    matrix = bev_iou_matrix(a, b)
    assert matrix.shape == (7, 5)
    for i in range(7):
        np.testing.assert_allclose(matrix[i], bev_iou_pairwise(np.repeat(a[i : i + 1], 5, 0), b))
    assert bev_iou_matrix(a[:0], b).shape == (0, 5)
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        bev_iou_matrix(a[:, :4], b)
    with pytest.raises(ValueError, match="finite"):
        bev_iou_matrix(np.array([[np.nan, 0, 1, 1, 0]]), b)


@settings(max_examples=300, deadline=None)
@given(near_pair())
def test_symmetric_and_bounded(pair: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
    a, b = pair
    forward, backward = iou(a, b), iou(b, a)
    assert 0.0 <= forward <= 1.0
    assert forward == pytest.approx(backward, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(box)
def test_self_iou_is_one(a: tuple[float, ...]) -> None:
    assert iou(a, a) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(near_pair(), angle, coordinate, coordinate)
def test_invariant_under_a_common_rigid_motion(
    pair: tuple[tuple[float, ...], tuple[float, ...]], turn: float, tx: float, ty: float
) -> None:
    c, s = math.cos(turn), math.sin(turn)

    def moved(b: tuple[float, ...]) -> tuple[float, ...]:
        x, y, length, width, yaw = b
        return (c * x - s * y + tx, s * x + c * y + ty, length, width, yaw + turn)

    a, b = pair
    assert iou(moved(a), moved(b)) == pytest.approx(iou(a, b), abs=1e-9)


@settings(max_examples=400, deadline=None)
@given(near_pair())
def test_agrees_with_shapely(pair: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
    a, b = pair
    assert iou(a, b) == pytest.approx(shapely_iou(a, b), abs=1e-6)


def test_agrees_with_shapely_on_many_random_boxes() -> None:
    rng = np.random.default_rng(11)
    n = 3000
    a = np.c_[rng.normal(0, 2, (n, 2)), rng.uniform(0.3, 6, (n, 2)), rng.uniform(-7, 7, n)]
    b = np.c_[rng.normal(0, 2, (n, 2)), rng.uniform(0.3, 6, (n, 2)), rng.uniform(-7, 7, n)]
    ours = bev_iou_pairwise(a, b)
    reference = np.array([shapely_iou(tuple(a[i]), tuple(b[i])) for i in range(n)])
    assert (reference > 0).mean() > 0.3  # the comparison covers many real overlaps
    np.testing.assert_allclose(ours, reference, atol=1e-6, rtol=0)
