"""The cycle recorder: exact round trips, drops counted, crash and signal safety."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ehs_rt.runtime.recfiles import header
from ehs_rt.runtime.recorder import Recorder, RecordingError

COLS = ("t", "x1d", "y", "u", "state")


def rows(n: int) -> np.ndarray:
    k = np.arange(n, dtype=float)
    # values that a lossy text format would not keep: exact round trip proves %.17g
    return np.column_stack([k * 1e-3, np.sin(k) / 3.0, np.cos(k) * 1e-7, -k / 7.0, k % 4])


def feed(rec: Recorder, data: np.ndarray, pace_every: int = 200) -> None:
    row = np.zeros(data.shape[1])
    for i, r in enumerate(data):
        row[:] = r
        rec.append(row)
        if i % pace_every == pace_every - 1:
            time.sleep(0.002)  # the loop's own pace gives the writer its turns


@pytest.mark.parametrize("suffix", [".npz", ".csv", None])
def test_round_trip_is_exact_in_every_format(tmp_path: Path, suffix) -> None:
    data = rows(5000)
    path = None if suffix is None else tmp_path / f"rec{suffix}"
    rec = Recorder(path, COLS, capacity=4096, chunk=256)
    feed(rec, data)
    rec.close()
    assert rec.count == 5000 and rec.dropped == 0
    got = rec.data() if path is None else Recorder.load(path)
    assert list(got) == list(COLS)
    for i, c in enumerate(COLS):
        np.testing.assert_array_equal(got[c], data[:, i])
    if path is not None:
        assert not rec.part_path.exists()  # the part file is replaced by the final file


def test_chunks_reach_the_disk_while_the_loop_runs(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.npz", COLS, capacity=1024, chunk=64, flush_s=0.05)
    feed(rec, rows(300), pace_every=50)
    time.sleep(0.3)
    mid = Recorder.load(rec.part_path)  # readable while recording
    assert len(mid["t"]) == 300
    rec.close()


def test_full_ring_drops_and_counts_rows_never_blocks(tmp_path: Path) -> None:
    """A stalled writer: the producer keeps going, rows beyond the ring are counted."""
    rec = Recorder(tmp_path / "r.csv", COLS, capacity=100, chunk=10)
    gate = threading.Event()
    real_sink = rec._sink

    def stalled(block: np.ndarray) -> None:
        gate.wait()
        real_sink(block)

    rec._sink = stalled  # type: ignore[method-assign]
    data = rows(1000)
    t0 = time.perf_counter()
    feed(rec, data, pace_every=10**9)
    assert time.perf_counter() - t0 < 2.0
    gate.set()
    rec.close()
    assert rec.count + rec.dropped == 1000
    assert 100 <= rec.count <= 110 and rec.dropped >= 890
    got = Recorder.load(tmp_path / "r.csv")
    np.testing.assert_array_equal(got["t"], data[: rec.count, 0])  # the first rows, in order


def test_close_is_idempotent_and_later_rows_are_ignored(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.npz", COLS)
    feed(rec, rows(10))
    rec.close()
    rec.close()
    rec.append(np.ones(len(COLS)))
    assert rec.count == 10 and rec.dropped == 0
    assert len(Recorder.load(tmp_path / "r.npz")["t"]) == 10
    with Recorder(None, COLS) as mem:
        feed(mem, rows(3))
    assert len(mem.data()["t"]) == 3


def test_append_allocates_nothing() -> None:
    rec = Recorder(None, COLS, capacity=2**14, chunk=2**14)  # the writer keeps rows in a list
    row = np.arange(len(COLS), dtype=float)
    rec.append(row)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for _ in range(5000):
            rec.append(row)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    rec.close()
    stats = after.compare_to(before, "filename")
    grown = sum(d.size_diff for d in stats if d.size_diff > 0
                and d.traceback[0].filename.endswith("recorder.py"))
    assert grown < 2048, f"append grew memory by {grown} bytes"
    assert rec.count == 5001


_CHILD = textwrap.dedent("""
    import signal, sys, time
    import numpy as np
    from ehs_rt.runtime.recorder import Recorder
    rec = Recorder(sys.argv[1], ("k", "v"), capacity=4096, chunk=128, flush_s=0.05)
    def on_term(signum, frame):
        rec.close()
        print(rec.count, rec.dropped, flush=True)
        sys.exit(0)
    signal.signal(signal.SIGTERM, on_term)
    row = np.zeros(2)
    k = 0
    print("ready", flush=True)
    while True:
        row[0] = k; row[1] = k * 0.5
        rec.append(row)
        k += 1
        time.sleep(0.0005)
