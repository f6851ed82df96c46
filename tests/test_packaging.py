"""What the wheel ships, checked without building it (the build is .ci/wheel-check.sh).

pyproject's package settings must cover every package and every data file of the source, and
the wheel checker the CI stage runs (.ci/wheel_contents.py) must find a wheel that lacks one.
"""

from __future__ import annotations

import argparse
import fnmatch
import importlib.util
import re
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
SETTINGS = PYPROJECT["tool"]["setuptools"]


def _load_checker():
    spec = importlib.util.spec_from_file_location("wheel_contents", ROOT / ".ci/wheel_contents.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


checker = _load_checker()


def _dotted(package: str) -> str:
    return package.replace("/", ".")


def test_packages_find_includes_every_package_of_the_source():
    include = SETTINGS["packages"]["find"]["include"]
    packages = checker.source_packages(ROOT)
    assert "tools/commands" in packages and "tables" in packages
    missing = [p for p in packages if not any(fnmatch.fnmatch(_dotted(p), i) for i in include)]
    assert not missing, f"not in [tool.setuptools.packages.find] include: {missing}"


def test_package_data_covers_every_data_file_of_every_package():
    """A non-Python file in a package folder is shipped, or the wheel would lack it."""
    data = SETTINGS["package-data"]
    unshipped = []
    for package in checker.source_packages(ROOT):
        patterns = data.get(_dotted(package), [])
        for f in sorted((ROOT / package).iterdir()):
            if f.is_file() and f.suffix not in (".py", ".pyc"):
                if not any(fnmatch.fnmatch(f.name, p) for p in patterns):
                    unshipped.append(f.relative_to(ROOT).as_posix())
    assert not unshipped, f"files no [tool.setuptools.package-data] pattern ships: {unshipped}"


def test_checker_data_globs_are_package_data():
    for glob in checker.PACKAGE_DATA:
        folder, pattern = glob.rsplit("/", 1)
        assert pattern in SETTINGS["package-data"][_dotted(folder)], glob


def test_build_system_supports_the_license_expression():
    """`license = "MIT"` (PEP 639) needs setuptools >= 77; a table form is deprecated there."""
    assert isinstance(PYPROJECT["project"]["license"], str)
    [req] = [r for r in PYPROJECT["build-system"]["requires"] if r.startswith("setuptools")]
    assert int(re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", req).group(1)) >= 77


def test_wheel_stage_expects_exactly_the_cli_subcommands():
    from tools.cli import build_parser

    script = (ROOT / ".ci/wheel-check.sh").read_text(encoding="utf-8")
    expected = re.search(r"^EXPECTED=\(([^)]*)\)", script, re.M).group(1).split()
    [sub] = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert sorted(expected) == sorted(sub.choices)


# ---- the checker on fake wheels -------------------------------------------------------------
def _fake_wheel(path: Path, names) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name in names:
            z.writestr(name, "")
        z.writestr("servotune-0.1.0.dist-info/entry_points.txt",
                   "[console_scripts]\nservotune = tools.cli:main\n")
    return path


@pytest.fixture
def complete():
    return sorted(checker.expected_files(ROOT))


def test_checker_accepts_a_wheel_with_everything(tmp_path, complete):
    assert checker.problems(_fake_wheel(tmp_path / "ok.whl", complete), ROOT) == []


@pytest.mark.parametrize("lost", ["tables/stiffness_400w.csv", "tools/profiles/emulated_drive.toml",
                                  "drive_emulator/default_plant.toml", "tools/model/__init__.py",
                                  "tools/commands/demo.py"])
def test_checker_names_a_file_the_wheel_lacks(tmp_path, complete, lost):
    wheel = _fake_wheel(tmp_path / "lacks.whl", [n for n in complete if n != lost])
    assert checker.problems(wheel, ROOT) == [f"lacks.whl lacks {lost}"]


def test_checker_names_a_file_outside_our_packages(tmp_path, complete):
    wheel = _fake_wheel(tmp_path / "extra.whl", complete + ["tests/conftest.py"])
    [problem] = checker.problems(wheel, ROOT)
    assert "tests/conftest.py" in problem


def test_checker_sees_a_new_package_the_include_list_forgot(tmp_path, complete):
    """A new top-level package (numerics, say) is expected in the wheel as soon as it exists."""
    src = tmp_path / "src"
    for glob in checker.PACKAGE_DATA:         # a source tree with one data file per glob
        folder, pattern = glob.rsplit("/", 1)
        (src / folder).mkdir(parents=True, exist_ok=True)
        (src / folder / pattern.replace("*", "x")).write_text("")
        for package in [folder, *(p.as_posix() for p in Path(folder).parents)][:-1]:
            (src / package / "__init__.py").write_text("")
    old = _fake_wheel(tmp_path / "old.whl",
                      [n.relative_to(src).as_posix() for n in src.rglob("*") if n.is_file()])
    assert checker.problems(old, src) == []
    (src / "numerics").mkdir()
    (src / "numerics" / "__init__.py").write_text("")
    (src / "numerics" / "expm.py").write_text("")
    problems = checker.problems(old, src)
    assert problems == ["old.whl lacks numerics/__init__.py", "old.whl lacks numerics/expm.py"]
