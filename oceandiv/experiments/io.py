"""CSV files of the results directory: rows of dicts in, rows of dicts out (numbers parsed back)."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

__all__ = ["write_csv", "read_csv"]


def write_csv(rows: Iterable[Mapping], path: str | Path, fieldnames: Sequence[str] | None = None) -> Path:
    """Write ``rows`` to ``path`` (parents created). Columns: ``fieldnames``, else the union of the
    rows' keys in first-seen order. Raises ValueError on an empty table (a figure without numbers
    is a bug upstream)."""
    rows = list(rows)
    if not rows:
        raise ValueError(f"write_csv: no rows for {str(path)!r}")
    if fieldnames is None:
        fieldnames = list(dict.fromkeys(k for r in rows for k in r))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fieldnames))
        w.writeheader()
        w.writerows(rows)
    return path


def _parse(v: str):
    if v == "":
        return None
    try:
        i = int(v)
        return i
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def read_csv(path: str | Path) -> list[dict]:
    """The rows of a CSV as dicts; integers and floats are parsed, empty cells become None."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no CSV at {str(path)!r}")
    with path.open(newline="") as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]
