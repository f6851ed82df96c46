#!/usr/bin/env bash
# The pytest stages of `make test`, and the check that every test runs in exactly one of them.
#
#   unit  pytest's default selection (pyproject addopts: -m 'not vcan and not slow'); at most
#         4 minutes on a 2-core machine, so a developer runs it often (`pytest` alone)
#   slow  -m 'slow and not vcan': the plant grids and whole end-to-end sessions
#   vcan  -m vcan tests/vcan, inside a VM (.ci/vcan/run-vcan-tests.sh runs it)
#   acceptance  -m acceptance: an open issue's acceptance check that the product does not meet
#         yet (its test says which issue and what was measured); not part of `make test`,
#         run by `make acceptance`. A test moves to the slow stage when its issue is resolved.
#
# Usage: bash .ci/stages.sh check|unit|slow|acceptance [PYTEST_ARGS...]
#   check collects each stage (collection only, a few seconds each) and fails when a test is
#         in no stage, in two, or marked vcan outside tests/vcan (the VM runs only that folder).
# Settings (environment): SERVOTUNE_PYTHON, the Python with pytest (default .venv/bin/python).
set -euo pipefail
{

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/.." && pwd)"
PY="${SERVOTUNE_PYTHON:-$ROOT/.venv/bin/python}"
UNIT_BUDGET_S=240

UNIT=()
SLOW=(-m "slow and not vcan and not acceptance")
ACCEPTANCE=(-m "acceptance")
ALL=(-m "")

STAGE="${1:-}"
[[ $# -gt 0 ]] && shift

say() { printf 'stage %s: %s\n' "$STAGE" "$*"; }
die() { printf 'stage %s: error: %s\n' "$STAGE" "$*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

# collect OUT PYTEST_ARGS...: the node ids that selection runs, sorted, in OUT (pytest's
# output in OUT.raw).
collect() {
    local out="$1" rc=0
    shift
    "$PY" -m pytest --collect-only -q -p no:cacheprovider "$@" > "$out.raw" 2>&1 || rc=$?
    # 5: the selection holds no test (a stage may be empty); anything else is an error
    if [[ $rc -ne 0 && $rc -ne 5 ]]; then
        cat "$out.raw" >&2
        die "collecting pytest $* failed (exit $rc)"
    fi
    { grep '::' "$out.raw" || true; } | sort > "$out"
}

# run NAME PYTEST_ARGS...: one stage, timed.
run() {
    local name="$1" t0 rc=0 elapsed
    shift
    t0=$(now)
    "$PY" -m pytest -q "$@" || rc=$?
    elapsed=$(secs "$t0" "$(now)")
    say "pytest exit $rc in $elapsed s"
    if [[ "$name" == unit ]] &&
            awk -v e="$elapsed" -v b="$UNIT_BUDGET_S" 'BEGIN { exit !(e > b) }'; then
        say "warning: over the unit stage's $UNIT_BUDGET_S s budget: mark its longest tests" \
            "(pytest --durations=30) slow"
    fi
    return "$rc"
}

check() {
    local total outside twice
    tmp="$(mktemp -d)"          # global: the EXIT trap removes it
    trap 'rm -rf "$tmp"' EXIT
    collect "$tmp/unit" "${UNIT[@]}"
    collect "$tmp/slow" "${SLOW[@]}"
    collect "$tmp/vcan" -m vcan       # anywhere: the VM stage runs those in tests/vcan only
    collect "$tmp/acceptance" "${ACCEPTANCE[@]}"
    # "1110/1137 tests collected (27 deselected)": the whole suite is the number after the /
    total="$(grep -oE '^[0-9]+/[0-9]+ tests? collected' "$tmp/unit.raw" |
             sed -E 's|^[0-9]+/([0-9]+).*|\1|')" || true
    [[ -n "$total" ]] || die "no 'N/M tests collected' line in: $(tail -1 "$tmp/unit.raw")"
    outside="$(grep -v '^tests/vcan/' "$tmp/vcan" || true)"
    [[ -z "$outside" ]] || die "marked vcan outside tests/vcan (the VM never runs them): $outside"
    sort "$tmp/unit" "$tmp/slow" "$tmp/vcan" "$tmp/acceptance" > "$tmp/staged"
    twice="$(uniq -d "$tmp/staged")"
    [[ -z "$twice" ]] || die "in two stages: $twice"
    if [[ "$(wc -l < "$tmp/staged")" -ne "$total" ]]; then
        collect "$tmp/all" "${ALL[@]}"
        die "$total tests, $(wc -l < "$tmp/staged") of them in a stage; in none (never run by" \
            "make test): $(comm -23 "$tmp/all" "$tmp/staged")"
    fi
    say "$total tests = $(wc -l < "$tmp/unit") unit + $(wc -l < "$tmp/slow") slow +" \
        "$(wc -l < "$tmp/vcan") vcan + $(wc -l < "$tmp/acceptance") acceptance, each in exactly" \
        "one stage"
}

cd "$ROOT"
case "$STAGE" in
    check) check ;;
    unit) run unit "${UNIT[@]}" "$@" ;;
    slow) run slow "${SLOW[@]}" "$@" ;;
    acceptance) run acceptance "${ACCEPTANCE[@]}" "$@" ;;
    *) STAGE="?"; die "usage: bash .ci/stages.sh check|unit|slow|acceptance [PYTEST_ARGS...]" ;;
esac
exit 0
}
