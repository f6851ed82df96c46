"""The command-line defects a new user hits: each test replays what the user typed.

Every failure here must be one line on stderr, a non-zero exit, no traceback, and no file left
behind that the command did not finish.
"""

from __future__ import annotations

import errno
import importlib.metadata
import io
import os
import re
import shlex
import socket
import subprocess
import sys
import uuid
from contextlib import redirect_stdout
from pathlib import Path

import can
import numpy as np
import pytest

from tests.tools.test_trace_export import NODE as TRACE_NODE
from tests.tools.test_trace_export import _record_session
from tools.cli import build_parser, main
from tools.commands.tune import parse_tuner_overrides
from tools.errors import UserError
from tools.logs.table import COLUMNS, LogTableError, write_table

ROOT = Path(__file__).resolve().parents[2]


def _session_folder(tmp_path: Path, n: int = 40) -> Path:
    """A folder with a log.csv of n records (what `export FOLDER` reads)."""
    folder = tmp_path / "session"
    seq = np.arange(n)
    cols = {c: seq * 0.5 for c in COLUMNS}
    cols["seq"] = seq + 100
    cols["cmd_vel_mm_s"] = np.full(n, 400.0)
    write_table(folder / "log.csv", cols, "csv")
    return folder


def _one_error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"servotune {command}: "), err
    assert "Traceback" not in err
    return lines[0]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- item 14: --tuner booleans ---------------------------------------------------------------

@pytest.mark.parametrize("text,value", [("false", False), ("False", False), ("0", False),
                                        ("no", False), ("off", False), ("true", True),
                                        ("TRUE", True), ("1", True), ("yes", True),
                                        ("on", True)])
def test_tuner_override_boolean_words_give_that_boolean(text, value):
    assert parse_tuner_overrides([f"osc_inertia_update={text}"]) == {"osc_inertia_update": value}
    assert parse_tuner_overrides([f"inertia_first={text}"]) == {"inertia_first": value}


@pytest.mark.parametrize("text", ["maybe", "", "2", "tru", "-1"])
def test_tuner_override_boolean_other_words_are_refused_naming_field_and_words(text):
    with pytest.raises(UserError) as info:
        parse_tuner_overrides([f"inertia_first={text}"])
    msg = str(info.value)
    assert "inertia_first" in msg and "true" in msg and "false" in msg


def test_tune_with_a_bad_tuner_boolean_exits_2_before_touching_the_bus(tmp_path, capsys):
    code = main(["tune", "--interface", "virtual", "--channel", f"nobody-{uuid.uuid4().hex}",
                 "--tuner", "inertia_first=maybe", "--out", str(tmp_path / "s")])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "tune")
    assert "inertia_first" in line and "maybe" in line
