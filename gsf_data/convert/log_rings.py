"""How the scans of one log (a folder of .pcd / .bin files, one sensor) get their rings.

Rings are numbered from 0 at the lowest beam, and must mean the same beam in every scan of a
log, so they are learnt once per log, on the first scan that can tell (`LogRings.learn`, in a
pass over the files before any frame is written: a partial or empty first scan does not
decide the log), from the first source that applies:

- a laser field (ring, channel, laser_id, beam): the factory beam table's laser ids where the
  sensor file gives one (each laser's far returns checked against its table elevation), else
  the lasers ranked by their measured elevations (`lidar.laser_order`);
- an organised cloud's rows (HEIGHT > 1), where they are beams: at most MAX_BEAMS rows,
  explaining their returns as rings once ranked by elevation (`ring_recovery.ring_confidence`
  at least MIN_ROW_CONFIDENCE). Rows in elevation order are then each their ring in every
  scan (a row without returns keeps its number, its elevation interpolated); rows in another
  order (firing order) are ranked by elevation, as lasers are; rows that are not beams (a
  cloud of one column, a transposed one) are said so, and the rings are recovered from the
  points instead;
- the points (`lidar.ring_recovery`), through the beam table where one is given (refused
  where it does not fit the scan); the beams found (`lidar.ring_model`) then give the later
  scans their rings. A later scan the model explains poorly (confidence under
  RECHECK_CONFIDENCE, or far returns on under RECHECK_COVERAGE of the rings the first scan
  lit) is recovered on its own: beams that are not the log's (another sensor's scan in the
  folder) are an error naming both files.

A log whose scans show no beams (LEARN_TRIES scans with enough returns, all refused: a
solid-state or MEMS sensor) keeps no rings, and says why.
"""

from __future__ import annotations

import numpy as np

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.scan_file import ScanPoints
from gsf_data.convert.sensor_file import SensorFile
from gsf_data.geometry.spherical import elevation
from gsf_data.lidar.laser_order import LaserOrder
from gsf_data.lidar.ring_model import RingModel, nearest_sorted
from gsf_data.lidar.ring_recovery import (
    TABLE_FIT_DEG,
    BeamTableMismatchError,
    NotSpinningLidarError,
    TooFewReturnsError,
    recover_rings,
    ring_confidence,
)

MAX_BEAMS = 256  # more rows than a spinning LiDAR has beams: the rows are not beams
MIN_ROW_CONFIDENCE = 0.9
LEARN_TRIES = 3
RECHECK_CONFIDENCE = 0.9
RECHECK_COVERAGE = 0.7
SAME_BEAM_DEG = 0.3  # a beam recovered again this near one of the log's is that beam
FAR_RANGE_M = 10.0  # returns whose elevation shows their beam (lasers' offsets aside)
LASER_CHECK_DEG = 1.0  # a laser this far from its table elevation: the table is not its own
MIN_LIT_POINTS = 20  # far returns a ring needs to count as lit
ONE_SENSOR = "expected one sensor's scans in a folder (convert each sensor's scans on their own)"


