"""The map of HOUSE_STYLE.md, checked by reading every module's imports with ``ast``.

Every ``import`` and ``from ... import`` counts, wherever it stands (module level, inside a
function, under ``if TYPE_CHECKING``), and so do imports by name that ``ast`` can see:
``importlib.import_module("x")``, ``__import__("x")`` and ``resources.files("x")`` with a
constant (or constant-prefixed f-string) name. Calls to ``open()``, ``print()`` and ``input()``
are recorded too, for the firmware rule.

The rules (ours = protocol, firmware_py, drive_emulator, tables, tools, numerics):

- protocol imports nothing of ours but itself.
- firmware_py imports nothing of ours but itself, no module of FIRMWARE_FORBIDDEN (bus, files,
  clock, threads and processes, logging) and calls no open()/print()/input(). ``tables`` is
  data, not code, so firmware_py may not import it: tools.stiffness reads a table's CSV and
  hands the text to firmware_py.tables.StiffnessTable.from_text.
- drive_emulator imports protocol, numerics and itself; never firmware_py, tools or tables.
- tools imports drive_emulator only where it starts an emulated drive (EMULATING_TOOLS).
- numerics imports nothing of ours but itself (the rule holds whether or not it exists yet).
- tables (data) imports nothing of ours but itself.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("protocol", "firmware_py", "drive_emulator", "tables", "tools", "numerics")

# Which of our top-level packages each of ours may import (itself always).
ALLOWED = {
    "protocol": set(),
    "firmware_py": set(),
    "drive_emulator": {"protocol", "numerics"},
    "numerics": set(),
    "tables": set(),
    "tools": {"protocol", "firmware_py", "tables", "numerics", "drive_emulator"},
}
# The tools that start an emulated drive in-process: the only tools that may import
# drive_emulator. A path ending in "/" is a folder (all modules below it).
EMULATING_TOOLS = (
    "tools/commands/emulate.py",
    "tools/commands/demo.py",
    "tools/commands/bench.py",
    "tools/commands/eds.py",
    "tools/bench/",
    "tools/emulated/",
)
# firmware_py is a PLC program: no bus, no files, no clock, no threads (HOUSE_STYLE.md).
# A name forbids the module and everything below it ("os" forbids os.path).
FIRMWARE_FORBIDDEN = (
    # bus and network
    "can", "canopen", "pymodbus", "serial", "socket", "socketserver", "ssl", "selectors",
    "asyncio", "http", "urllib",
    # files and the operating system
    "os", "sys", "pathlib", "io", "shutil", "tempfile", "glob", "fileinput", "pickle", "shelve",
    "sqlite3", "importlib.resources", "logging",
    # clock
    "time", "datetime", "sched", "timeit",
    # threads and processes
    "threading", "_thread", "queue", "multiprocessing", "concurrent", "subprocess", "signal",
)
FIRMWARE_FORBIDDEN_CALLS = ("open()", "print()", "input()")

# Arrows exempted from the map as (importing module, target), each with its reason in a comment.
# None today: the drive's formats are declared in protocol/, expm lives in numerics/, and the
# stiffness table's CSV is read by tools.stiffness.
EXEMPT: set[tuple[str, str]] = set()


@dataclass(frozen=True)
class Arrow:
    """One import (or recorded call) of a module: ``target`` is a dotted module name, or a
    call such as ``open()``; ``names`` are the names taken by ``from target import ...``."""

    path: str           # the importing module, relative to the root: "tools/links/canopen.py"
    line: int
    target: str
    names: tuple[str, ...] = ()

    @property
    def top(self) -> str:
        return self.target.split(".")[0]

    def reaches(self, module: str) -> bool:
        """True if this arrow imports `module` or a module below it."""
        candidates = [self.target] + [f"{self.target}.{n}" for n in self.names]
        return any(c == module or c.startswith(module + ".") for c in candidates)


def _package_of(path: str) -> list[str]:
    """The package a module's relative imports start from (its folder, for __init__ too)."""
    return path.split("/")[:-1]


