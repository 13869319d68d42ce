"""The tf tree of a log: static extrinsics from /tf_static, dynamic poses from /tf.

Each frame has one parent. A static edge holds one transform; a dynamic edge holds its
history, looked up at any instant by linear interpolation of the translation and slerp of the
rotation between the two bracketing samples (clamped to the first/last sample outside them).
Transforms are 4x4 float64 `parent_from_child` matrices, metres.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.messages import time_ns
from gsf_data.geometry.quaternion import matrix_to_quaternion, quaternion_to_matrix


def slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    """(4,) unit quaternion a `fraction` in [0, 1] of the shortest arc from q0 to q1."""
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0:  # q and -q are the same rotation; take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to rounding and avoids 0/0
        q = q0 + fraction * (q1 - q0)
        lerp: np.ndarray = q / np.linalg.norm(q)
        return lerp
    theta = np.arccos(dot)
    arc: np.ndarray = (
        np.sin((1 - fraction) * theta) * q0 + np.sin(fraction * theta) * q1
    ) / np.sin(theta)
    return arc


MIN_QUATERNION_NORM = 1e-6
# No frame of a vehicle's tf tree sits farther than this from its parent (Earth-centred
# coordinates are ~6.4e6 m): beyond it a translation is corrupt, and composing a chain of
# such overflows to inf (found by tests/test_fuzz_decoders.py).
MAX_TRANSLATION_M = 1e12


def pose_matrix(translation: Any, rotation: Any, what: str) -> np.ndarray:
    """(4, 4) matrix of a translation (x, y, z) and rotation quaternion (x, y, z, w) message.

    Raises ConversionError naming `what` (file, topic and frames) when a value is NaN or inf,
    a translation is beyond MAX_TRANSLATION_M or the quaternion is (nearly) zero (no rotation:
    tf2 rejects it too), so no pose is silently NaN, inf or skewed.
    """
    t = np.array([translation.x, translation.y, translation.z], dtype=np.float64)
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        norm = float(np.sqrt(q @ q)) if np.isfinite(q).all() else float("nan")
    # a quaternion this short is no rotation one can recover (tf2 rejects any whose squared
    # norm is 1% off 1; gsf normalises, but not what rounding has already eaten)
    if not np.isfinite(t).all() or not np.isfinite(norm) or norm < MIN_QUATERNION_NORM:
        raise ConversionError(
            f"{what}: translation {t.tolist()} and rotation (x y z w) {q.tolist()}; expected "
            "finite numbers and a rotation quaternion (norm near 1)"
        )
    if np.abs(t).max() > MAX_TRANSLATION_M:
        raise ConversionError(
            f"{what}: translation {t.tolist()} m; expected coordinates within "
            f"{MAX_TRANSLATION_M:g} m of the parent frame"
        )
    out = np.eye(4)
    out[:3, :3] = quaternion_to_matrix(q)  # normalised there, as ever
    out[:3, 3] = t
    return out


def transform_matrix(transform: Any, what: str = "transform") -> np.ndarray:
    """(4, 4) matrix of a geometry_msgs/Transform (translation + rotation quaternion);
    ConversionError naming `what` for NaN, inf or a zero quaternion (`pose_matrix`)."""
    return pose_matrix(transform.translation, transform.rotation, what)


@dataclass
class _Track:
    """The sampled history of one dynamic edge, kept sorted by time."""

    parent: str
    times: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)

    def add(self, t: int, pose: np.ndarray) -> None:
        i = bisect.bisect_right(self.times, t)
        self.times.insert(i, t)
        self.translations.insert(i, pose[:3, 3].copy())
        self.rotations.insert(i, matrix_to_quaternion(pose[:3, :3]))

    def at(self, t: int) -> tuple[np.ndarray, bool]:
        """(4, 4) pose at t and whether t lies outside the samples (clamped)."""
        i = bisect.bisect_left(self.times, t)
        out = np.eye(4)
        if (i < len(self.times) and self.times[i] == t) or i == 0 or i == len(self.times):
            j = min(max(i, 0), len(self.times) - 1)
            out[:3, :3] = quaternion_to_matrix(self.rotations[j])
            out[:3, 3] = self.translations[j]
            clamped = not (self.times[0] <= t <= self.times[-1])
            return out, clamped
        t0, t1 = self.times[i - 1], self.times[i]
        fraction = (t - t0) / (t1 - t0)
        out[:3, :3] = quaternion_to_matrix(
            slerp(self.rotations[i - 1], self.rotations[i], fraction)
        )
        out[:3, 3] = (1 - fraction) * self.translations[i - 1] + fraction * self.translations[i]
        return out, False


class TfTree:
    """Frames, their parents and the transforms between them, static and dynamic."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, _Track] = {}
        self.num_clamped = 0  # lookups outside a dynamic edge's samples, for the summary

    def add_message(self, message: Any, *, static: bool, where: str = "tf") -> None:
        """Add every transform of a tf2_msgs/TFMessage (from /tf_static when `static`).

        where: the file and topic, for the ConversionError of a transform with NaN, inf or a
        zero quaternion (none of the message's transforms is added then).
        """
        edges = []
        for t in message.transforms:
            parent = str(t.header.frame_id).lstrip("/")
            child = str(t.child_frame_id).lstrip("/")
            stamp = time_ns(t.header.stamp)
            what = f"{where}: transform {parent!r} -> {child!r} at {stamp} ns"
            edges.append((parent, child, transform_matrix(t.transform, what), stamp))
        for parent, child, matrix, stamp in edges:
            self.add(parent, child, matrix, stamp, static)

    def add(
        self, parent: str, child: str, parent_from_child: np.ndarray, t: int, static: bool
    ) -> None:
        """Add one edge sample; a static edge keeps its latest value."""
        if static:
            self.static[child] = (parent, np.asarray(parent_from_child, dtype=np.float64))
            return
        track = self.dynamic.get(child)
        if track is None or track.parent != parent:
            track = self.dynamic[child] = _Track(parent)
        track.add(int(t), parent_from_child)

    @property
    def frames(self) -> set[str]:
        """Every frame named as a parent or child."""
        names = set(self.static) | set(self.dynamic)
        names |= {p for p, _ in self.static.values()} | {t.parent for t in self.dynamic.values()}
        return names

    def parent(self, frame: str) -> str | None:
        if frame in self.static:
            return self.static[frame][0]
        if frame in self.dynamic:
            return self.dynamic[frame].parent
        return None

    def chain(self, frame: str) -> list[str]:
        """frame, its parent, ... up to the root (cycles are cut)."""
        out = [frame]
        while (p := self.parent(out[-1])) is not None and p not in out:
            out.append(p)
        return out

    def root(self, frame: str) -> str:
        return self.chain(frame)[-1]

    def is_static_path(self, target: str, source: str) -> bool:
        """Whether every edge between the two frames is static."""
        chain_t, chain_s = self.chain(target), self.chain(source)
        common = next((f for f in chain_s if f in chain_t), None)
        edges = (
            chain_s[: chain_s.index(common)] + chain_t[: chain_t.index(common)] if common else []
        )
        return common is not None and all(f in self.static for f in edges)

    def _up_to(self, frame: str, ancestor: str, t: int | None) -> np.ndarray:
        """(4, 4) ancestor_from_frame, through the edges between them only (those above the
        ancestor are neither needed nor evaluated)."""
        pose = np.eye(4)
        chain = self.chain(frame)
        for current, parent in itertools.pairwise(chain[: chain.index(ancestor) + 1]):
            if current in self.static:
                edge = self.static[current][1]
            else:
                if t is None:
                    raise LookupError(f"edge {parent} -> {current} is dynamic")
                edge, clamped = self.dynamic[current].at(t)
                self.num_clamped += int(clamped)
            pose = edge @ pose
        return pose

    def lookup(self, target: str, source: str, t: int | None = None) -> np.ndarray:
        """(4, 4) `target_from_source` at time t (ns); t None: static edges only.

        Raises LookupError naming both frames and the known frames when they are not connected.
        """
        if target == source:
            return np.eye(4)
        chain_target = self.chain(target)
        common = next((f for f in self.chain(source) if f in chain_target), None)
        if common is None:
            raise LookupError(
                f"no tf path between {target!r} and {source!r}; known frames: "
                f"{sorted(self.frames) or 'none'}"
            )
        target_from_common = np.linalg.inv(self._up_to(target, common, t))
        target_from_source: np.ndarray = target_from_common @ self._up_to(source, common, t)
        return target_from_source

    def has_dynamic_above(self, frame: str) -> bool:
        """Whether any edge between frame and its root is dynamic (a pose source)."""
        return any(f in self.dynamic for f in self.chain(frame)[:-1])
