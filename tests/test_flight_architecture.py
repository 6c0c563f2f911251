"""The flight package's own import rules (issue 11): only the UDP endpoint may use
asyncio or sockets; the JSBSim adapter, the packet layouts and the pure helpers
run synchronously on the frame path; nothing in it reaches the runtime or CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

FLIGHT = Path(__file__).resolve().parents[1] / "loader_rt" / "flight"
IO = {"asyncio", "socket", "selectors", "threading", "multiprocessing", "can", "cantools"}
UP = ("loader_rt.runtime", "loader_rt.cli", "loader_rt.monitor", "loader_rt.bus",
      "loader_rt.codec", "loader_rt.plant")


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


MODULES = sorted(FLIGHT.glob("*.py"))


def test_the_package_exists_with_its_modules() -> None:
    names = {p.stem for p in MODULES}
    assert {"model", "config", "jsbsim_model", "fgnet", "generic", "flightgear", "xplane",
            "link", "plausibility", "udp", "bobweight", "fade"} <= names


def test_the_protocol_files_ship_with_the_package() -> None:
    assert sorted(p.name for p in (FLIGHT / "protocol").glob("*.xml"))


@pytest.mark.parametrize("path", [p for p in MODULES if p.stem != "udp"], ids=lambda p: p.name)
def test_only_the_udp_endpoint_does_io(path: Path) -> None:
    bad = {n for n in _imports(path) if n.split(".")[0] in IO}
    assert not bad, f"{path.name} imports {sorted(bad)}; only flight/udp.py may"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_flight_never_imports_upward(path: Path) -> None:
    bad = {n for n in _imports(path) if n.startswith(UP)}
    assert not bad, f"{path.name} imports {sorted(bad)}"


@pytest.mark.parametrize("path", [p for p in MODULES if p.stem not in ("jsbsim_model",)],
                         ids=lambda p: p.name)
def test_jsbsim_only_in_its_adapter(path: Path) -> None:
    assert "jsbsim" not in {n.split(".")[0] for n in _imports(path)}