def _constant_name(node: ast.expr) -> str | None:
    """A module name given as a constant, or the dotted prefix of an f-string."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr) and node.values:
        first = node.values[0]
        if isinstance(first, ast.Constant) and isinstance(first.value, str):
            return first.value.rsplit(".", 1)[0] if "." in first.value else None
    return None


def _call_name(func: ast.expr) -> str:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return ""


def arrows_of(source: str, path: str) -> list[Arrow]:
    """Every import of a module's source (relative imports resolved against `path`)."""
    found = []
    for node in ast.walk(ast.parse(source, filename=path)):
        if isinstance(node, ast.Import):
            found += [Arrow(path, node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                package = _package_of(path)
                base = package[:len(package) - (node.level - 1)]
                module = ".".join(base + ([module] if module else []))
            found.append(Arrow(path, node.lineno, module, tuple(a.name for a in node.names)))
        elif isinstance(node, ast.Call):
            name = _call_name(node.func)
            if name in ("import_module", "__import__", "files") and node.args:
                target = _constant_name(node.args[0])
                if target and (name != "files" or target.split(".")[0] in OURS):
                    found.append(Arrow(path, node.lineno, target))
            elif isinstance(node.func, ast.Name) and f"{name}()" in FIRMWARE_FORBIDDEN_CALLS:
                found.append(Arrow(path, node.lineno, f"{name}()"))
    return found


def _emulating(path: str) -> bool:
    return any(path == p or (p.endswith("/") and path.startswith(p)) for p in EMULATING_TOOLS)


def violations(arrows: list[Arrow], *, exempt: set[tuple[str, str]] = frozenset()) -> list[str]:
    """The arrows that break the map, as "path:line: target: reason", except those that
    reach an exempted (path, module)."""
    bad = []
    for a in arrows:
        if any(a.path == p and a.reaches(t) for p, t in exempt):
            continue
        home = a.path.split("/")[0]
        reason = None
        if a.top in OURS and a.top != home:
            if a.top not in ALLOWED.get(home, set()):
                reason = f"{home} may not import {a.top}"
            elif home == "tools" and a.top == "drive_emulator" and not _emulating(a.path):
                reason = ("only the tools that start an emulated drive may import "
                          "drive_emulator (EMULATING_TOOLS)")
        if home == "firmware_py":
            if a.target in FIRMWARE_FORBIDDEN_CALLS:
                reason = f"firmware_py calls {a.target} (no files, no console)"
            elif any(a.reaches(m) for m in FIRMWARE_FORBIDDEN):
                reason = "firmware_py imports a bus, file, clock or thread module"
        if reason:
            bad.append(f"{a.path}:{a.line}: {a.target}: {reason}")
    return bad


def tree_arrows(root: Path = ROOT) -> list[Arrow]:
    arrows = []
    for package in OURS:
        for file in sorted((root / package).rglob("*.py")):
            path = file.relative_to(root).as_posix()
            arrows += arrows_of(file.read_text(encoding="utf-8"), path)
    return arrows


# ---- the tree --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def arrows() -> list[Arrow]:
    return tree_arrows()


@pytest.mark.parametrize("package", OURS)
def test_package_keeps_the_import_map(arrows, package):
    bad = violations([a for a in arrows if a.path.startswith(package + "/")], exempt=EXEMPT)
    assert not bad, "the import map is broken:\n" + "\n".join(bad)


def test_exemptions_name_arrows_that_still_exist(arrows):
    """An exemption whose arrow no longer happens must leave EXEMPT."""
    stale = sorted((p, t) for p, t in EXEMPT
                   if not any(a.path == p and a.reaches(t) for a in arrows))
    assert not stale, ("these exempted arrows no longer exist; remove them from "
                       f"EXEMPT: {stale}")


def test_exemptions_are_all_violations():
    """Every exempted arrow really breaks a rule (so an exemption cannot hide nothing)."""
    for path, target in EXEMPT:
        assert violations([Arrow(path, 1, target)]), (path, target)


def test_the_checker_reads_the_whole_tree(arrows):
    paths = {a.path for a in arrows}
    for expected in ("protocol/sdo.py", "firmware_py/autotuner.py", "drive_emulator/device.py",
                     "tools/cli.py", "tools/commands/demo.py"):
        assert expected in paths
    # an import inside a function body is seen: demo.run_scenario starts the emulator
    assert any(a.path == "tools/commands/demo.py" and a.target == "drive_emulator"
               for a in arrows)


# ---- the checker on fake modules that break each rule -----------------------------------
def _check(path: str, source: str) -> list[str]:
    return violations(arrows_of(source, path))


@pytest.mark.parametrize("path, source", [
    ("protocol/fake.py", "import tools.cli\n"),
    ("protocol/fake.py", "def f():\n    from firmware_py.autotuner import AutoTuner\n"),
    ("protocol/fake.py", "from drive_emulator import DriveEmulator\n"),
    ("protocol/fake.py", "from numerics.expm import expm\n"),
    ("firmware_py/fake.py", "from drive_emulator.plant import Plant\n"),
    ("firmware_py/fake.py", "import tables\n"),
    ("firmware_py/fake.py", "from protocol.od import ObjectDictionary\n"),
    ("firmware_py/fake.py", "import time\n"),
    ("firmware_py/fake.py", "def cycle():\n    from time import perf_counter\n"),
    ("firmware_py/fake.py", "import threading\n"),
    ("firmware_py/fake.py", "from concurrent.futures import ThreadPoolExecutor\n"),
    ("firmware_py/fake.py", "import can\n"),
    ("firmware_py/fake.py", "import socket\n"),
    ("firmware_py/fake.py", "import os.path\n"),
    ("firmware_py/fake.py", "from pathlib import Path\n"),
    ("firmware_py/fake.py", "from importlib import resources\n"),
    ("firmware_py/fake.py", "import logging\n"),
    ("firmware_py/fake.py", "def load(p):\n    return open(p).read()\n"),
    ("firmware_py/fake.py", "def cycle():\n    print('x')\n"),
    ("firmware_py/fake.py", "import importlib\nimportlib.import_module('tools.cli')\n"),
    ("drive_emulator/fake.py", "from firmware_py.autotuner import AutoTuner\n"),
    ("drive_emulator/fake.py", "def f():\n    import tools.session.loop\n"),
    ("drive_emulator/fake.py", "from tables import stiffness\n"),
    ("tools/links/fake.py", "from drive_emulator.log import LogRecord\n"),
    ("tools/session/fake.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from drive_emulator.plant import Plant\n"),
    ("tools/session/fake.py", "import importlib\nimportlib.import_module('drive_emulator')\n"),
    ("tools/commands/tune.py", "from drive_emulator import DriveEmulator\n"),
    ("numerics/fake.py", "from protocol.od import ObjectDictionary\n"),
    ("numerics/fake.py", "import drive_emulator.dynamics\n"),
    ("tables/fake.py", "import firmware_py\n"),
])
def test_checker_finds_a_broken_arrow(path, source):
    assert _check(path, source), f"{path} with {source!r} should break the map"


@pytest.mark.parametrize("path, source", [
    ("protocol/fake.py", "import construct as cs\nfrom protocol.errors import ProtocolError\n"),
    ("protocol/sub/fake.py", "from .. import errors\nfrom . import x\n"),
    ("firmware_py/fake.py", "import math\nfrom array import array\nimport numpy as np\n"
                            "from firmware_py.errors import TunerError\n"),
    ("firmware_py/fake.py", "from .errors import TunerError\n"),
    ("drive_emulator/fake.py", "from protocol.sdo import SdoServer\nimport numerics.expm\n"
                               "from .log import LogRecord\nimport can\nimport threading\n"),
    ("tools/commands/demo.py", "def run():\n    from drive_emulator import DriveEmulator\n"),
    ("tools/commands/emulate.py", "from drive_emulator.plant import Plant\n"),
    ("tools/bench/fake.py", "from drive_emulator import DriveEmulator\n"),
    ("tools/emulated/fake.py", "import drive_emulator.axis\n"),
    ("tools/session/fake.py", "from firmware_py.autotuner import AutoTuner\nimport protocol\n"
                              "import tables\nimport numerics\nfrom tools import errors\n"),
    ("numerics/fake.py", "import numpy as np\nfrom numerics import expm\n"),
])
def test_checker_accepts_an_arrow_on_the_map(path, source):
    assert _check(path, source) == []


def test_relative_imports_resolve_to_the_package():
    [a] = arrows_of("from ..log import LogRecord\n", "drive_emulator/sub/fake.py")
    assert a.target == "drive_emulator.log"
    [b] = arrows_of("from . import errors\n", "protocol/__init__.py")
    assert (b.target, b.names) == ("protocol", ("errors",))
