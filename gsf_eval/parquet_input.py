"""Reading a user's Parquet file (predictions, bare ground truth) with its page checksums
verified by pyarrow, damage reported as one EvaluationError naming the file.

`pq.ParquetFile`, not `pq.read_table`: the latter loads pyarrow.dataset and with it pandas,
~0.2 s of every `gsf-eval report`. These files are small beside a dataset's LiDAR shards,
so pyarrow's own CRC check costs little here (the store verifies its shards itself,
`gsf_data.store.page_checksums`).
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from gsf_eval.errors import EvaluationError


def read_parquet(path: Path, expected: str | None = None) -> pa.Table:
    """The whole file at `path` as a table.

    expected: what the file should be, added to the error (e.g. "a boxes Parquet file").
    """
    try:
        with pq.ParquetFile(path, page_checksum_verification=True) as parquet:
            return parquet.read()
    except (pa.ArrowException, OSError) as e:
        hint = "" if expected is None else f"; expected {expected}"
        raise EvaluationError(f"{path}: cannot read Parquet ({e}){hint}") from None
