"""Run data on disk: the per-tick time series, streamed in chunks, and atomic JSON files.

A trial appends one row per control tick into a preallocated chunk. A full chunk is written as
one Parquet file ``timeseries.chunks/part-NNNNN.parquet`` (to a temporary name, then renamed),
so memory stays flat however long the trial runs and a process killed even with SIGKILL leaves
every chunk it finished. Chunks are written by a background thread while the next one fills
(two buffers, swapped): a 5000-row write takes ~20-30 ms, which the 2 ms loop of a real arm
must never wait for (pyarrow releases the GIL while it encodes and writes). When the trial
ends the chunks are joined into ``timeseries.parquet`` (again temporary file, then rename)
and the chunk folder is removed. :func:`read_timeseries` reads either form, so a killed run's
data can still be read.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import tempfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["CHUNKS_DIR", "DRY_RUN_LOG", "RUN_DATA", "TIMESERIES", "Recorder", "file_problem", "folder_problem",
           "read_columns", "read_timeseries", "run_data_in", "write_json_atomic"]

TIMESERIES = "timeseries.parquet"
CHUNKS_DIR = "timeseries.chunks"


#: A dry run's command log in its run folder (the RTDE backend's, by default).
DRY_RUN_LOG = "dry_run_commands.jsonl"
#: What a trial leaves in its run folder: a folder holding any of them holds a run.
RUN_DATA = ("metrics.json", TIMESERIES, CHUNKS_DIR, TIMESERIES + ".tmp", "error.txt",
            DRY_RUN_LOG)


def run_data_in(folder: Path | str) -> str | None:
    """The first of :data:`RUN_DATA` that ``folder`` holds (a run was written there), or
    None (no folder, or one without a run: a trial may write into it)."""
    folder = Path(folder)
    return next((name for name in RUN_DATA if (folder / name).exists()), None)


def folder_problem(value) -> str | None:
    """Why ``value`` cannot be a folder to write into (a file is there, or its nearest
    existing parent is a file or cannot be written: ``--out`` of the helper commands), or
    None. Checked before the work, so that a long command does not fail at its end."""
    try:
        path = Path(str(value)).absolute()
        if path.exists() and not path.is_dir():
            return f"{value} is a file, not a folder"
        parent = path
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            return f"{parent} is a file, not a folder"
        if not os.access(parent, os.W_OK):
            return f"{parent} cannot be written"
        tempfile.TemporaryDirectory(dir=parent).cleanup()  # /proc: "writable", yet not
    except (OSError, ValueError) as err:
        return getattr(err, "strerror", None) or str(err).splitlines()[0] or type(err).__name__
    return None


def file_problem(value) -> str | None:
    """Why ``value`` cannot be a file to write (a folder is there, or the folder it would go
    in cannot be made or written), or None."""
    path = Path(str(value))
    if path.is_dir():
        return f"{value} is a folder, not a file"
    return folder_problem(path.absolute().parent)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` through a temporary file and a rename (never half-written)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, default=_json_default)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


@functools.cache
def _warm_up() -> None:
    """Build and write a first table, once per process: pyarrow's first table and first
    Parquet write load its modules and set up its writer, which must happen before a trial
    runs, not at its first chunk."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.Table.from_arrays([_to_arrow(np.zeros(1))], names=["warm_up"]),
                   pa.BufferOutputStream())


# A trial's process never needs pandas, but pyarrow imports it (0.13-0.18 s, once per
# process) the first time it converts to or from NumPy with ``pa.array`` or ``to_numpy``, to
# ask whether the object is a pandas one. A time series has only the three kinds of column
# below and no nulls, so their Arrow arrays are built over the NumPy memory, and read back
# as NumPy views of the Arrow buffers, directly; anything else goes through pyarrow's own
# conversion.
_NUMERIC = ("float64", "int32")  # NumPy's names; pyarrow's types of the same names


def _to_arrow(values: np.ndarray):
    """The Arrow array of a 1-D float64, int32 or bool NumPy array (no copy for the numbers:
    the array keeps the NumPy memory alive)."""
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    if values.ndim != 1 or not values.dtype.isnative or isinstance(values, np.ma.MaskedArray):
        return pa.array(values)  # pyarrow's own conversion (and its errors)
    if values.dtype == np.bool_:
        bits = np.packbits(values, bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), len(values), [None, pa.py_buffer(bits)])
    if values.dtype.name not in _NUMERIC:
        return pa.array(values)
    kind = getattr(pa, values.dtype.name)()
    return pa.Array.from_buffers(kind, len(values), [None, pa.py_buffer(values)])


