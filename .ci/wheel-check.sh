#!/usr/bin/env bash
# The wheel stage: what a user gets from `pip install servotune` runs every subcommand.
#
# 1. Copies the checkout's files (what git tracks plus new files it does not ignore: no build/
#    leftovers of an earlier build) to a temporary folder and builds the wheel there with the
#    declared build backend (`pip wheel --no-deps`); a setuptools warning about our pyproject
#    fails the stage.
# 2. Checks the wheel holds every package, every module and the package data
#    (.ci/wheel_contents.py).
# 3. Installs the wheel, not editable, with its runtime dependencies into a fresh virtualenv.
# 4. From a folder outside the source tree, with no PYTHONPATH: `servotune --help`, each
#    subcommand's `--help`, and the demo's first window (the paper's method: one 200-sample
#    window of the constant scenario) with its session folder.
# Any step that fails ends the stage with its output and a non-zero status.
#
# Usage: bash .ci/wheel-check.sh   (from anywhere; needs git, and pip's access to its index)
# Settings (environment):
#   SERVOTUNE_WHEEL_PYTHON  the Python that builds the wheel and the venv (default python3)
#   SERVOTUNE_WHEEL_KEEP=1  keep the temporary folder (its path is printed)
set -euo pipefail
{

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/.." && pwd)"
PY="${SERVOTUNE_WHEEL_PYTHON:-python3}"
# The subcommands `servotune --help` must list; a missing one is a broken installation.
EXPECTED=(demo tune emulate export evaluate eds bench identify optimize optimum plants profile validate vcan-up view)

say() { printf 'wheel stage: %s\n' "$*"; }
die() { printf 'wheel stage: error: %s\n' "$*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

WORK="$(mktemp -d "${TMPDIR:-/tmp}/servotune-wheel.XXXXXX")"
if [[ "${SERVOTUNE_WHEEL_KEEP:-}" == "1" ]]; then
    say "keeping $WORK"
else
    trap 'rm -rf "$WORK"' EXIT
fi
T0=$(now)

# Runs a command with its output in a log file; on failure prints the log and stops.
step() {     # step NAME COMMAND...
    local name="$1"
    shift
    if ! "$@" > "$WORK/$name.log" 2>&1; then
        cat "$WORK/$name.log" >&2
        die "$name failed: $*"
    fi
}

# ---- 1. build ------------------------------------------------------------------------------
mkdir "$WORK/src" "$WORK/dist" "$WORK/run"
(cd "$ROOT" && git ls-files -z --cached --others --exclude-standard) |
    (cd "$ROOT" && while IFS= read -r -d '' f; do
        [[ -f "$f" ]] && printf '%s\0' "$f"
    done) |
    (cd "$ROOT" && xargs -0 cp --parents -t "$WORK/src")
[[ -f "$WORK/src/pyproject.toml" ]] || die "no pyproject.toml copied from $ROOT (not a git checkout?)"
step build "$PY" -m pip wheel --no-deps --disable-pip-version-check -w "$WORK/dist" "$WORK/src"
if grep -E 'SetuptoolsDeprecationWarning|BuildBackendWarning|SetuptoolsWarning|would be ignored' \
        "$WORK/build.log" >&2; then
    die "setuptools warned while building the wheel (lines above; full log: keep the folder)"
fi
shopt -s nullglob
wheels=("$WORK"/dist/servotune-*.whl)
shopt -u nullglob
[[ ${#wheels[@]} -eq 1 ]] || die "expected one servotune wheel in $WORK/dist, found ${#wheels[@]}"
WHEEL="${wheels[0]}"
say "built $(basename "$WHEEL") in $(secs "$T0" "$(now)") s"

# ---- 2. contents ---------------------------------------------------------------------------
"$PY" "$HERE/wheel_contents.py" "$WHEEL" "$WORK/src" || die "the wheel lacks files (above)"

# ---- 3. a fresh venv, the wheel installed (not editable) -----------------------------------
T1=$(now)
step venv "$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
step install "$VPY" -m pip install --disable-pip-version-check "$WHEEL"
say "installed into a fresh venv in $(secs "$T1" "$(now)") s"

# ---- 4. run it from outside the source tree ------------------------------------------------
cd "$WORK/run"
unset PYTHONPATH
SERVOTUNE="$WORK/venv/bin/servotune"
[[ -x "$SERVOTUNE" ]] || die "the wheel installed no servotune script"
# The programs must come from the installed wheel, not from a source checkout.
where="$("$VPY" -c 'import tools.cli; print(tools.cli.__file__)')"
[[ "$where" == "$WORK/venv/"* ]] || die "tools.cli imported from $where, not from the venv"

step help "$SERVOTUNE" --help
# The subcommands as the installed parser knows them.
mapfile -t COMMANDS < <("$VPY" -c '
import argparse
from tools.cli import build_parser
for action in build_parser()._actions:
    if isinstance(action, argparse._SubParsersAction):
        print("\n".join(action.choices))')
for name in "${EXPECTED[@]}"; do
    printf '%s\n' "${COMMANDS[@]}" | grep -qx -- "$name" || die "servotune has no subcommand $name"
    grep -qw -- "$name" "$WORK/help.log" || die "servotune --help does not list $name"
done
for name in "${COMMANDS[@]}"; do
    step "help-$name" "$SERVOTUNE" "$name" --help
    grep -q "usage: servotune $name" "$WORK/help-$name.log" ||
        die "servotune $name --help printed no usage line"
done
say "servotune --help and the --help of ${#COMMANDS[@]} subcommands: ${COMMANDS[*]}"

T2=$(now)
step demo "$SERVOTUNE" demo --method paper --scenario constant --window 200 --max-windows 1 \
    --out "$WORK/run/demo" --json
"$VPY" - "$WORK/demo.log" "$WORK/run/demo/constant" <<'EOF' || die "the demo's first window"
import json, sys
from pathlib import Path
doc = json.loads(Path(sys.argv[1]).read_text())
[s] = doc["scenarios"]
assert s["name"] == "constant" and s["windows"] == 1, s
assert s["before"]["samples"] == 200 and s["lost_records"] == 0, s
folder = Path(sys.argv[2])
for name in ("params_before.json", "params_after.json", "decisions.jsonl", "log.csv",
             "report.md", "trace.blf", "velocity_vs_position.png", "metrics_per_window.png"):
    assert (folder / name).stat().st_size > 0, f"{folder / name} is missing or empty"
EOF
say "the demo's first window ran in $(secs "$T2" "$(now)") s"
say "passed in $(secs "$T0" "$(now)") s"
exit 0
}