class LogRings:
    """One log's rings: `learn` on its scans in order until it returns True, then `rings`
    for every scan, then `note` for the conversion's report."""

    def __init__(self, sensor: SensorFile) -> None:
        self.sensor = sensor
        self.table: np.ndarray | None = (
            None if sensor.beam_table is None else sensor.beam_table.sorted_elevations
        )
        self.order: LaserOrder | None = None  # a laser field's, or the rows'
        self.rows_are_beams: bool | None = None  # decided on the first organised scan
        self.rows_note: str | None = None
        self.model: RingModel | None = None
        self.learnt: tuple[str, np.ndarray] | None = None  # the learning scan and its rings
        self.lit = 0  # rings with far returns in the learning scan
        self.not_spinning: str | None = None
        self.tries = 0
        self.method: str | None = None
        self.confidences: list[float] = []
        self.missing: tuple[int, ...] = ()
        self.unringed = 0  # later scans that could not tell their rings

    # --- learning, once per log ---

    def learn(self, points: ScanPoints, where: str) -> bool:
        """Learn the log's rings from one scan (in file order); True once they are known or
        known not to exist, False to go on with the next scan."""
        if len(points.xyz) == 0:
            return False
        if points.laser is not None:
            self._learn_lasers(points, where)
            return True
        if points.row is not None and self.rows_are_beams is None:
            self._learn_rows(points, where)
            if self.rows_are_beams:
                return True
        x, y, z = points.xyz.T
        try:
            recovered = recover_rings(x, y, z, self.table)
        except TooFewReturnsError as e:
            self.not_spinning = str(e)  # unless a later scan tells
            return False
        except NotSpinningLidarError as e:
            if self.sensor.beam_table is not None:  # the table says it spins: it does not fit
                raise ConversionError(f"{where}: with {self._table_name()}: {e}") from None
            self.not_spinning, self.tries = str(e), self.tries + 1
            return self.tries >= LEARN_TRIES
        except BeamTableMismatchError as e:
            raise ConversionError(
                f"{where}: {self._table_name()} does not fit the scan: {e.detail}; expected "
                f"every beam within {TABLE_FIT_DEG} deg of one (is it this sensor's table?)"
            ) from None
        self.not_spinning = None
        if self.table is None:
            self.table = recovered.elevations
        self.model, self.method = recovered.model, recovered.method
        self.learnt = (where, recovered.ring)
        self.lit = _lit_rings(points, recovered.ring)
        self.missing = recovered.missing_rings
        self.confidences.append(recovered.confidence)
        return True

    def _learn_lasers(self, points: ScanPoints, where: str) -> None:
        x, y, z = points.xyz.T
        assert points.laser is not None
        table = self.sensor.beam_table
        if table is None:
            self.order = LaserOrder.learn(x, y, z, points.laser)
        else:
            self.order = LaserOrder.from_table(table.ring_of_laser(), table.sorted_elevations)
            ring = self.order.rings(points.laser, where, self._table_name())
            self._check_against_table(points, ring, where)
        self.table = self.order.elevations

    def _learn_rows(self, points: ScanPoints, where: str) -> None:
        """Decide whether the organised cloud's rows are its beams (see the module)."""
        assert points.row is not None
        height = points.height
        if height > MAX_BEAMS:
            self._rows_not_beams(f"more than {MAX_BEAMS}", height)
            return
        x, y, z = points.xyz.T
        rows, medians = _row_elevations(points)
        rank = np.empty(len(rows), np.int64)
        rank[np.argsort(medians, kind="stable")] = np.arange(len(rows))
        labels = rank[np.searchsorted(rows, points.row)]
        confidence = ring_confidence(x, y, z, labels) if len(rows) > 1 else 0.0
        if len(rows) < 2 or confidence < MIN_ROW_CONFIDENCE:
            self._rows_not_beams(f"as rings they explain {confidence:.0%} of the returns", height)
            return
        self.rows_are_beams, self.method = True, "rows"
        ascending = bool(np.all(np.diff(rank) > 0))
        if not ascending and not bool(np.all(np.diff(rank) < 0)):
            # rows in firing order, as lasers are numbered: ranked by elevation like a laser
            # field (a row without returns in this scan cannot be placed)
            self.rows_note = "rows renumbered by elevation"
            self.order = LaserOrder(
                {int(r): int(g) for r, g in zip(rows, rank, strict=True)},
                np.sort(medians),
                "rows",
            )
        else:
            # every row of the cloud is a ring, those without returns too (elevation
            # interpolated between its neighbours')
            every_row = np.arange(height)
            ring_of_row = every_row if ascending else height - 1 - every_row
            self.order = LaserOrder(
                {int(r): int(g) for r, g in zip(every_row, ring_of_row, strict=True)},
                np.sort(np.interp(every_row, rows, medians)),
                "rows",
            )
            self.missing = tuple(int(ring_of_row[r]) for r in np.setdiff1d(every_row, rows))
        table = self.sensor.beam_table
        if table is not None:
            if len(table.elevation_deg) != height:
                raise ConversionError(
                    f"{where}: {self._table_name()} has {len(table.elevation_deg)} beams but the "
                    f"organised cloud has {height} rows; expected one beam a row"
                )
            self.order = LaserOrder(
                self.order.ring_of_laser, np.asarray(table.sorted_elevations), "rows"
            )
            self._check_against_table(points, self.order.rings(points.row, where), where)
        self.table = self.order.elevations

    def _rows_not_beams(self, why: str, height: int) -> None:
        self.rows_are_beams = False
        self.rows_note = f"the organised cloud's {height} rows are not beams ({why})"

    def _check_against_table(self, points: ScanPoints, ring: np.ndarray, where: str) -> None:
        """ConversionError unless each ring's far returns lie within LASER_CHECK_DEG of its
        table elevation."""
        assert self.order is not None
        x, y, z = points.xyz.T
        far = np.hypot(x, y) > FAR_RANGE_M
        elev = np.rad2deg(elevation(x[far], y[far], z[far]))
        for r in np.unique(ring[far]):
            mine = elev[ring[far] == r]
            if len(mine) < MIN_LIT_POINTS:
                continue
            measured, expected = float(np.median(mine)), float(np.rad2deg(self.order.elevations[r]))
            if abs(measured - expected) > LASER_CHECK_DEG:
                raise ConversionError(
                    f"{where}: {self._table_name()}: ring {int(r)}'s far returns lie at "
                    f"{measured:.2f} deg elevation; the table gives {expected:.2f} deg: expected "
                    f"within {LASER_CHECK_DEG} deg (is it this sensor's table, are its laser ids "
                    "the scan's?)"
                )

    def _table_name(self) -> str:
        return f"the beam table of {self.sensor.source or 'the sensor file'}"

    # --- every scan ---

    def rings(self, points: ScanPoints, where: str) -> np.ndarray | None:
        """(N,) int16 rings of one scan, or None where the log keeps no rings."""
        if self.learnt is not None and self.learnt[0] == where:
            return self.learnt[1]
        if points.laser is not None:
            if self.order is None:
                self.learn(points, where)
            assert self.order is not None
            table = self._table_name() if self.sensor.beam_table is not None else None
            return self.order.rings(points.laser, where, table)
        if self.rows_are_beams and points.row is not None:
            assert self.order is not None
            return self.order.rings(points.row, where)
        if self.learnt is None:
            return None
        if len(points.xyz) == 0:
            return np.zeros(0, np.int16)
        x, y, z = points.xyz.T
        if self.model is None:  # learnt from the scan order, which each scan has its own of
            return self._recover_alone(points, where)
        ring, confidence = self.model.rings(x, y, z)
        if (
            confidence < RECHECK_CONFIDENCE
            or _lit_rings(points, ring) < RECHECK_COVERAGE * self.lit
        ):
            ring, confidence = self._recheck(points, ring, confidence, where)
        self.confidences.append(confidence)
        return ring

    def _recover_alone(self, points: ScanPoints, where: str) -> np.ndarray | None:
        """A scan's rings recovered through the log's beams as a table; None (counted) for
        a scan that cannot tell."""
        x, y, z = points.xyz.T
        try:
            recovered = recover_rings(x, y, z, self.table)
        except NotSpinningLidarError:
            self.unringed += 1
            return None
        except BeamTableMismatchError as e:
            raise ConversionError(
                f"{where}: its beams are not those this log's rings were learnt from "
                f"({self.learnt_from()}): {e.detail}; {ONE_SENSOR}"
            ) from None
        self.confidences.append(recovered.confidence)
        return recovered.ring

    def learnt_from(self) -> str:
        return self.learnt[0] if self.learnt is not None else "its first scan"

    def _recheck(
        self, points: ScanPoints, ring: np.ndarray, confidence: float, where: str
    ) -> tuple[np.ndarray, float]:
        """A scan the log's beams explain poorly, recovered on its own: its rings in the
        log's numbering where its beams are the log's, else ConversionError."""
        assert self.model is not None and self.learnt is not None
        x, y, z = points.xyz.T
        try:
            alone = recover_rings(x, y, z)
        except NotSpinningLidarError:
            return ring, confidence  # cannot tell: the log's beams, with their confidence
        ours = self.model.elevations
        to_ours = nearest_sorted(ours, alone.elevations)
        off = np.rad2deg(np.abs(alone.elevations - ours[to_ours]))
        spacing = np.rad2deg(np.diff(ours).min()) if len(ours) > 1 else np.inf
        if len(alone.elevations) > len(ours) or off.max() > min(SAME_BEAM_DEG, spacing / 4):
            raise ConversionError(
                f"{where}: its {alone.num_rings} beams are not the {len(ours)} this log's "
                f"rings were learnt from ({self.learnt[0]}): one lies {off.max():.2f} deg from "
                f"the nearest; {ONE_SENSOR}"
            )
        return to_ours[alone.ring].astype(np.int16), alone.confidence

    def note(self) -> str:
        """How the rings were found, for the conversion's report."""
        if self.order is not None and self.method == "rows":
            line = f"{len(self.order.elevations)} rings from the rows of the organised cloud"
            if self.rows_note:
                line += f", {self.rows_note}"
        elif self.order is not None:
            field = "the beam table's laser ids" if self.order.source == "table" else "elevation"
            line = f"{len(self.order.elevations)} rings from the laser numbers" + (
                f", renumbered by {field}" if self.order.renumbered else ""
            )
        elif self.not_spinning is not None:
            line = f"no rings: {self.not_spinning}"
        elif self.learnt is None:
            line = "no rings (no points)"
        else:
            line = (
                f"{len(self.table) if self.table is not None else 0} rings recovered "
                f"({self.method}; lowest confidence {min(self.confidences):.3f} over "
                f"{len(self.confidences)} scans)"
            )
        if self.missing:
            line += (
                f"; without returns in the scan they were learnt on: ring "
                f"{', '.join(map(str, self.missing))}"
            )
        if self.unringed:
            line += f"; {self.unringed} scans too sparse to tell their rings kept none"
        if self.rows_note and not self.rows_are_beams:
            line = f"{line} ({self.rows_note})"
        return line


def _lit_rings(points: ScanPoints, ring: np.ndarray) -> int:
    """Rings with at least MIN_LIT_POINTS far returns in a scan."""
    far = np.hypot(points.xyz[:, 0], points.xyz[:, 1]) > FAR_RANGE_M
    return (
        int(np.sum(np.bincount(ring[far].astype(np.int64)) >= MIN_LIT_POINTS)) if far.any() else 0
    )


def _row_elevations(points: ScanPoints) -> tuple[np.ndarray, np.ndarray]:
    """(rows with returns, ascending; each one's median elevation, radians, of its far
    returns, or of all of them where it has none far) of an organised scan."""
    assert points.row is not None
    x, y, z = points.xyz.T
    elev = elevation(x, y, z)
    far = np.hypot(x, y) > FAR_RANGE_M
    rows = np.unique(points.row)
    medians = []
    for r in rows:
        mine = points.row == r
        chosen = mine & far if (mine & far).any() else mine
        medians.append(float(np.median(elev[chosen])))
    return rows, np.asarray(medians)
