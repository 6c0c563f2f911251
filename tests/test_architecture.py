"""Imports flow one way (STYLE.md): the pure cores never import I/O libraries,
cantools lives only in the codec and python-can only in the bus module (and the
in-process python-can backend)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "loader_rt"

PURE = ("analysis", "feel", "plant/dynamics.py", "errors.py", "config.py", "messages.py",
        "e2e.py", "transition.py")
IO_LIBS = {"asyncio", "can", "cantools", "socket", "threading", "selectors"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text("utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _files(rel: str) -> list[Path]:
    p = PKG / rel
    if p.is_dir():
        return sorted(p.rglob("*.py"))
    return [p] if p.exists() else []


def _top(name: str) -> str:
    return name.split(".")[0]


ALL = sorted(PKG.rglob("*.py"))


@pytest.mark.parametrize("path", [f for rel in PURE for f in _files(rel)],
                         ids=lambda p: str(p.relative_to(PKG)))
def test_pure_cores_import_no_io(path: Path) -> None:
    bad = {n for n in _imports(path) if _top(n) in IO_LIBS}
    bad |= {n for n in _imports(path) if n.startswith(("loader_rt.codec", "loader_rt.bus",
                                                        "loader_rt.runtime", "loader_rt.cli",
                                                        "loader_rt.monitor", "loader_rt.plant.node"))}
    assert not bad, f"{path.name} is a pure core but imports {sorted(bad)}"


@pytest.mark.parametrize("path", ALL, ids=lambda p: str(p.relative_to(PKG)))
def test_cantools_only_in_codec_and_can_only_in_bus(path: Path) -> None:
    rel = path.relative_to(PKG).as_posix()
    tops = {_top(n) for n in _imports(path)}
    if "cantools" in tops:
        assert rel == "codec.py", f"{rel} imports cantools; only loader_rt/codec.py may"
    if "can" in tops:
        # inproc_bus.py *is* a python-can backend (a BusABC subclass registered as the
        # interface "loader-rt-inproc"), so it must import python-can; everything else
        # opens buses through bus.py
        assert rel in ("bus.py", "inproc_bus.py"), (
            f"{rel} imports python-can; only loader_rt/bus.py (and the in-process "
            "backend loader_rt/inproc_bus.py) may")


LAYERS = ["errors", "messages", "e2e", "transition", "config", "analysis", "feel", "plant.dynamics",
          "codec", "rates", "bus", "inproc_bus", "plant", "flight", "runtime", "monitor", "testing", "cli"]


def _layer(module: str) -> int | None:
    best = None
    for i, name in enumerate(LAYERS):
        if module == f"loader_rt.{name}" or module.startswith(f"loader_rt.{name}."):
            best = i if best is None or len(name) > len(LAYERS[best]) else best
    return best


@pytest.mark.parametrize("path", ALL, ids=lambda p: str(p.relative_to(PKG)))
def test_imports_never_flow_back(path: Path) -> None:
    rel = path.relative_to(PKG).with_suffix("").as_posix().replace("/", ".")
    own = _layer(f"loader_rt.{rel}")
    if own is None:
        return
    for name in _imports(path):
        other = _layer(name)
        if other is None or name.startswith(f"loader_rt.{LAYERS[own]}"):
            continue
        # the cores may not reach upward; cli sits on top of everything
        assert other <= own or LAYERS[own] == "cli", (
            f"loader_rt.{rel} ({LAYERS[own]}) imports {name} ({LAYERS[other]}): "
            "imports must flow from the cores up to the CLI"
        )
