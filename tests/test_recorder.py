"""The run-data recorder: chunks written in the background hold exactly the rows recorded."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.recorder import CHUNKS_DIR, TIMESERIES, Recorder, read_timeseries

COLUMNS = ["t_s", "waypoint", "held", "x_m"]


def _record(rec: Recorder, rows: range) -> None:
    for i in rows:
        rec.append((i * 0.002, i % 7, i % 2, np.sin(i)))


def test_chunks_written_in_the_background_hold_every_row_in_order(tmp_path):
    """2 300 rows in chunks of 500: four chunks go to the writer thread while the two buffers
    take turns, the last 300 rows are written at close; the joined file has every row once,
    in order, with the int and bool columns typed."""
    rec = Recorder(tmp_path, COLUMNS, int_columns=["waypoint"], bool_columns=["held"],
                   chunk_rows=500)
    _record(rec, range(2300))
    rec.flush()  # the chunks so far are on disk before close (a killed run keeps them)
    assert len(list((tmp_path / CHUNKS_DIR).glob("part-*.parquet"))) == 5
    assert rec.close() == tmp_path / TIMESERIES
    assert not (tmp_path / CHUNKS_DIR).exists()
    df, partial = read_timeseries(tmp_path)
    assert not partial
    i = np.arange(2300)
    assert len(df) == 2300
    assert np.array_equal(df["t_s"].to_numpy(), i * 0.002)
    assert np.array_equal(df["x_m"].to_numpy(), np.sin(i))
    assert df["waypoint"].dtype == np.int32 and np.array_equal(df["waypoint"], i % 7)
    assert df["held"].dtype == bool and np.array_equal(df["held"], i % 2 == 1)


def test_a_failed_chunk_write_is_raised_in_the_trials_thread(tmp_path, monkeypatch):
    """A chunk that cannot be written, even the second time, raises in the trial's thread at
    the next hand-over, never silently in the writer thread. Once the disk works again,
    close() writes the failed chunk (its table is kept) and the rows still in memory: all 20
    rows."""
    import admitsim.recorder as recorder

    real, calls = recorder._write_parquet, []

    def broken(table, path):
        calls.append(path.name)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder, "_write_parquet", broken)
    rec = Recorder(tmp_path, COLUMNS, chunk_rows=10)
    _record(rec, range(19))  # the first chunk went to the writer thread, and failed there
    with pytest.raises(OSError, match="No space"):
        _record(rec, range(19, 20))  # the second hand-over waits for the first: it raises
    assert calls == ["part-00000.parquet", "part-00000.parquet"]  # tried twice
    monkeypatch.setattr(recorder, "_write_parquet", real)
    rec.close()
    df, _ = read_timeseries(tmp_path)
    assert np.array_equal(df["t_s"].to_numpy(), np.arange(20) * 0.002)


def test_a_chunk_whose_write_failed_once_is_written_again(tmp_path, monkeypatch):
    """A write that fails once (a full disk that a cleanup frees) loses no row: the chunk is
    written again from the rows it still holds, and the rows after it follow."""
    import admitsim.recorder as recorder

    real, calls = recorder._write_parquet, []

    def flaky(table, path):
        calls.append(path.name)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        real(table, path)

    monkeypatch.setattr(recorder, "_write_parquet", flaky)
    rec = Recorder(tmp_path, COLUMNS, chunk_rows=10)
    _record(rec, range(25))
    rec.close()
    df, partial = read_timeseries(tmp_path)
    assert not partial and np.array_equal(df["t_s"].to_numpy(), np.arange(25) * 0.002)
    assert calls[:2] == ["part-00000.parquet", "part-00000.parquet"]


@pytest.mark.parametrize("joined", [True, False])
def test_read_columns_gives_the_dataframes_values_and_dtypes(tmp_path, joined):
    """The metrics' reader (``read_columns``, no DataFrame) returns what
    ``read_timeseries`` does, column by column with the same dtypes, from the joined file
    and from a killed run's chunks (partial); a column the run lacks is left out."""
    from admitsim.recorder import read_columns

    rec = Recorder(tmp_path, COLUMNS, int_columns=["waypoint"], bool_columns=["held"],
                   chunk_rows=500)
    _record(rec, range(1300))
    if joined:
        rec.close()
    else:
        rec.flush()  # three chunks on disk, as a SIGKILL would leave them
    df, partial = read_timeseries(tmp_path, columns=["held", "x_m", "t_s", "waypoint"])
    data, rows, partial_c = read_columns(tmp_path, ["held", "x_m", "t_s", "waypoint", "new_m"])
    assert partial_c == partial == (not joined) and rows == len(df) == 1300
    assert list(data) == ["held", "x_m", "t_s", "waypoint"]
    for name, col in data.items():
        assert col.dtype == df[name].to_numpy().dtype
        assert np.array_equal(col, df[name].to_numpy())
    assert read_columns(tmp_path / "none", ["t_s"]) == (None, 0, True)


