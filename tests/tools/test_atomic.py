"""Atomic output: an interrupted write leaves the old file (or nothing), never half a file."""

import pytest

from tools.logs.atomic import atomic_output, atomic_write_text


def test_interrupted_write_leaves_previous_content_and_no_temp_file(tmp_path):
    target = tmp_path / "out.csv"
    atomic_write_text(target, "old complete content\n")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(target) as fh:
            fh.write("half of the new ")
            raise KeyboardInterrupt
    assert target.read_text() == "old complete content\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]


def test_interrupted_first_write_leaves_no_file(tmp_path):
    target = tmp_path / "new.csv"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as fh:
            fh.write("partial")
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
