"""Sweep results on disk: row logs, ``results.parquet``, loading and compaction."""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

_RESULTS = "results.parquet"
_ROWS = "rows"

# columns that hold wall-clock measurements (excluded when comparing two datasets)
TIMING_COLUMNS = ("wall_s", "worker", "controller_step_us_median", "controller_step_us_p99")


# --------------------------------------------------------------------------------------------
# Storage
# --------------------------------------------------------------------------------------------


class _RowLog:
    """Append-only log of the rows this process stores: ``rows/rows-<host>-<pid>-<ns>.jsonl``,
    one JSON object per line.

    Each row is written with one ``write`` and flushed before :meth:`write` returns, so it is
    in the operating system's hands as soon as its job is reported: a sweep killed at any
    moment (SIGKILL, Ctrl-C) loses no finished row.  A kill during the write itself leaves at
    most one unterminated last line, which readers skip (that job is run again on resume).
    Floats round-trip exactly (``repr``), NaN and infinities included.
    """

    def __init__(self, out: Path) -> None:
        self.dir = out / _ROWS
        self.path = self.dir / f"rows-{socket.gethostname()}-{os.getpid()}-{time.time_ns()}.jsonl"
        self._fh: Any = None

    def write(self, row: dict[str, Any]) -> None:
        line = json.dumps(row, separators=(",", ":"), allow_nan=True) + "\n"
        if self._fh is None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._fh.write(line)
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _logged_rows(path: Path) -> list[dict[str, Any]]:
    """The complete lines of one row log (an unterminated last line is skipped)."""
    rows = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if not line.endswith("\n"):
                break  # cut by a kill during the write: that row was never stored
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def _table(rows: list[dict[str, Any]]) -> Any:
    """A pyarrow Table of ``rows`` with the union of their columns (first-seen order)."""
    import pyarrow as pa

    names = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({k: pa.array([r.get(k) for r in rows]) for k in names})


def _concat(tables: list[Any]) -> Any:
    import pyarrow as pa

    if not tables:
        return pa.table({"key": pa.array([], pa.string())})
    return pa.concat_tables(tables, promote_options="permissive")


def _stored_files(out: Path) -> tuple[list[Path], list[Path]]:
    """Row logs and single-row Parquet files (written before the logs) not yet compacted."""
    rows_dir = out / _ROWS
    if not rows_dir.is_dir():
        return [], []
    return sorted(rows_dir.glob("rows-*.jsonl")), sorted(rows_dir.glob("job-*.parquet"))


def _load(out: Path) -> tuple[Any, list[Path]]:
    import pyarrow.parquet as pq

    tables = []
    if (out / _RESULTS).exists():
        tables.append(pq.read_table(out / _RESULTS))
    logs, singles = _stored_files(out)
    tables += [pq.read_table(p) for p in singles]
    logged = [r for p in logs for r in _logged_rows(p)]
    if logged:
        tables.append(_table(logged))
    table = _concat(tables)
    keys = table.column("key").to_pylist()
    seen: set[str] = set()
    keep = []
    for i, k in enumerate(keys):
        if k not in seen:
            seen.add(k)
            keep.append(i)
    return (table.take(keep) if len(keep) != len(keys) else table), logs + singles


def require_pyarrow() -> None:
    """Raise :class:`~tlfm_rs.errors.OptionalDependencyError` unless pyarrow (the ``sweep``
    extra, the sweep's row store) is installed."""
    import importlib.util

    if importlib.util.find_spec("pyarrow") is None:
        from tlfm_rs.errors import OptionalDependencyError

        raise OptionalDependencyError(
            "sweeps store their rows with pyarrow: pip install 'tlfm-rs[sweep]'")


def load_results(out_dir: str | os.PathLike[str]) -> Any:
    """All rows of a sweep directory (compacted and not yet compacted) as a pyarrow Table,
    one row per key (the first one found)."""
    require_pyarrow()
    return _load(Path(out_dir))[0]


def stored_keys(out_dir: str | os.PathLike[str]) -> list[str]:
    """Keys of the rows stored in a sweep directory so far (e.g. while a sweep runs)."""
    return load_results(out_dir).column("key").to_pylist()


def _compact(out: Path, order: Sequence[str]) -> Any:
    """Merge every row into ``results.parquet`` (grid order first), drop the merged row logs."""
    import pyarrow.parquet as pq

    table, merged = _load(out)
    keys = table.column("key").to_pylist()
    rank = {k: i for i, k in enumerate(order)}
    idx = sorted(range(len(keys)), key=lambda i: (rank.get(keys[i], len(rank)), keys[i]))
    table = table.take(idx)
    tmp = out / f".{_RESULTS}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, out / _RESULTS)
    for p in merged:  # only what was read: a log another process is writing stays
        p.unlink(missing_ok=True)
    return table


def _present(table: Any, names: Iterable[str]) -> list[str]:
    return [n for n in names if n in table.column_names]


def _drop_keys(out: Path, keys: set[str]) -> None:
    import pyarrow.parquet as pq

    path = out / _RESULTS
    if not path.exists():
        return
    table = pq.read_table(path)
    keep = [i for i, k in enumerate(table.column("key").to_pylist()) if k not in keys]
    tmp = out / f".{_RESULTS}.tmp"
    pq.write_table(table.take(keep), tmp)
    os.replace(tmp, path)
