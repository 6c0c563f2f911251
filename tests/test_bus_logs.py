"""Durable CAN logs: bounded loss on SIGKILL, no silent overwrite, readable formats only,
and a failing disk raised as LogWriteError (loader_rt.bus.LogWriter)."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from loader_rt.bus import (
    DEFAULT_FLUSH_INTERVAL_S,
    LogWriter,
    check_log_path,
    log_frame,
    mf4_journal_path,
    open_log_writer,
    read_log,
)
from loader_rt.errors import LoaderError, LogFormatError, LogWriteError

FORMATS = [".asc", ".blf", ".csv", ".log", ".trc", ".asc.gz", ".log.gz", ".csv.gz",
           ".trc.gz", ".mf4"]
FRAME_PERIOD_S = 0.001


def _frames_of(path: Path) -> list[tuple[int, bytes, float]]:
    """Every frame that can be read back; a torn tail (killed writer) ends the list."""
    out: list[tuple[int, bytes, float]] = []
    try:
        for m in read_log(path):
            out.append((m.arbitration_id, bytes(m.data), m.timestamp))
    except LogFormatError:
        pass  # a gzip stream without its trailer, a half-written last container
    return out


def _payload(i: int) -> bytes:
    return i.to_bytes(4, "little") + b"\xaa\x55\x00\x01"


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_format_round_trips(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    t0 = 1_700_000_000.0
    with open_log_writer(path) as w:
        for i in range(300):
            w.write(0x100 + i % 3, _payload(i), t0 + i * FRAME_PERIOD_S, is_rx=i % 2 == 0)
    assert w.frames_written == 300
    got = _frames_of(path)
    assert [(a, d) for a, d, _ in got] == [(0x100 + i % 3, _payload(i)) for i in range(300)]
    # ASC stores times relative to its start: compare spans
    assert got[-1][2] - got[0][2] == pytest.approx(299 * FRAME_PERIOD_S, abs=2e-3)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log.gz"])
def test_frames_reach_the_os_once_the_flush_interval_passes(tmp_path: Path,
                                                             suffix: str) -> None:
    """No kill needed: after 60 ms of frame time the file on disk holds the frames."""
    path = tmp_path / f"run{suffix}"
    w = LogWriter(path, flush_interval_s=0.05)
    try:
        empty = path.stat().st_size
        for i in range(40):  # 40 ms of frame time: under the interval, may stay buffered
            w.write(0x100, _payload(i), i * FRAME_PERIOD_S, is_rx=True)
        for i in range(40, 61):
            w.write(0x100, _payload(i), i * FRAME_PERIOD_S, is_rx=True)
        assert path.stat().st_size > empty
        if not suffix.endswith(".gz"):  # gzip: readable only with the trailer, after close
            assert len(_frames_of(path)) >= 50
    finally:
        w.close()


def test_maybe_flush_from_a_timer_flushes_a_silent_bus(tmp_path: Path) -> None:
    path = tmp_path / "quiet.blf"
    w = LogWriter(path, flush_interval_s=0.05)
    try:
        w.write(0x100, _payload(0), 10.0, is_rx=True)
        assert not w.maybe_flush(10.02)
        assert w.maybe_flush(10.06)
        assert len(_frames_of(path)) == 1
    finally:
        w.close()


def test_without_auto_flush_only_maybe_flush_flushes(tmp_path: Path) -> None:
    path = tmp_path / "manual.blf"
    w = LogWriter(path, flush_interval_s=0.05, auto_flush=False)
    try:
        for i in range(200):  # 200 ms of frame time, never flushed by write()
            w.write(0x100, _payload(i), i * FRAME_PERIOD_S, is_rx=True)
        assert _frames_of(path) == []
        assert not w.maybe_flush(0.0)  # first call starts the interval
        assert w.maybe_flush(0.2)
        assert len(_frames_of(path)) == 200
    finally:
        w.close()


def test_an_existing_log_is_not_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "old.blf"
    path.write_bytes(b"precious")
    with pytest.raises(LogFormatError, match=r"exists.*--force"):
        open_log_writer(path)
    assert path.read_bytes() == b"precious"
    with open_log_writer(path, force=True) as w:
        w.write(0x100, b"\x01", 1.0, is_rx=True)
    assert len(_frames_of(path)) == 1


@pytest.mark.parametrize(("name", "match"), [
    ("run.txt", "unknown log format"),
    ("run.xyz", "unknown log format"),
    ("run.blf.gz", "gzips only"),
    ("run.db.gz", "gzips only"),
    ("run.db", "read, not written"),
    ("run.1.asc.gz", "no other dots"),
    ("run.gz", "gzips only"),
    ("nodir/run.blf", "no such directory"),
], ids=["txt", "xyz", "blf-gz", "db-gz", "db", "dots", "bare-gz", "nodir"])
def test_logs_that_could_not_be_read_back_are_refused_up_front(tmp_path: Path, name: str,
                                                               match: str) -> None:
    path = tmp_path / name
    with pytest.raises(LogFormatError, match=match) as info:
        check_log_path(path)
    assert "\n" not in str(info.value)
    with pytest.raises(LogFormatError):
        open_log_writer(path)
    assert not path.exists()


@pytest.mark.skipif(importlib.util.find_spec("asammdf") is not None, reason="asammdf installed")
def test_mf4_without_asammdf_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match="asammdf"):
        open_log_writer(tmp_path / "run.mf4")


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".trc", ".asc.gz"])
def test_a_full_disk_is_a_one_line_project_error(tmp_path: Path, suffix: str) -> None:
    """The issue's reproduction: --log is a symlink to /dev/full. A format with a file
    header fails at open (LogFormatError, before the run); the others at the first
    flush (LogWriteError, which the loop catches)."""
    link = tmp_path / f"full{suffix}"
    link.symlink_to("/dev/full")
    try:
        w = open_log_writer(link, force=True)
    except LogFormatError as err:
        assert "No space left" in str(err) and "\n" not in str(err)
        return
    with pytest.raises(LogWriteError, match="No space left") as info:
        for i in range(10_000):
            w.write(0x100, _payload(i), i * FRAME_PERIOD_S, is_rx=True)
    assert isinstance(info.value, LoaderError) and isinstance(info.value, OSError)
    assert "\n" not in str(info.value)
    # stays failed, and closing after the failure releases the file without raising
    with pytest.raises(LogWriteError):
        w.write(0x100, b"", 100.0, is_rx=True)
    w.close()
    w.close()


def test_a_full_disk_mid_run_raises_log_write_error_for_blf(tmp_path: Path) -> None:
    """BLF fails at open on /dev/full; mid-run the disk fills under an open writer."""
    w = open_log_writer(tmp_path / "run.blf")
    w._writer.file = _FullDisk(w._writer.file)
    with pytest.raises(LogWriteError, match="No space left"):
        for i in range(200):
            w.write(0x100, _payload(i), i * FRAME_PERIOD_S, is_rx=True)
    w.close()


class _FullDisk:
    """The real file of a python-can writer, whose writes now fail as a full disk does."""

    def __init__(self, real: object) -> None:
        self._real = real

    @property
    def closed(self) -> bool:
        return bool(self._real.closed)  # type: ignore[attr-defined]

    def write(self, data: object) -> int:
        raise OSError(28, "No space left on device")

    def flush(self) -> None:
        raise OSError(28, "No space left on device")

    def close(self) -> None:
        self._real.close()  # type: ignore[attr-defined]


def test_a_writer_that_raises_on_close_is_a_log_write_error(tmp_path: Path) -> None:
    w = open_log_writer(tmp_path / "run.asc")
    w.write(0x100, b"\x01", 1.0, is_rx=True)
    w._writer.file = _FullDisk(w._writer.file)  # the disk fills before close
    with pytest.raises(LogWriteError, match="close failed"):
        w.close()


def test_log_frame_reports_a_failing_writer(tmp_path: Path) -> None:
    w = open_log_writer(tmp_path / "run.log")
    w._writer.file = _FullDisk(w._writer.file)
    with pytest.raises(LogWriteError, match="No space left"):
        for i in range(200):
            log_frame(w, 0x100, b"\x01", i * FRAME_PERIOD_S, is_rx=True)
    w.close()


def test_read_log_still_reads_sqlite_logs(tmp_path: Path) -> None:
    import can  # the test writes a .db with python-can itself (loader-rt only reads them)

    path = tmp_path / "old.db"
    with can.SqliteWriter(str(path)) as w:
        w.on_message_received(can.Message(arbitration_id=0x123, data=b"\x07", timestamp=5.0))
    assert [(a, d) for a, d, _ in _frames_of(path)] == [(0x123, b"\x07")]


CHILD = textwrap.dedent("""
    import sys, time
    from loader_rt.bus import LogWriter
    w = LogWriter(sys.argv[1], flush_interval_s=float(sys.argv[2]))
    out = sys.stdout
    t0 = time.monotonic()
    i = 0
    while True:
        # paced at 1 kHz so that frame time follows the wall clock (the SQLite writer's
        # own thread commits by wall clock); if the machine is slow the frames lag,
        # which only makes the frame-time loss smaller
        while time.monotonic() < t0 + i * 0.001:
            pass
        w.write(0x100 + i % 3, i.to_bytes(4, "little"), i * 0.001, is_rx=True)
        out.write(f"{i}\\n")
        out.flush()
        i += 1
