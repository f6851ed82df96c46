"""Everything a user typed is checked before the bus is touched, and a failed connect litters
nothing: no session folder, no stub trace (issue 14 item 19)."""

from __future__ import annotations

import socket
import time
import uuid

import pytest

from tools.cli import main

pytestmark = pytest.mark.timeout(60)


def _nobody() -> list[str]:
    return ["--interface", "virtual", "--channel", f"nobody-{uuid.uuid4().hex}", "--node-id", "1"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_failed_canopen_connect_leaves_no_session_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["tune", *_nobody(), "--lockstep"])
    assert code == 1, capsys.readouterr().err
    assert not (tmp_path / "servotune_out").exists()
    code = main(["tune", *_nobody(), "--out", str(tmp_path / "named")])
    assert code == 1
    assert not (tmp_path / "named").exists()


def test_a_failed_modbus_connect_leaves_no_session_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["tune", "--transport", "modbus", "--port", str(_free_port())])
    assert code == 1, capsys.readouterr().err
    assert not (tmp_path / "servotune_out").exists()


def test_a_tuner_range_error_is_found_before_connecting(tmp_path, capsys):
    t0 = time.monotonic()
    code = main(["tune", *_nobody(), "--tuner", "moving_average_n=0", "--out",
                 str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "moving_average_n" in err
    assert "no answer" not in err
    assert time.monotonic() - t0 < 1.0        # no SDO timeout was waited for
    assert not (tmp_path / "s").exists()


def test_a_typo_in_a_profiles_tuner_section_names_file_section_and_field(tmp_path, capsys):
    from importlib import resources

    text = resources.files("tools.profiles").joinpath("emulated_drive.toml").read_text()
    profile = tmp_path / "mydrive.toml"
    profile.write_text(text.replace("zcr_deadband = 3.0", "zcr_deadbnd = 3.0"))
    code = main(["tune", *_nobody(), "--profile", str(profile), "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "mydrive.toml" in err and "[tuner]" in err and "zcr_deadbnd" in err
    assert "TypeError" not in err and "unexpected keyword" not in err
    assert not (tmp_path / "s").exists()