def _to_numpy(column) -> np.ndarray:
    """The NumPy array of an Arrow column (a ChunkedArray) of float64, int32 or bool without
    nulls, as ``column.to_numpy()`` gives it (the same values and dtype); other columns go
    through ``to_numpy``."""
    import pyarrow as pa

    numeric = {getattr(pa, name)(): np.dtype(name) for name in _NUMERIC}
    kind = column.type
    if kind != pa.bool_() and kind not in numeric:
        return column.to_numpy()
    dtype = np.dtype(bool) if kind == pa.bool_() else numeric[kind]
    parts = []
    for chunk in column.chunks:
        if chunk.null_count:
            return column.to_numpy()
        n, offset, data = len(chunk), chunk.offset, chunk.buffers()[1]
        if n == 0:
            continue
        if kind == pa.bool_():
            bits = np.unpackbits(np.frombuffer(data, np.uint8), count=offset + n,
                                 bitorder="little")
            parts.append(bits[offset:].astype(bool))
        else:
            parts.append(np.frombuffer(data, dtype, count=n, offset=offset * dtype.itemsize))
    if not parts:
        return np.zeros(0, dtype)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class Recorder:
    """Collects rows of float64 columns and streams them to Parquet in chunks.

    Parameters
    ----------
    out_dir : path
        The run folder.
    columns : sequence of str
        Column names, in row order.
    int_columns, bool_columns : sequence of str
        Columns stored as int32 / bool in the file (kept as float64 while collecting).
    chunk_rows : int
        Rows per chunk (5000 rows = 10 s at 500 Hz, 2.6 MB of 64 columns). At most two chunks
        are in memory: the one filling and the one being written.
    """

    def __init__(
        self,
        out_dir: Path | str,
        columns: Sequence[str],
        int_columns: Sequence[str] = (),
        bool_columns: Sequence[str] = (),
        chunk_rows: int = 5000,
    ) -> None:
        _warm_up()
        self.out_dir = Path(out_dir)
        self.columns = list(columns)
        self.index = {name: i for i, name in enumerate(self.columns)}
        self._int = set(int_columns)
        self._bool = set(bool_columns)
        self.chunk_rows = int(chunk_rows)
        # Column-major, so that a chunk's columns go to Arrow without a copy; two buffers, so
        # that one fills while the writer thread encodes the other.
        self._buf = np.zeros((len(self.columns), self.chunk_rows))
        self._spare = np.zeros_like(self._buf)
        self._n = 0  # rows in the current chunk
        self._parts = 0
        self.rows = 0  # rows recorded in all
        self._chunks = self.out_dir / CHUNKS_DIR
        self._closed = False
        self._writer: ThreadPoolExecutor | None = None
        self._pending: tuple[Future, Any, Path] | None = None  # (write, its table, its path)

    def append(self, values: Sequence[float]) -> None:
        """Record one row: ``values`` in column order (bools and ints as numbers). A full
        chunk goes to the writer thread."""
        self._buf[:, self._n] = values
        self._n += 1
        self.rows += 1
        if self._n == self.chunk_rows:
            self._flush(background=True)

    def flush(self) -> None:
        """Write the rows collected so far as one chunk file, and wait until it is on disk."""
        self._flush(background=False)

    def _flush(self, background: bool) -> None:
        self._wait()  # the previous chunk is on disk (or its error is raised) before the next
        if self._n == 0:
            return
        import pyarrow as pa

        self._chunks.mkdir(parents=True, exist_ok=True)
        path = self._chunks / f"part-{self._parts:05d}.parquet"
        # The table is built here (under a millisecond: the float columns are views of the
        # buffer) so that the writer thread only encodes and writes, with the GIL released.
        table = pa.Table.from_arrays(
            [_to_arrow(self._column(i, name)) for i, name in enumerate(self.columns)],
            names=self.columns)
        if not background:
            _write_parquet(table, path)  # raises with the rows still in the buffer
            self._parts += 1
            self._n = 0
            return
        if self._writer is None:
            self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="recorder")
        future = self._writer.submit(_write_parquet, table, path)
        # The table holds views of this buffer: fill the other one until it is written. One
        # assignment (no signal handler runs inside it), so that a Ctrl-C cannot leave the
        # counters and the buffers out of step.
        self._pending, self._buf, self._spare, self._parts, self._n = (
            (future, table, path), self._spare, self._buf, self._parts + 1, 0)

    def _wait(self) -> None:
        """Wait for the chunk being written. A failed write (a full disk, a lost folder) is
        tried once more here, from the table that still holds its rows; if that fails too,
        the error is raised in the trial's thread."""
        if self._pending is None:
            return
        future, table, path = self._pending
        try:
            future.result()
        except OSError:
            self._chunks.mkdir(parents=True, exist_ok=True)
            _write_parquet(table, path)
        self._pending = None

    def _column(self, i: int, name: str) -> np.ndarray:
        col = self._buf[i, : self._n]
        if name in self._bool:
            return col != 0.0
        if name in self._int:
            return col.astype(np.int32)
        return col

    def close(self) -> Path | None:
        """Write the last chunk and join all chunks into ``timeseries.parquet``."""
        if self._closed:
            return self.out_dir / TIMESERIES if self.rows else None
        self._closed = True
        try:
            try:
                self._wait()
            finally:
                self._pending = None
                self.flush()  # the rows in memory, even if the chunk before them was lost
        finally:
            if self._writer is not None:
                self._writer.shutdown(wait=True)
        if not self._chunks.exists():
            return None
        import pyarrow.parquet as pq

        parts = sorted(self._chunks.glob("part-*.parquet"))
        final = self.out_dir / TIMESERIES
        if len(parts) == 1:  # a short trial: its one chunk is the file
            os.replace(parts[0], final)
            shutil.rmtree(self._chunks, ignore_errors=True)
            return final
        tmp = final.with_name(final.name + ".tmp")
        schema = pq.read_schema(parts[0])
        with pq.ParquetWriter(tmp, schema, **_WRITE_OPTIONS) as writer:
            for part in parts:
                writer.write_table(pq.read_table(part))
        os.replace(tmp, final)
        shutil.rmtree(self._chunks, ignore_errors=True)
        return final


