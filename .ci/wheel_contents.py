"""Check a built servotune wheel against the source tree it was built from.

    python .ci/wheel_contents.py WHEEL SOURCE_ROOT

The wheel must hold every package of the source (each folder with an ``__init__.py`` outside
tests/, so a package missing from [tool.setuptools.packages.find] is caught), every module of
those packages, and the package data the programs read at run time (PACKAGE_DATA). Prints one
line per problem and exits 1 when there is any; tests/test_packaging.py tests this checker.
"""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path, PurePosixPath

# Data files the installed programs open through importlib.resources (source-relative globs).
PACKAGE_DATA = ("tables/*.csv", "tools/profiles/*.toml", "drive_emulator/*.toml",
                "tools/live/static/*.html", "tools/live/static/*.js")
# Folders of the source that are not shipped.
NOT_SHIPPED = {"tests", "build", "dist", "docs"}


def source_packages(root: Path) -> list[str]:
    """Every package folder of the source, as a posix path relative to root."""
    found = []
    for top in sorted(root.iterdir()):
        if not top.is_dir() or top.name in NOT_SHIPPED or top.name.startswith("."):
            continue
        for init in sorted(top.rglob("__init__.py")):
            rel = init.parent.relative_to(root)
            if not any(p.startswith(".") or p == "__pycache__" for p in rel.parts):
                found.append(rel.as_posix())
    return found


def expected_files(root: Path) -> set[str]:
    """The files the wheel must contain: every module of every package, and the data."""
    files = set()
    for package in source_packages(root):
        files |= {f"{package}/{p.name}" for p in (root / package).glob("*.py")}
    for pattern in PACKAGE_DATA:
        matched = {p.relative_to(root).as_posix() for p in root.glob(pattern)}
        if not matched:
            raise SystemExit(f"wheel check: no source file matches {pattern}")
        files |= matched
    return files


def problems(wheel: Path, root: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    found = []
    for missing in sorted(expected_files(root) - names):
        found.append(f"{wheel.name} lacks {missing}")
    packages = {p.split("/")[0] for p in source_packages(root)}
    for name in sorted(names):
        top = PurePosixPath(name).parts[0]
        if top not in packages and not top.endswith(".dist-info"):
            found.append(f"{wheel.name} ships {name}, which is not in one of our packages")
    if not any(n.endswith(".dist-info/entry_points.txt") for n in names):
        found.append(f"{wheel.name} has no entry_points.txt (the servotune script)")
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    wheel, root = Path(argv[0]), Path(argv[1])
    found = problems(wheel, root)
    for line in found:
        print(f"wheel check: {line}", file=sys.stderr)
    if not found:
        count = len(expected_files(root))
        print(f"wheel check: {wheel.name} holds all {count} modules and data files of "
              f"{len(source_packages(root))} packages")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