""")


@pytest.mark.parametrize("suffix", FORMATS)
def test_sigkill_loses_at_most_about_100_ms(tmp_path: Path, suffix: str) -> None:
    """A real process writing a log at 1 kHz is SIGKILLed; the file keeps all but the tail.

    The child reports each frame on stdout after ``write`` returned, so the last
    line in the pipe is the newest frame it handed to the writer. A kill in the
    middle of a flush may cost that flush too: the bound is two intervals.
    """
    path = tmp_path / f"killed{suffix}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path),
                             str(DEFAULT_FLUSH_INTERVAL_S)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= 700:  # 0.7 s of frames, well past several flushes
                break
        proc.send_signal(signal.SIGKILL)
        for line in proc.stdout:  # what it wrote before it died
            last = int(line)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    if suffix == ".mf4":  # killed before close: the record is its BLF journal
        assert path.stat().st_size == 0
        path = mf4_journal_path(path)
    frames = _frames_of(path)
    assert frames, "nothing survived the kill"
    indices = [int.from_bytes(d, "little") for _, d, _ in frames]
    assert indices == list(range(len(indices)))  # a clean prefix, nothing garbled
    lost_s = (last - indices[-1]) * FRAME_PERIOD_S
    assert lost_s <= 2 * DEFAULT_FLUSH_INTERVAL_S + FRAME_PERIOD_S, (last, indices[-1])