@pytest.mark.parametrize("values", [
    np.linspace(-1.0, 1.0, 37), np.arange(-5, 32, dtype=np.int32),
    np.array([1, 0, 1, 1, 0, 0, 0, 1, 1, 0, 1, 0, 0, 1, 1, 1, 0], dtype=bool),
    np.zeros(0), np.zeros(0, dtype=bool)], ids=["float64", "int32", "bool", "empty", "no_bits"])
def test_the_recorders_arrow_conversion_is_pyarrows(values):
    """The recorder builds its Arrow columns over the NumPy memory and reads them back from
    the Arrow buffers (pyarrow's own conversion imports pandas): the same Arrow array as
    ``pa.array`` and the same NumPy array as ``to_numpy``, for columns of several chunks
    that start inside a byte of a bool buffer (a slice's offset of 3)."""
    import pyarrow as pa

    from admitsim.recorder import _to_arrow, _to_numpy

    arr = _to_arrow(values)
    assert arr.equals(pa.array(values))
    column = pa.chunked_array([arr, arr.slice(3), arr.slice(min(5, len(values)), 4)],
                              type=arr.type)
    ours, theirs = _to_numpy(column), column.to_numpy()
    assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs)
    empty = pa.chunked_array([], type=arr.type)  # no chunks at all
    assert _to_numpy(empty).dtype == empty.to_numpy().dtype and len(_to_numpy(empty)) == 0


def test_what_the_recorder_does_not_write_goes_through_pyarrows_conversion():
    """Input the recorder never gives (big-endian, 2-D, another dtype) and columns it never
    writes (nulls, strings) are pyarrow's to convert, with its values and its errors."""
    import pyarrow as pa

    from admitsim.recorder import _to_arrow, _to_numpy

    with pytest.raises(pa.ArrowNotImplementedError):  # not reinterpreted as native bytes
        _to_arrow(np.arange(3.0).astype(">f8"))
    with pytest.raises(pa.ArrowInvalid):
        _to_arrow(np.zeros((2, 3)))
    assert _to_arrow(np.arange(3, dtype=np.int16)).type == pa.int16()
    with_null = pa.chunked_array([pa.array([1.0, None, 3.0])])
    assert np.array_equal(_to_numpy(with_null), with_null.to_numpy(), equal_nan=True)
    assert list(_to_numpy(pa.chunked_array([pa.array(["a", "b"])]))) == ["a", "b"]


def test_a_trials_process_imports_no_pandas():
    """A trial writes and reads its time series without pandas (0.13-0.18 s of every trial
    process's start, through pyarrow's conversions and the results package); the tables and
    the figures, which use it, import it themselves."""
    import subprocess
    import sys

    code = ("import sys, tempfile\n"
            "from admitsim.cli import compose\n"
            "from admitsim.config import validate\n"
            "from admitsim.trial import run_trial\n"
            "m = run_trial(validate(compose(['exp=3', 'max_duration_s=0.1'])),\n"
            "              tempfile.mkdtemp(), quiet=True)\n"
            "assert m['ticks'] > 0, m\n"
            "print('pandas' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "False", out
