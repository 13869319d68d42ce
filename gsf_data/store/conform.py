"""Bringing a table to a component's schema, or saying exactly which column is wrong."""

from __future__ import annotations

import pyarrow as pa

from gsf_data.errors import DatasetError
from gsf_data.store import component as comp
from gsf_data.store.lidar_points import drop_invalid_points
from gsf_data.store.schema import ADDED_COLUMNS, component_schema


def conform_component(name: str, table: pa.Table, where: str) -> pa.Table:
    """`table` conformed to component `name`'s schema (`conform_table`) and, for a LiDAR
    component, with its NaN/inf points dropped and counted (`lidar_points`).

    The one step every table a shard is written from passes (`write_shard`, `ShardStream`),
    so the format's promises hold whoever built the table. `where` names it in errors.
    """
    table = conform_table(table, component_schema(name), where)
    if comp.sensor_kind(name) == "lidar":
        table = drop_invalid_points(table, where)
    return table


def conform_table(table: pa.Table, schema: pa.Schema, where: str) -> pa.Table:
    """Return `table` with exactly `schema`'s columns, order, types and nullability.

    Columns whose type differs are cast when the cast is lossless in pyarrow's sense (e.g.
    int32 -> int64, list<double> of 16 -> fixed_size_list<double>[16]). `where` names the
    component (or file) in errors. Raises DatasetError on a missing, extra, uncastable or
    null-holding non-nullable column; a missing column of schema.ADDED_COLUMNS is all null.
    """
    if not isinstance(table, pa.Table):
        raise DatasetError(f"{where}: expected a pyarrow.Table, got {type(table).__name__}")
    extra = [name for name in table.column_names if schema.get_field_index(name) < 0]
    if extra:
        raise DatasetError(f"{where}: unexpected columns {extra}; expected only {schema.names}")
    if len(set(table.column_names)) != len(table.column_names):
        raise DatasetError(f"{where}: duplicate column names in {table.column_names}")
    columns = []
    for expected in schema:
        if expected.name not in table.column_names and expected.name in ADDED_COLUMNS:
            columns.append(pa.nulls(table.num_rows, expected.type))
            continue
        if expected.name not in table.column_names:
            raise DatasetError(
                f"{where}: missing column {expected.name!r} (expected type {expected.type})"
            )
        column = table.column(expected.name)
        if column.type != expected.type:
            try:
                column = column.cast(expected.type, safe=True)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError) as e:
                raise DatasetError(
                    f"{where}: column {expected.name!r} has type {table.column(expected.name).type}"
                    f" that cannot be cast to the expected {expected.type} ({e})"
                ) from None
        if not expected.nullable and column.null_count:
            raise DatasetError(
                f"{where}: column {expected.name!r} has {column.null_count} nulls; expected none"
            )
        columns.append(column)
    return pa.Table.from_arrays(columns, schema=schema)


def check_schema(actual: pa.Schema, expected: pa.Schema, where: str) -> None:
    """Raise DatasetError unless a stored file's schema is exactly the component schema (a file
    written before a column in schema.ADDED_COLUMNS existed may lack that column)."""
    kept = [f for f in expected if f.name in actual.names or f.name not in ADDED_COLUMNS]
    if actual.names != [f.name for f in kept]:
        raise DatasetError(f"{where}: columns are {actual.names}; expected {expected.names}")
    for got, want in zip(actual, kept, strict=True):
        if got.type != want.type:
            raise DatasetError(
                f"{where}: column {want.name!r} has type {got.type}; expected {want.type}"
            )
        if got.nullable and not want.nullable:
            raise DatasetError(f"{where}: column {want.name!r} is nullable; expected non-nullable")
