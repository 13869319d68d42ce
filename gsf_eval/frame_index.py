"""The frames under evaluation and the lookup from (log_id, frame_id) keys to their position."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from gsf_data.store import arrow
from gsf_eval.errors import EvaluationError

# A composite integer key needs log_code * span + offset to fit in int64 with room to spare.
_MAX_COMPOSITE = 2**62


@dataclass(frozen=True, eq=False)
class FrameIndex:
    """F distinct frames: frame f is (logs[log_code[f]], frame_id[f]).

    logs: (L,) object array of log ids, in order of first appearance; log_code: (F,) int64
    index into logs; frame_id: (F,) int64. Build with `FrameIndex.of`.
    """

    logs: np.ndarray
    log_code: np.ndarray
    frame_id: np.ndarray

    def digest(self) -> str:
        """sha256 of the frame keys in order (equal for the same frames in the same order)."""
        h = hashlib.sha256()
        for log in self.logs:
            h.update(str(log).encode() + b"\0")
        h.update(self.log_code.astype("<i8").tobytes())
        h.update(self.frame_id.astype("<i8").tobytes())
        return h.hexdigest()

    @staticmethod
    def of(log_id: pa.ChunkedArray | pa.Array, frame_id: np.ndarray, where: str) -> FrameIndex:
        """Index of frames given as (F,) log ids and (F,) frame ids; raises on a repeated key."""
        encoded = pc.dictionary_encode(log_id)
        if isinstance(encoded, pa.ChunkedArray):
            encoded = encoded.combine_chunks()
        logs = np.asarray(encoded.dictionary.to_pylist(), dtype=object)
        codes = arrow.to_numpy(encoded.indices).astype(np.int64)
        frame_id = np.asarray(frame_id, dtype=np.int64)
        index = FrameIndex(logs=logs, log_code=codes, frame_id=frame_id)
        keys = index._composite(codes, frame_id)
        if keys is not None:
            repeated = len(np.unique(keys)) != len(keys)
        else:
            import pandas as pd  # only for keys too wide to pack (~0.2 s to import)

            repeated = bool(pd.MultiIndex.from_arrays([codes, frame_id]).duplicated().any())
        if repeated:
            raise EvaluationError(
                f"{where}: a (log_id, frame_id) appears more than once; expected unique frames"
            )
        return index

    def __len__(self) -> int:
        return len(self.frame_id)

    def take(self, frames: np.ndarray) -> FrameIndex:
        """The frames at (K,) positions `frames`, in that order (logs kept as they are)."""
        return FrameIndex(
            logs=self.logs, log_code=self.log_code[frames], frame_id=self.frame_id[frames]
        )

    def key(self, frame: int) -> tuple[str, int]:
        return str(self.logs[self.log_code[frame]]), int(self.frame_id[frame])

    def locate(self, log_id: pa.ChunkedArray | pa.Array, frame_id: np.ndarray) -> np.ndarray:
        """(N,) int64 position of each (log_id, frame_id) among these frames, -1 where absent."""
        frame_id = np.asarray(frame_id, dtype=np.int64)
        codes = pc.index_in(log_id, value_set=arrow.strings(self.logs))
        # index_in gives null for a log the frames do not have
        known = ~arrow.is_null(codes)
        codes = arrow.to_floats(codes)
        codes = np.where(known, codes, -1).astype(np.int64)
        result = np.full(len(frame_id), -1, dtype=np.int64)
        if len(self.frame_id) == 0:
            return result
        mine = self._composite(self.log_code, self.frame_id)
        theirs = self._composite(codes, frame_id, inside=known)
        if mine is not None and theirs is not None:
            order = np.argsort(mine, kind="stable")
            sorted_keys = mine[order]
            at = np.minimum(np.searchsorted(sorted_keys, theirs), len(sorted_keys) - 1)
            hit = (theirs >= 0) & (sorted_keys[at] == theirs)
            result[hit] = order[at[hit]]
            return result
        import pandas as pd  # only for keys too wide to pack (~0.2 s to import)

        table = pd.MultiIndex.from_arrays([self.log_code, self.frame_id])
        found = table.get_indexer(pd.MultiIndex.from_arrays([codes, frame_id]))
        return np.where(known, found, -1).astype(np.int64)

    def _composite(
        self, codes: np.ndarray, frame_id: np.ndarray, inside: np.ndarray | None = None
    ) -> np.ndarray | None:
        """code * span + (frame_id - lowest) as int64, or None where that could overflow.

        Keys outside this index's frame-id range map to -1 (never a valid composite).
        """
        if len(self.frame_id) == 0:
            return np.full(len(frame_id), -1, dtype=np.int64)
        low = int(self.frame_id.min())
        high = int(self.frame_id.max())
        span = high - low + 1
        if span * max(len(self.logs), 1) >= _MAX_COMPOSITE:
            return None
        # compare before subtracting, so a far-off query id cannot wrap around
        ok = (frame_id >= low) & (frame_id <= high) & (codes >= 0)
        if inside is not None:
            ok &= inside
        offset = np.where(ok, frame_id, low) - low
        return np.where(ok, codes * span + offset, -1)
