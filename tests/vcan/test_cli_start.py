"""The command line starts light: registering every subcommand imports no heavy module.

Inside the VM each ``servotune`` start cost 20-110 s because registering the parsers imported
the emulator, the session, matplotlib and numpy (docs/vcan.md). The subcommand modules now
import those inside the functions that use them; the few constants a parser needs for its
choices are written out in the command module, and these tests pin them to their sources.
Not marked ``vcan``: they run in the normal suite, on any host.
"""

from __future__ import annotations

import json
import subprocess
import sys

from tests.vcan.conftest import ROOT

# Modules that a bare `servotune --help` must not load (each is seconds in the guest).
HEAVY = ("numpy", "matplotlib", "drive_emulator", "firmware_py", "tools.session.loop",
         "tools.session.runner", "tools.session.report", "tools.logs.trace", "tools.logs.table", "protocol.eds",
         "canopen")


def _modules_after(code: str) -> set[str]:
    """sys.modules after running code in a fresh interpreter (this process has them all)."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          cwd=ROOT, timeout=120, check=True)
    return set(json.loads(proc.stdout.splitlines()[-1]))


def test_build_parser_with_every_subcommand_imports_no_heavy_module():
    loaded = _modules_after("from tools.cli import build_parser\nbuild_parser()")
    assert "tools.commands.tune" in loaded and "tools.commands.emulate" in loaded   # it did register
    heavy = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in HEAVY))
    assert heavy == []


def test_optimum_defaults_match_the_search():
    from tools.commands import optimum as command
    from tools.emulated import optimum as search
    for name in ("DEFAULT_BUDGET", "DEFAULT_WINDOW_S", "DEFAULT_SETTLE_S", "DEFAULT_REPORT_S"):
        assert getattr(command, name) == getattr(search, name), name


def test_emulate_timing_choices_match_the_device():
    from drive_emulator.device import TIMING_MODES as device_modes
    from tools.commands.emulate import TIMING_MODES
    assert TIMING_MODES == device_modes


def test_tune_trace_formats_match_the_runner():
    from tools.commands.tune import TRACE_FORMATS
    from tools.session.runner import TRACE_FORMATS as runner_formats
    assert TRACE_FORMATS == runner_formats


def test_export_formats_and_trace_suffixes_match_their_modules():
    from tools.commands.export import FORMATS, TRACE_SUFFIXES
    from tools.logs.table import FORMATS as table_formats
    from tools.logs.trace import TRACE_SUFFIXES as trace_suffixes
    assert FORMATS == table_formats
    assert TRACE_SUFFIXES == trace_suffixes