#: How the chunks and the joined file are encoded: Parquet's defaults but for dictionary
#: encoding, which no float column of a time series gains from (nearly every value is
#: distinct): without it a 2,000-row chunk of 64 columns is written in a third to a half of
#: the time and its file is 15 % smaller; the values read back are the same.
_WRITE_OPTIONS = {"use_dictionary": False}


def _write_parquet(table, path: Path) -> None:
    """Write ``table`` to ``path`` through a temporary file and a rename."""
    import pyarrow.parquet as pq

    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, **_WRITE_OPTIONS)
    os.replace(tmp, path)


def _tables(run_dir: Path | str, columns: Sequence[str] | None):
    """A run's time series as Arrow tables: the joined file's, or (for a killed run) one per
    chunk, with the requested columns each file has (None: all of them); and whether it is
    partial (read from chunks). One open of each file for its schema and its data
    (``pd.read_parquet`` opens it again and costs half as much more)."""
    import pyarrow.parquet as pq

    run_dir = Path(run_dir)
    final = run_dir / TIMESERIES
    partial = not final.exists()
    tables = []
    for path in [final] if not partial else sorted((run_dir / CHUNKS_DIR).glob("part-*.parquet")):
        pf = pq.ParquetFile(path)
        cols = columns
        if cols is not None:
            have = set(pf.schema_arrow.names)
            cols = [c for c in cols if c in have]
        tables.append(pf.read(columns=cols))
    return tables, partial


def read_timeseries(run_dir: Path | str, columns: Sequence[str] | None = None):
    """Read a run's time series as a DataFrame, joined or (for a killed run) from its chunks.

    ``columns`` reads only those columns (the metrics need 7 of 64: a 10-minute trial's
    full table is 150 MB, its metric columns 17 MB); those a run folder lacks (one written
    before a column was added) are left out, not an error.

    Returns
    -------
    (DataFrame or None, bool)
        The data (None if there is none) and whether it is partial (read from chunks).
    """
    import pandas as pd

    tables, partial = _tables(run_dir, columns)
    if not tables:
        return None, True
    if len(tables) == 1:
        return tables[0].to_pandas(), partial
    return pd.concat([t.to_pandas() for t in tables], ignore_index=True), partial


def read_columns(run_dir: Path | str, columns: Sequence[str]):
    """The named columns of a run's time series as NumPy arrays, without a DataFrame (the
    metrics of every trial read theirs: half the time of :func:`read_timeseries` and a
    column lookup each, the same values and dtypes). Columns the run lacks are left out.

    Returns
    -------
    (dict or None, int, bool)
        ``{name: array}`` (None if there is no data), the number of rows, and whether the data
        is partial (read from chunks).
    """
    import pyarrow as pa

    tables, partial = _tables(run_dir, columns)
    if not tables:
        return None, 0, True
    table = tables[0] if len(tables) == 1 else pa.concat_tables(tables)
    return {name: _to_numpy(table.column(name)) for name in table.column_names}, \
        table.num_rows, partial
