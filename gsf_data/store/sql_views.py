"""SQL views that open every component of a dataset by name with plain tools (DuckDB).

A derived dataset (an LD simulation, a visibility run) stores only what it changed; the rest
lives in its parents. `duckdb_views` writes, per component, a view over the files that hold it,
wherever in the parent chain they are, so `SELECT * FROM boxes` in DuckDB reads what gsf's
reader reads. Calibration is this dataset's rows over its parents' per (log_id, sensor), as
the reader merges them. Views are named after the component with "/" as "_" (`lidar_lidar_top`,
`camera_cam_front`); files of different format revisions are read by column name
(`union_by_name`), so a column added later is null where an older file lacks it.
"""

from __future__ import annotations

from pathlib import Path

from gsf_data.store import component as comp
from gsf_data.store.dataset import Dataset


def view_name(component: str) -> str:
    """The SQL view of a component: "lidar/lidar_top" -> "lidar_lidar_top"."""
    return component.replace("/", "_")


def component_files(ds: Dataset, component: str) -> list[Path]:
    """The absolute paths of the files that hold `component` for `ds` (its own or an
    ancestor's), in shard order: the manifest's resolved files (`Dataset.open` checked them
    against the parent chain), or for a manifest written before gsf recorded them, the
    owner's in the parent chain."""
    resolved = ds.manifest.resolved.get(component)
    if resolved is not None:
        return [(ds.root / path).resolve() for path in resolved]
    owner = ds.owner(component)
    return [(owner.root / record.path).resolve() for record in owner.manifest.components[component]]


def duckdb_views(ds: Dataset) -> str:
    """`CREATE OR REPLACE VIEW` statements, one per component of `ds`."""
    statements = [f"-- views of the gsf dataset {ds.root}, one per component"]
    for name in ds.components:
        if name == comp.CALIBRATION:
            statements.append(_calibration_view(ds))
            continue
        files = _file_list(component_files(ds, name))
        statements.append(
            f'CREATE OR REPLACE VIEW "{view_name(name)}" AS\n'
            f"    SELECT * FROM read_parquet({files}, union_by_name = true);"
        )
    return "\n".join(statements) + "\n"


def _calibration_view(ds: Dataset) -> str:
    """Each level's own calibration rows, the nearest level's row kept per (log_id, sensor)."""
    levels = []
    level: Dataset | None = ds
    depth = 0
    while level is not None:
        own = level.manifest.components.get(comp.CALIBRATION)
        if own:
            files = _file_list([(level.root / r.path).resolve() for r in own])
            levels.append(
                f"SELECT *, {depth} AS gsf_level FROM read_parquet({files}, union_by_name = true)"
            )
        level = level.parent
        depth += 1
    union = "\n        UNION ALL BY NAME ".join(levels)
    return (
        'CREATE OR REPLACE VIEW "calibration" AS\n'
        "    SELECT * EXCLUDE (gsf_level) FROM (\n"
        f"        {union}\n"
        "    ) QUALIFY row_number() OVER (PARTITION BY log_id, sensor ORDER BY gsf_level) = 1;"
    )


def _file_list(paths: list[Path]) -> str:
    quoted = ", ".join("'" + str(p).replace("'", "''") + "'" for p in paths)
    return f"[{quoted}]"
