"""Stiffness tables: loader errors, piecewise-linear lookup, inverse lookup, packaged table."""

import fnmatch
import math
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from firmware_py.errors import TableError
from firmware_py.tables import POS_GAIN, SPD_GAIN, SPD_INT, TRQ_FILT, StiffnessTable
from tools.stiffness import table_from_csv

HEADER = "level,pos_gain_per_s,spd_gain_hz,spd_int_ms,trq_filt_ms\n"
# a small hand-made table with uneven level spacing
SMALL = HEADER + "1,10,20,100,2.0\n3,20,40,60,1.0\n7,40,100,20,0.4\n"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "t.csv"
    path.write_text(text)
    return path


def test_lookup_exact_at_breakpoints(tmp_path):
    t = table_from_csv(write(tmp_path, "# source: hand-made\n" + SMALL))
    assert t.levels == (1.0, 3.0, 7.0)
    assert t.lookup(1) == (10.0, 20.0, 100.0, 2.0)
    assert t.lookup(3) == (20.0, 40.0, 60.0, 1.0)
    assert t.lookup(7) == (40.0, 100.0, 20.0, 0.4)


def test_lookup_linear_between_breakpoints(tmp_path):
    t = table_from_csv(write(tmp_path, SMALL))
    # level 2 is halfway between 1 and 3; level 4 is a quarter of the way from 3 to 7
    assert t.lookup(2) == pytest.approx((15.0, 30.0, 80.0, 1.5))
    assert t.lookup(4) == pytest.approx((25.0, 55.0, 50.0, 0.85))
    assert t.value(SPD_GAIN, 6.0) == pytest.approx(85.0)


def test_lookup_clamps_outside_the_table(tmp_path):
    t = table_from_csv(write(tmp_path, SMALL))
    assert t.lookup(-5) == (10.0, 20.0, 100.0, 2.0)
    assert t.lookup(99) == (40.0, 100.0, 20.0, 0.4)


def test_inverse_lookup_gives_fractional_level_and_clamps(tmp_path):
    t = table_from_csv(write(tmp_path, SMALL))
    assert t.level_of_spd_gain(40.0) == 3.0
    assert t.level_of_spd_gain(30.0) == pytest.approx(2.0)
    assert t.level_of_spd_gain(70.0) == pytest.approx(5.0)
    assert t.level_of_spd_gain(1.0) == 1.0
    assert t.level_of_spd_gain(500.0) == 7.0


def test_extra_columns_and_column_order_are_accepted(tmp_path):
    text = ("note,trq_filt_ms,level,spd_int_ms,spd_gain_hz,pos_gain_per_s\n"
            "a,2.0,1,100,20,10\nb,1.0,3,60,40,20\n")
    t = table_from_csv(write(tmp_path, text))
    assert t.lookup(3) == (20.0, 40.0, 60.0, 1.0)


def test_unsorted_levels_raise_clear_error(tmp_path):
    text = HEADER + "3,20,40,60,1.0\n1,10,20,100,2.0\n"
    with pytest.raises(TableError, match=r"line 3: levels must be strictly increasing.*sort"):
        table_from_csv(write(tmp_path, text))


def test_duplicate_level_raises(tmp_path):
    text = HEADER + "1,10,20,100,2.0\n1,20,40,60,1.0\n"
    with pytest.raises(TableError, match="strictly increasing"):
        table_from_csv(write(tmp_path, text))


@pytest.mark.parametrize("row2, column", [
    ("2,5,40,60,1.0", "pos_gain_per_s"),     # position gain falls
    ("2,20,20,60,1.0", "spd_gain_hz"),       # velocity gain flat: inverse not unique
    ("2,20,40,120,1.0", "spd_int_ms"),       # integral time rises
    ("2,20,40,60,3.0", "trq_filt_ms"),       # torque filter rises
])
def test_non_monotone_column_raises_naming_column(tmp_path, row2, column):
    text = HEADER + "1,10,20,100,2.0\n" + row2 + "\n"
    with pytest.raises(TableError, match=f"line 3: column {column} must"):
        table_from_csv(write(tmp_path, text))


def test_missing_column_raises_naming_it(tmp_path):
    text = "level,pos_gain_per_s,spd_gain_hz,spd_int_ms\n1,10,20,100\n2,20,40,60\n"
    with pytest.raises(TableError, match="missing column.*trq_filt_ms"):
        table_from_csv(write(tmp_path, text))


