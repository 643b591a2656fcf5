"""Tables as columns: nested results flattened to one row a run, and written as Parquet.

Every table cnpc writes (``compare``, ``sweep``, ``batch``) goes beside its JSON and Markdown as a
``.parquet`` file (Apache Parquet, through pyarrow): one row a run, a column a figure, the nested keys
of the metrics and of the scenario joined by dots (``metrics.mse.x``, ``robot.mass``), for DuckDB,
pandas or polars.  A list of scalars stays one list column; a column whose rows disagree on a type
(a number in one, text in another) is written as text, so a table always writes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; lists kept whole, non-finite floats as None.

    Examples
    --------
    >>> flatten({"mse": {"x": 1e-3, "y": float("nan")}, "samples": 4}, "metrics.")
    {'metrics.mse.x': 0.001, 'metrics.mse.y': None, 'metrics.samples': 4}
    """
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, float) and not math.isfinite(value):
            out[name] = None
        else:
            out[name] = value
    return out


def _kind(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "text"
    if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return "numbers"
    return "other"


def table(rows: list[dict[str, Any]]) -> Any:
    """The rows (flat dicts, `flatten`) as one ``pyarrow.Table``, every key of any row a column."""
    import pyarrow as pa

    names: dict[str, None] = {}
    for row in rows:
        names.update(dict.fromkeys(row))
    columns = {}
    for name in names:
        values = [row.get(name) for row in rows]
        kinds = {_kind(v) for v in values} - {"none"}
        if len(kinds) > 1 or kinds & {"other"}:
            values = [None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values]
        elif kinds == {"number"} and any(isinstance(v, float) for v in values):  # once a column, not a row
            values = [None if v is None else float(v) for v in values]
        elif kinds == {"numbers"}:
            values = [None if v is None else [float(a) for a in v] for v in values]
        columns[name] = pa.array(values)
    return pa.table(columns) if columns else pa.table({"run": pa.array([], pa.int64())})


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """Write the flat ``rows`` to ``path`` as Parquet (see `table`)."""
    import pyarrow.parquet as pq

    pq.write_table(table(rows), path)