""")


def _spawn(path: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    return proc


def test_sigterm_handler_close_keeps_every_row(tmp_path: Path) -> None:
    path = tmp_path / "sig.npz"
    proc = _spawn(path)
    time.sleep(0.8)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    count, dropped = map(int, out.split())
    got = Recorder.load(path)
    assert count > 100 and dropped == 0
    assert len(got["k"]) == count
    np.testing.assert_array_equal(got["k"], np.arange(count))  # no gap, no duplicate


def _killed_recording(path: Path, after_s: float) -> Path:
    """A recording process to ``path`` killed with SIGKILL after ``after_s``: its .part."""
    proc = _spawn(path)
    time.sleep(after_s)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    return path.with_name(path.name + ".part")


def test_sigkill_leaves_a_readable_part_file(tmp_path: Path) -> None:
    path = tmp_path / "crash.npz"
    part = _killed_recording(path, after_s=0.8)
    got = Recorder.load(part)
    n = len(got["k"])
    assert n > 50
    np.testing.assert_array_equal(got["k"], np.arange(n))


def test_bad_paths_and_files_have_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"unknown format '\.txt'; valid: \.npz, \.csv"):
        Recorder(tmp_path / "r.txt", COLS)
    with pytest.raises(RecordingError, match="cannot write recording"):
        Recorder(tmp_path / "no" / "such" / "dir.npz", COLS)
    with pytest.raises(RecordingError, match="unique"):
        Recorder(None, ("t", "t"))
    with pytest.raises(FileNotFoundError, match="not found"):
        Recorder.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(RecordingError, match="is not an .npz archive"):
        Recorder.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "objects.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(RecordingError, match="not a valid .npz recording"):
        Recorder.load(tmp_path / "objects.npz")
    (tmp_path / "bad.csv").write_text("t,y\n1,2\nfoo,3\n")
    with pytest.raises(RecordingError, match="not numeric CSV"):
        Recorder.load(tmp_path / "bad.csv")
    (tmp_path / "short.csv").write_text("t,y,u\n1,2\n")
    with pytest.raises(RecordingError, match="2 values per row but 3 columns"):
        Recorder.load(tmp_path / "short.csv")
    with pytest.raises(RecordingError, match="is a directory"):
        Recorder.load(tmp_path)
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(RecordingError, match="is a directory"):
        Recorder(tmp_path / "dir.npz", COLS)
    assert (tmp_path / "dir.npz").is_dir()  # not moved aside either


# --- nothing lost: earlier recordings, crashes, full disks ---------------------------------

def _record(path: Path, data: np.ndarray, **kw) -> Recorder:
    rec = Recorder(path, COLS, capacity=4096, chunk=256, **kw)
    feed(rec, data)
    rec.close()
    return rec


def test_a_second_run_keeps_the_first_recording_byte_for_byte(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    _record(path, rows(300))
    first = path.read_bytes()
    second = _record(path, rows(200))
    assert second.kept == [(path, tmp_path / "run.1.npz")]
    assert (tmp_path / "run.1.npz").read_bytes() == first
    assert len(Recorder.load(tmp_path / "run.1.npz")["t"]) == 300
    assert len(Recorder.load(path)["t"]) == 200 and second.complete
    third = _record(path, rows(100))  # the next free number, never an older one
    assert third.kept == [(path, tmp_path / "run.2.npz")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.1.npz", "run.2.npz", "run.npz"]


def test_a_file_that_appeared_at_the_path_during_the_run_is_kept(tmp_path: Path) -> None:
    """Another program (or a second run) wrote ``run.npz`` while this one recorded: the
    end of the run moves it aside under the next free number, never replaces it."""
    path = tmp_path / "run.npz"
    rec = Recorder(path, COLS)
    feed(rec, rows(300))
    path.write_bytes(b"someone else's recording")
    rec.close()
    assert rec.complete and rec.kept == [(path, tmp_path / "run.1.npz")]
    assert (tmp_path / "run.1.npz").read_bytes() == b"someone else's recording"
    assert len(Recorder.load(path)["t"]) == 300


def test_a_crash_part_is_kept_readable_and_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "crash.csv"
    part = _killed_recording(path, after_s=0.5)
    crashed = part.read_bytes()
    rec = _record(path, rows(50))
    assert rec.kept == [(part, tmp_path / "crash.1.csv.part")]
    assert (tmp_path / "crash.1.csv.part").read_bytes() == crashed
    got = Recorder.load(tmp_path / "crash.1.csv.part")
    n = len(got["k"])
    assert n > 20
    np.testing.assert_array_equal(got["k"], np.arange(n))
    assert len(Recorder.load(path)["t"]) == 50 and not part.exists()


class FullDisk:
    """A part file on a disk with ``room`` bytes left: a write takes what fits (a short
    write, as the kernel does), the next one fails with ENOSPC."""

    def __init__(self, path: Path, room: int) -> None:
        self.fh = open(path, "xb", buffering=0)
        self.room = room

    def write(self, data) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(len(data), self.room)
        self.room -= n
        return self.fh.write(bytes(data[:n]))

    def close(self) -> None:
        self.fh.close()


def test_a_full_disk_stops_the_recording_not_the_producer(tmp_path: Path) -> None:
    path = tmp_path / "full.npz"
    width = 8 * len(COLS)
    room = len(header(COLS)) + 37 * width + 11  # the header, 37 whole rows, part of a 38th
    messages: list[str] = []
    rec = Recorder(path, COLS, capacity=256, chunk=16, flush_s=0.01,
                   on_error=messages.append, opener=lambda p: FullDisk(p, room))
    data = rows(2000)
    t0 = time.perf_counter()
    feed(rec, data, pace_every=50)  # the producer never blocks nor sees the failure
    assert time.perf_counter() - t0 < 5.0
    rec.close()
    rec.close()
    assert len(messages) == 1 and "No space left on device" in messages[0], messages
    # the one line names the recording and says what is kept
    assert messages[0].startswith(f"recording {str(path)!r}: "), messages[0]
    assert messages[0].endswith("; the rows written so far are kept"), messages[0]
    assert rec.error == messages[0] and not rec.complete
    assert rec.saved_path == tmp_path / "full.npz.incomplete.part"
    got = Recorder.load(rec.saved_path)  # the rows that fit, whole, first ones, in order
    n = len(got["t"])
    assert n == rec.count == 37
    np.testing.assert_array_equal(got["t"], data[:n, 0])
    assert rec.count + rec.unwritten + rec.dropped >= 2000 - 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full.npz.incomplete.part"]  # no tmp
    assert rec.data()["t"].shape == (n,)


def test_a_second_incomplete_run_keeps_the_first_ones_and_lists_every_move(
        tmp_path: Path, monkeypatch, caplog) -> None:
    """Two runs in a row that end incomplete at one path: the second keeps the first's
    ``.incomplete.part`` under the next number (never over it) and lists that move after
    the one of its start; a reporting callback that raises is logged, the writer goes on."""
    import logging

    def savez_on_a_full_disk(file, **arrays):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def broken_callback(message: str) -> None:
        raise RuntimeError("the operator's console is gone")

    monkeypatch.setattr(np, "savez", savez_on_a_full_disk)
    path = tmp_path / "r.npz"
    first = _record(path, rows(100))
    assert first.saved_path == tmp_path / "r.npz.incomplete.part"
    path.write_bytes(b"an earlier complete recording")
    with caplog.at_level(logging.ERROR, logger="ehs_rt.runtime.recorder"):
        second = _record(path, rows(200), on_error=broken_callback)
    assert "recorder: on_error callback failed" in caplog.text
    assert second.saved_path == tmp_path / "r.npz.incomplete.part"
    assert second.kept == [(path, tmp_path / "r.1.npz"),
                           (tmp_path / "r.npz.incomplete.part",
                            tmp_path / "r.npz.incomplete.1.part")], second.kept
    assert len(Recorder.load(second.saved_path)["t"]) == 200
    assert len(Recorder.load(tmp_path / "r.npz.incomplete.1.part")["t"]) == 100


def test_a_final_file_that_does_not_fit_leaves_the_part_and_no_temp(tmp_path: Path,
                                                                    monkeypatch) -> None:
    def savez_on_a_full_disk(file, **arrays):
        Path(file).write_bytes(b"PK\x03\x04 half an archive")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", savez_on_a_full_disk)
    rec = _record(tmp_path / "r.npz", rows(500))
    assert "npz file could not be written (No space left on device)" in rec.error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz.incomplete.part"]
    assert rec.count == 500 and rec.saved_path == tmp_path / "r.npz.incomplete.part"
    np.testing.assert_array_equal(Recorder.load(rec.saved_path)["t"], rows(500)[:, 0])


def test_a_disk_full_before_the_first_row_is_refused_and_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="No space left on device"):
        Recorder(tmp_path / "r.npz", COLS, opener=lambda p: FullDisk(p, 10))
    assert list(tmp_path.iterdir()) == []


# --- what a run reports of its recording (the daemon's JSON), and the sizes it takes -------

def test_the_summary_names_the_file_its_rows_and_every_file_moved_aside(tmp_path: Path) -> None:
    path = tmp_path / "run.npz"
    first = _record(path, rows(10))
    assert first.summary() == {"path": str(path), "rows": 10, "complete": True,
                               "error": None, "kept": []}
    second = _record(path, rows(7))
    (moved,) = second.kept
    assert second.summary() == {"path": str(path), "rows": 7, "complete": True, "error": None,
                                "kept": [[str(path), str(moved[1])]]}
    assert moved[0] == path and moved[1] != path and moved[1].exists()
    memory = Recorder(None, COLS)
    memory.close()
    assert memory.summary() is None and memory.saved_path is None


@pytest.mark.parametrize("capacity, chunk", [(1, 1), (2, 0), (0, 5)])
def test_a_ring_too_small_is_refused_naming_both_sizes(capacity: int, chunk: int) -> None:
    with pytest.raises(RecordingError) as err:
        Recorder(None, COLS, capacity=capacity, chunk=chunk)
    assert str(err.value) == ("recorder needs capacity >= 2 and chunk >= 1, "
                              f"got capacity={capacity}, chunk={chunk}")


def test_the_smallest_ring_records_every_row_and_the_chunk_is_at_most_half_of_it() -> None:
    rec = Recorder(None, COLS, capacity=2, chunk=1)
    assert rec.chunk == 1
    big = Recorder(None, COLS, capacity=8, chunk=100)
    assert big.chunk == 4 and isinstance(big.chunk, int)
    for r in (rec, big):
        r.close()


def test_a_path_that_cannot_be_a_recording_is_named_with_what_is_wrong(tmp_path: Path) -> None:
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(RecordingError) as err:
        Recorder(tmp_path / "dir.npz", COLS)
    assert str(err.value) == (f"recording {str(tmp_path / 'dir.npz')!r} is a directory, "
                              "expected a .npz or .csv file")
    missing = tmp_path / "no" / "r.npz"
    with pytest.raises(RecordingError) as err:
        Recorder(missing, COLS)
    assert str(err.value) == (f"cannot write recording {str(missing)!r}: "
                              f"no folder {str(missing.parent)!r}")