@pytest.mark.parametrize("bad", ["0", "-1.0", "nan", "inf"])
def test_non_positive_or_non_finite_value_raises(tmp_path, bad):
    text = HEADER + f"1,10,20,100,{bad}\n2,20,40,60,1.0\n"
    with pytest.raises(TableError, match="line 2: column trq_filt_ms must be a finite number > 0"):
        table_from_csv(write(tmp_path, text))


def test_non_number_and_short_row_raise(tmp_path):
    with pytest.raises(TableError, match="'fast' is not a number"):
        table_from_csv(write(tmp_path, HEADER + "1,10,fast,100,2\n2,20,40,60,1\n"))
    with pytest.raises(TableError, match="no value for column trq_filt_ms"):
        table_from_csv(write(tmp_path, HEADER + "1,10,20,100\n2,20,40,60,1\n"))


def test_missing_file_and_single_row_raise(tmp_path):
    with pytest.raises(TableError, match="cannot read"):
        table_from_csv(tmp_path / "absent.csv")
    with pytest.raises(TableError, match="at least 2 rows"):
        table_from_csv(write(tmp_path, HEADER + "1,10,20,100,2\n"))


# ---- the packaged 400 W table ---------------------------------------------------------------

def test_default_table_has_levels_1_to_20(table):
    assert table.levels == tuple(float(r) for r in range(1, 21))


def test_default_table_obeys_published_rules(table):
    """The rules of servo_tuning_facts.md, checked row by row from the formulas."""
    for level, kp, kv, ti, tf in table.rows:
        assert ti >= 4000.0 / (2 * math.pi * kv), level           # Yaskawa integral rule
        assert tf <= 1000.0 / (2 * math.pi * kv * 4), level       # Yaskawa torque filter rule
        assert kp / (2 * math.pi) < kv / 4, level                 # Delta: fp < fv / 4
    # Yaskawa ranges: the low-rigidity end sits in 10-20 Hz, Ti 50-120 ms
    assert 10.0 <= table.value(SPD_GAIN, 1) <= 20.0
    assert 50.0 <= table.value(SPD_INT, 1) <= 120.0


def test_default_table_holds_paper_factory_defaults_at_level_10(table):
    # Karakaya et al. Table 2: 50 /s, 75 Hz, 50 ms, torque filter 5 (0.1 ms units)
    assert table.lookup(10) == (50.0, 75.0, 50.0, 0.5)
    assert table.level_of_spd_gain(75.0) == 10.0


def test_default_table_header_names_sources():
    text = resources.files("tables").joinpath("stiffness_400w.csv").read_text()
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    for source in ("Yaskawa", "Delta", "Panasonic", "Karakaya et al.", "Table 2", "eq. 9"):
        assert source in header


def test_default_table_is_package_data():
    """The CSV is a resource of the `tables` package and pyproject ships it as package data."""
    assert resources.files("tables").joinpath("stiffness_400w.csv").is_file()
    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["tables"]
    assert any(fnmatch.fnmatch("stiffness_400w.csv", p) for p in patterns)
    include = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    assert any(fnmatch.fnmatch("tables", p) for p in include)


def test_setuptools_build_copies_the_table_into_the_package(tmp_path):
    """Build the packages (setuptools build_py, as a wheel build does) from a copy of the
    project with pyproject's [tool.setuptools] package settings and check the CSV lands
    inside the built `tables` package.

    The settings are handed to setup() rather than read from pyproject.toml: the test's
    setuptools is the virtualenv's (65.5 from `python -m venv`), older than the PEP 639
    `license` string the project's metadata needs setuptools >= 77 for. The wheel itself is
    built with the declared build backend by .ci/wheel-check.sh."""
    import json
    import shutil
    import subprocess
    import sys

    root = Path(__file__).parents[2]
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    settings = pyproject["tool"]["setuptools"]
    src = tmp_path / "src"
    src.mkdir()
    for pattern in settings["packages"]["find"]["include"]:
        package = pattern.rstrip("*")
        if not (root / package).is_dir():
            continue
        shutil.copytree(root / package, src / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    setup = ("import json, sys; from setuptools import find_packages, setup; "
             "setup(name='servotune', version='0', packages=find_packages(include=sys.argv[1]"
             ".split(',')), package_data=json.loads(sys.argv[2]), script_args=sys.argv[3:])")
    out = tmp_path / "lib"
    proc = subprocess.run(
        [sys.executable, "-c", setup, ",".join(settings["packages"]["find"]["include"]),
         json.dumps(settings["package-data"]), "-q", "build_py", "--build-lib", str(out)],
        cwd=src, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    built = out / "tables" / "stiffness_400w.csv"
    assert built.read_text() == (root / "tables" / "stiffness_400w.csv").read_text()
