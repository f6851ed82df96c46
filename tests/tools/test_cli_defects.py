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


# ---- item 15: tracebacks -> one line, nothing half-written ----------------------------------

def test_emulate_modbus_on_a_port_in_use_is_one_line_exit_2(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = main(["emulate", "--interface", "virtual", "--channel",
                     f"busy-{uuid.uuid4().hex}", "--node-id", "1", "--timing", "sync",
                     "--modbus", f"127.0.0.1:{port}"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "emulate")
    assert str(port) in line


def test_export_to_a_folder_that_refuses_files_is_one_line_exit_2(tmp_path, capsys):
    src = _session_folder(tmp_path)
    code = main(["export", str(src), "-o", "/sys/servotune-x.csv"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert "/sys" in line


def test_export_below_a_file_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    src = _session_folder(tmp_path)
    blocker = tmp_path / "somefile"
    blocker.write_text("not a folder\n")
    for target in (blocker / "x.csv", blocker / "deeper" / "x.csv"):
        code = main(["export", str(src), "-o", str(target)])
        assert code == 2
        line = _one_error_line(capsys.readouterr().err, "export")
        assert str(blocker) in line and "not a folder" in line
    assert blocker.read_text() == "not a folder\n"


def test_export_with_a_plot_that_cannot_be_written_writes_no_table(tmp_path, capsys):
    src = _session_folder(tmp_path)
    out = tmp_path / "out.csv"
    code = main(["export", str(src), "-o", str(out), "--plot", "/sys/servotune-p.png"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert "/sys" in line
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["session"]


# ---- item 16: short bus options everywhere, and every README command line parses -------------

def test_emulate_takes_the_short_bus_options_of_the_readme():
    args = build_parser().parse_args(["emulate", "-i", "socketcan", "-c", "vcan0", "-n", "1"])
    assert (args.interface, args.channel, args.node_id) == ("socketcan", "vcan0", 1)


@pytest.mark.parametrize("command", ["tune", "emulate", "export", "identify", "validate", "eds"])
def test_every_command_with_a_node_id_takes_n(command):
    parser = build_parser()
    sub = _subparsers(parser)[command]
    opts = sub._option_string_actions
    assert opts["-n"] is opts["--node-id"]
    if "--interface" in opts:
        assert opts["-i"] is opts["--interface"] and opts["-c"] is opts["--channel"]


def _subparsers(parser) -> dict:
    import argparse
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


def _readme_command_lines() -> list[str]:
    """Every `servotune ...` command line of README.md: in shell blocks, after a `$ ` prompt,
    and in inline code spans; comments and shell around it stripped."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found: list[str] = []

    def take(line: str) -> None:
        line = line.replace('"$(command -v servotune)"', "servotune")
        line = re.sub(r"(^|\s)#.*$", "", line)           # a shell comment
        m = re.search(r"(?:^|[\s&;]|\.\.\.)(servotune\s.*)$", line)
        if m:
            cmd = re.split(r"\s(?:&&|\|\|?|;|>|&)\s?", m.group(1))[0]
            found.append(cmd.strip())

    in_block, shell = False, False
    pending = ""
    for raw in text.splitlines():
        if raw.lstrip().startswith("```"):
            in_block = not in_block
            shell = in_block and raw.strip()[3:] in ("sh", "bash", "shell", "console")
            continue
        if in_block:
            line = pending + raw.strip()
            if line.endswith("\\"):
                pending = line[:-1] + " "
                continue
            pending = ""
            if shell:
                take(line)
            elif line.startswith("$ "):
                take(line[2:])
        else:
            for span in re.findall(r"`([^`]+)`", raw):
                if span.startswith("servotune "):
                    take(span)
    return found


def test_readme_command_lines_are_found():
    lines = _readme_command_lines()
    assert "servotune emulate -i socketcan -c vcan0 -n 1 --timing realtime --plant " \
           "drive_emulator/zhao_plant.toml" in lines
    assert "servotune export bus.log -o log.csv --plot log.png" in lines
    assert len(lines) >= 20


def test_every_servotune_command_line_in_the_readme_parses():
    parser = build_parser()
    subs = _subparsers(parser)
    bad = []
    for line in _readme_command_lines():
        argv = [a for a in shlex.split(line)[1:] if a != "..."]
        if len(argv) == 1:   # the name of a command, in prose or a heading
            if argv[0] not in subs:
                bad.append(f"{line}: no such command")
            continue
        if "[" in line:   # a synopsis: every option it names is one of the command's
            unknown = [a for a in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", " ".join(argv[1:]))
                       if a not in subs[argv[0]]._option_string_actions]
            if unknown:
                bad.append(f"{line}: unknown {unknown}")
            continue
        err = io.StringIO()
        try:
            from contextlib import redirect_stderr
            with redirect_stderr(err), redirect_stdout(io.StringIO()):
                args = parser.parse_args(argv)
        except SystemExit as exc:
            if exc.code != 0:
                bad.append(f"{line}: {err.getvalue().strip().splitlines()[-1]}")
            continue
        if getattr(args, "func", None) is None:
            bad.append(f"{line}: no command")
    assert bad == []


# ---- item 17: which nodes a trace holds -----------------------------------------------------

def test_export_of_a_trace_for_another_node_names_the_nodes_it_holds(tmp_path, capsys):
    trace = _record_session(tmp_path, ".log")
    code = main(["export", str(trace), "--node-id", "1", "-o", str(tmp_path / "x.csv")])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert "node 1" in line
    assert f"node {TRACE_NODE}" in line
    assert "record the whole session" not in line
    assert not (tmp_path / "x.csv").exists()


def test_a_trace_with_the_logs_of_two_nodes_needs_a_node_id(tmp_path, capsys):
    from tools.logs.trace import TraceError, log_from_trace

    five = _record_session(tmp_path, ".log").read_text()
    # the same transfers as node 3: SDO request 0x603, response 0x583
    three = re.sub(r" 6(05)#", " 603#", re.sub(r" 5(85)#", " 583#", five))
    assert three != five
    both = tmp_path / "both.log"
    both.write_text(five + three)
    with pytest.raises(TraceError, match="nodes 3, 5; choose one with --node-id"):
        log_from_trace(both)
    assert list(log_from_trace(both, 3)["seq"]) == list(range(230))
    assert list(log_from_trace(both, TRACE_NODE)["seq"]) == list(range(230))
    assert main(["export", str(both), "-o", str(tmp_path / "both.csv")]) == 2
    assert "--node-id" in _one_error_line(capsys.readouterr().err, "export")


# ---- item 18: the export plot is titled for what it is --------------------------------------

def test_export_plot_is_titled_for_the_whole_log_not_before(tmp_path, monkeypatch):
    from tools.session import plots

    titles = []
    real_save = plots._save

    def spy(fig, path):
        titles.extend(ax.get_title() for ax in fig.axes)
        real_save(fig, path)

    monkeypatch.setattr(plots, "_save", spy)
    src = _session_folder(tmp_path, n=40)
    png = tmp_path / "p.png"
    assert main(["export", str(src), "-o", str(tmp_path / "x.csv"), "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(titles) == 1
    assert "before" not in titles[0] and "starting" not in titles[0]
    assert "100..139" in titles[0] and "40 records" in titles[0]


# ---- item 20: tune --quiet still says where and how it ended ---------------------------------

def test_tune_quiet_prints_the_folder_and_the_final_status(tmp_path, capsys):
    from drive_emulator import DriveEmulator
    from drive_emulator.plant import Plant

    channel = f"quiet-{uuid.uuid4().hex}"
    drive_bus = can.Bus(interface="virtual", channel=channel)
    emulator = DriveEmulator(drive_bus, node_id=1, plant=Plant.default(), timing="sync", seed=1)
    emulator.start()
    out = tmp_path / "s"
    try:
        code = main(["tune", "--method", "paper", "-i", "virtual", "-c", channel, "-n", "1", "--lockstep",
                     "--window", "50", "--max-windows", "1", "--quiet", "--out", str(out)])
    finally:
        emulator.stop()
        drive_bus.shutdown()
    assert code == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    lines = captured.out.strip().splitlines()
    assert len(lines) == 2, captured.out
    assert "status max_windows" in lines[0]
    assert lines[1] == f"session folder: {out}"


# ---- item 21a: help texts and hints -----------------------------------------------------------

def _help(*argv: str) -> str:
    buf = io.StringIO()
    with redirect_stdout(buf), pytest.raises(SystemExit) as info:
        build_parser().parse_args([*argv, "--help"])
    assert info.value.code == 0
    return buf.getvalue()


def test_no_help_shows_a_doubled_percent_sign():
    for name in _subparsers(build_parser()):
        assert "%%" not in _help(name), name
    assert "2 % settling time" in " ".join(_help("validate").split())


@pytest.mark.parametrize("command,prefix", [("tune", "tune"), ("demo", "demo"),
                                            ("identify", "identify")])
def test_out_help_names_the_folder_the_command_makes(command, prefix):
    from tools.session.runner import default_out_dir

    text = " ".join(_help(command).split())
    m = re.search(r"--out OUT .*?\(default: (servotune_out/\S+?)\)", text)
    assert m, text
    pattern = re.escape(m.group(1)).replace(re.escape("<timestamp>"), r"\d{8}-\d{6}")
    assert re.fullmatch(pattern, str(default_out_dir(prefix))), m.group(1)


def test_help_references_point_to_existing_readme_sections_and_docs():
    headings = {re.sub(r"[`#]", "", ln).strip() for ln in
                (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
                if ln.startswith("#")}
    for name in _subparsers(build_parser()):
        text = " ".join(_help(name).split())
        for section in re.findall(r"README '([^']+)'", text):
            assert section in headings, (name, section)
        for doc in re.findall(r"(docs/[\w.-]+\.md)", text):
            assert (ROOT / doc).is_file(), (name, doc)
    assert "docs/tuner.md" in " ".join(_help("tune").split())


def test_parquet_hint_names_the_install_command_of_the_readme(tmp_path, monkeypatch):
    readme = " ".join((ROOT / "README.md").read_text(encoding="utf-8").split())
    commands = set(re.findall(r"`(pip install [^`]*\[parquet\][^`]*)`", readme))
    assert commands
    monkeypatch.setitem(sys.modules, "pyarrow", None)   # import pyarrow -> ImportError
    with pytest.raises(LogTableError) as info:
        write_table(tmp_path / "x.parquet", {c: np.zeros(1) for c in COLUMNS}, "parquet")
    assert any(c in str(info.value) for c in commands), (str(info.value), commands)
    assert not (tmp_path / "x.parquet").exists()


# ---- item 21b: files, ports and suffixes ---------------------------------------------------

@pytest.mark.parametrize("content,what", [
    ("[motor\nx = 1\n", "not valid TOML"),
    ("[motor]\nrated_torque_nm = -1\n", "motor.rated_torque_nm"),
    ("[motor]\nnosuchkey = 1\n", "motor.nosuchkey"),
])
@pytest.mark.parametrize("command", [
    ["emulate", "--interface", "virtual", "--channel", "plantfile", "--node-id", "1"],
    ["demo", "--scenario", "constant"],
    ["demo", "--scenario", "identify"],
])
def test_plant_file_errors_name_the_file_once(tmp_path, capsys, content, what, command):
    plant = tmp_path / "syntax.toml"
    plant.write_text(content)
    code = main([*command, "--plant", str(plant), *(["--out", str(tmp_path / "o")]
                                                     if command[0] == "demo" else [])])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, command[0])
    assert line.count(str(plant)) == 1, line
    assert what in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("port", ["0", "70000", "-1", "x"])
def test_tune_port_outside_1_65535_is_refused_by_the_parser(port, capsys):
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["tune", "--transport", "modbus", "--port", port])
    assert info.value.code == 2
    assert "1..65535" in capsys.readouterr().err


def test_tune_over_modbus_with_nobody_listening_prints_only_the_clean_line(tmp_path):
    port = _free_port()
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "tune", "--transport", "modbus", "--port", str(port),
         "--out", str(tmp_path / "s")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    line = _one_error_line(proc.stderr, "tune")
    assert f"127.0.0.1:{port}" in line


@pytest.mark.parametrize("name", ["x.xlsx", "x.txt", "x.CSVX"])
def test_export_to_an_unknown_suffix_is_refused_naming_the_formats(tmp_path, capsys, name):
    src = _session_folder(tmp_path)
    out = tmp_path / name
    assert main(["export", str(src), "-o", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err, "export")
    assert all(f in line for f in (".csv", ".parquet", ".jsonl"))
    assert not out.exists()


def test_export_with_an_explicit_format_writes_that_format_to_any_name(tmp_path):
    src = _session_folder(tmp_path, n=3)
    out = tmp_path / "x.txt"
    assert main(["export", str(src), "-o", str(out), "--format", "jsonl"]) == 0
    assert len(out.read_text().splitlines()) == 3


# ---- item 21c: no CAN in the kernel, --version, a bare servotune ---------------------------

def test_emulate_on_a_kernel_without_can_says_so(monkeypatch, capsys):
    def no_can(**kwargs):
        raise OSError(errno.EAFNOSUPPORT, os.strerror(errno.EAFNOSUPPORT))

    monkeypatch.setattr(can, "Bus", no_can)
    code = main(["emulate", "-i", "socketcan", "-c", "vcan0", "-n", "1"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err, "emulate")
    assert "no CAN support" in line
    assert "servotune vcan-up" in line and "docs/vcan.md" in line


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == \
        f"servotune {importlib.metadata.version('servotune')}"


def test_bare_servotune_prints_the_help_and_exits_2(capsys):
    assert main([]) == 2
    err = capsys.readouterr().err
    assert "usage: servotune" in err and "COMMAND" in err
