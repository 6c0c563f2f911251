"""CAN FD through the project's own pieces: the in-process bus carries FD frames (and
refuses them where a classic controller would), and ``run --log FILE.blf`` of a moteus
run keeps them (FD, bit-rate switch, extended ids, read back and parsed by the upstream
``moteus`` library)."""

from __future__ import annotations

import itertools
from pathlib import Path

import moteus
import pytest
from can import CanOperationError

from loader_rt.bus import make_frame, open_bus, read_log, shutdown_bus
from loader_rt.config import BusConfig
from loader_rt.moteus import protocol as p


def _pair(fd: bool, name: str) -> tuple[object, object]:
    cfg = BusConfig(interface="loader-rt-inproc", channel=name, fd=fd)
    return open_bus(cfg), open_bus(cfg)


def test_inproc_bus_carries_fd_frames() -> None:
    a, b = _pair(True, "fd-carry")
    try:
        a.send(make_frame(0x1FFFFFFF, bytes(range(64)), fd=True, extended=True))  # type: ignore[attr-defined]
        got = b.recv(0)  # type: ignore[attr-defined]
        assert got.is_fd and got.bitrate_switch and got.is_extended_id
        assert got.arbitration_id == 0x1FFFFFFF and bytes(got.data) == bytes(range(64))
        with pytest.raises(CanOperationError, match="no length 13"):
            a.send(make_frame(0x100, bytes(13), fd=True))  # type: ignore[attr-defined]
    finally:
        shutdown_bus(a)  # type: ignore[arg-type]
        shutdown_bus(b)  # type: ignore[arg-type]


def test_a_classic_inproc_bus_refuses_fd_frames() -> None:
    a, b = _pair(False, "fd-refuse")
    try:
        with pytest.raises(CanOperationError, match="opened without fd=True"):
            a.send(make_frame(0x100, bytes(12), fd=True))  # type: ignore[attr-defined]
        a.send(make_frame(0x100, bytes(8)))  # type: ignore[attr-defined]
        assert not b.recv(0).is_fd  # type: ignore[attr-defined]
    finally:
        shutdown_bus(a)  # type: ignore[arg-type]
        shutdown_bus(b)  # type: ignore[arg-type]


def test_blf_log_of_a_moteus_run_keeps_the_fd_frames(tmp_path: Path) -> None:
    from loader_rt.cli import main

    log = tmp_path / "moteus.blf"
    assert main(["run", "--sim", "--profile", "dms-pitch-moteus", "--duration", "0.5",
                 "--log", str(log)]) == 0
    frames = list(read_log(log))
    assert len(frames) > 20
    assert all(f.is_fd and f.bitrate_switch and f.is_extended_id for f in frames)
    commands = [f for f in frames if f.arbitration_id == p.arbitration_id(0, 1)]
    replies = [f for f in frames if f.arbitration_id == p.arbitration_id(1, 0, reply=False)]
    assert len(commands) + len(replies) == len(frames)
    assert all(f.is_rx for f in replies) and not any(f.is_rx for f in commands)
    modes = [moteus.protocol.parse_registers(bytes(f.data)).command.get(moteus.Register.MODE)
             for f in commands]
    assert modes[0] is None and modes.count(10) > 5  # the query alone, then position mode
    assert modes[-1] == 0  # the final stop, at the deadline after the last frame
    # (FD lengths: query, stop with its query, command)
    assert {len(f.data) for f in commands} == {6, 12, 48}
    said = [moteus.protocol.parse_registers(bytes(f.data)).response for f in replies]
    assert any(r[moteus.Register.MODE] == 10 for r in said)
    assert said[-1][moteus.Register.MODE] == 0  # the controller's answer: stopped
    # every command on the frame grid, the stop too
    stamps = [f.timestamp for f in commands]
    assert max(abs(b - a - 1 / 32) for a, b in itertools.pairwise(stamps)) < 2e-6
