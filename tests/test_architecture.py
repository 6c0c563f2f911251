"""Imports flow one way (STYLE.md): the pure cores never import I/O libraries,
cantools lives only in the codec and python-can only in the bus module (and the
in-process python-can backend)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "loader_rt"

PURE = ("analysis", "feel", "plant/dynamics.py", "plant/discrete.py", "plant/hardware.py",
        "plant/law.py", "plant/held.py", "errors.py", "config.py", "messages.py", "e2e.py",
        "transition.py", "cia402", "plant/cia402_drive.py")
IO_LIBS = {"asyncio", "can", "cantools", "canopen", "socket", "threading", "selectors"}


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
    if "canopen" in tops:
        assert rel == "canopen_net.py", (
            f"{rel} imports canopen; only loader_rt/canopen_net.py may (the CANopen stack)")


LAYERS = ["errors", "messages", "e2e", "transition", "config", "analysis", "feel",
          "plant.discrete", "plant.hardware", "plant.law", "plant.held", "plant.dynamics",
          "codec", "rates", "odrive", "cia402", "bus", "inproc_bus", "canopen_net", "plant",
          "flight", "runtime", "monitor",
          "testing", "cli"]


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


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


MODULES = {_module_name(p): p for p in ALL}


def _package_of(path: Path) -> str:
    name = _module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _edges(path: Path) -> set[str]:
    """The loader_rt modules ``path`` imports: every import statement, also under
    ``TYPE_CHECKING`` and inside functions (a cycle there is still two modules that
    need each other), relative imports resolved, ``from pkg import mod`` to ``pkg.mod``."""
    tree = ast.parse(path.read_text("utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names if alias.name in MODULES)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = _package_of(path).split(".")
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in MODULES:
                    out.add(sub)
                elif base in MODULES:
                    out.add(base)
    return out - {_module_name(path)}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_cycle_finder_finds_a_cycle() -> None:
    """The check below can fail: a two-module and a three-module cycle are found, a
    chain is not."""
    graph = {"a": {"b"}, "b": {"a", "c"}, "c": set(), "x": {"y"}, "y": {"z"}, "z": {"x"}}
    assert sorted(_cycles(graph)) == [["a", "b"], ["x", "y", "z"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_import_cycle_between_modules() -> None:
    """No two modules of loader_rt need each other, directly or round a loop (STYLE.md:
    imports flow one way)."""
    graph = {name: _edges(path) for name, path in MODULES.items()}
    assert graph["loader_rt.plant.node"], "the import graph is empty: the parser is broken"
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)
