#!/usr/bin/env bash
# The vcan stage (issue 6): run the tests marked `vcan` on a real Linux kernel with vcan0.
#
# CI machines run a kernel without CAN, so this boots Debian's kernel in a small VM with
# virtme-ng (vng), over the host's own root file system (read-only, with overlays), so the
# project's .venv and can-utils are there. Inside: modprobe vcan, create and raise vcan0, run
# `pytest -m vcan tests/vcan` with SERVOTUNE_IN_VM=1, and write pytest's exit status to a file in
# a --rwdir folder. This script exits with that status; pytest's "no tests ran" (5), a VM that
# never reached the tests, and a VM that ran out of time are failures.
#
# Usage (from anywhere; paths come from this file's location):
#   bash .ci/vcan/run-vcan-tests.sh             # install what is missing, boot, run the suite
#   bash .ci/vcan/run-vcan-tests.sh --install-only
# Needs root for apt-get when a package is missing, and the project's .venv (make's stamp).
#
# Settings (environment):
#   SERVOTUNE_VCAN_ACCEL   tcg (default) | kvm | auto. KVM hung at boot on this machine kind
#                          (no output after "Probing EDD", with microvm and with q35), so the
#                          default is software emulation. auto boots a 30 s KVM probe and uses
#                          KVM only if the probe reached its command. With kvm or after a
#                          good probe, a KVM run that ends without reaching the tests is run
#                          again with tcg (one that hangs runs into the timeout instead).
#   SERVOTUNE_VM_TIMEOUT_S bound on one VM run (default 1800 s: the SCARA test alone takes 4-12 min).
#   SERVOTUNE_VNG_VENV     where virtme-ng is installed (default .ci/vcan/.venv-vng).
#   SERVOTUNE_VCAN_PYTEST_ARGS extra pytest arguments for the run inside the VM, split on
#                          spaces (e.g. "-k cansend").
set -euo pipefail
# The whole script is one block: bash parses it completely before running any of it, so a
# checkout that changes while the stage runs (a long VM run) cannot change what it does.
{

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SELF="$HERE/$(basename "${BASH_SOURCE[0]}")"
ROOT="$(cd "$HERE/../.." && pwd)"
PY="$ROOT/.venv/bin/python"
VNG_VERSION="1.42"
VNG_VENV="${SERVOTUNE_VNG_VENV:-$HERE/.venv-vng}"
VM_TIMEOUT_S="${SERVOTUNE_VM_TIMEOUT_S:-1800}"
ACCEL="${SERVOTUNE_VCAN_ACCEL:-tcg}"
APT_PACKAGES=(qemu-system-x86 linux-image-amd64 can-utils busybox-static kmod udev)

say() { printf 'vcan stage: %s\n' "$*"; }
die() { printf 'vcan stage: error: %s\n' "$*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

# ---- inside the VM -------------------------------------------------------------------------
# virtme-ng mounts the host's root over 9p without caching, so every file look-up is a trip to
# the host: `import can` took 30-95 s. The host exports its root a second time (FAST_TAG, see
# vm() below); mounted with cache=loose it took 7-10 s. The suite runs in a chroot of that
# mount (read-only like the first) with the guest's /proc, /sys, /dev, /run and /tmp bound in.
FAST_TAG="servotune_root"
FAST_ROOT="/run/servotune-root"

run_suite() {      # run_suite STATUS_DIR [PYTEST_ARGS...]; in the guest, as root
    local status_dir="$1" rc=0 suite_t0
    shift
    mkdir -p /tmp/servotune-home
    export SERVOTUNE_IN_VM=1 CI=true PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
        HOME=/tmp/servotune-home
    cd "$ROOT"
    suite_t0=$(now)
    # The checkout is read-only in the guest: no cache folder. Hypothesis's pytest plugin is
    # most of pytest's start-up time in the slow guest; @given works without it.
    "$PY" -m pytest -m vcan tests/vcan -q -p no:cacheprovider -p no:hypothesispytest \
        -rs --durations=10 "$@" || rc=$?
    secs "$suite_t0" "$(now)" > "$status_dir/suite_s"
    echo "$rc" > "$status_dir/pytest_rc"
    return "$rc"
}

if [[ "${1:-}" == "--in-guest-chroot" ]]; then
    shift
    rc=0; run_suite "$@" || rc=$?
    exit "$rc"
fi

if [[ "${1:-}" == "--in-guest" ]]; then
    status_dir="$2"     # pytest arguments follow it
    date +%s.%N > "$status_dir/guest_start"
    modprobe vcan
    ip link show vcan0 > /dev/null 2>&1 || ip link add dev vcan0 type vcan
    ip link set up vcan0
    ip -details link show vcan0 | sed 's/^/guest: /'
    mkdir -p "$FAST_ROOT"
    if mount -t 9p -o ro,version=9p2000.L,trans=virtio,access=any,msize=524288,cache=loose \
            "$FAST_TAG" "$FAST_ROOT" 2> /dev/null; then
        for d in proc sys dev run tmp; do mount --rbind "/$d" "$FAST_ROOT/$d"; done
        # The shared status folder exists on the host, so also under FAST_ROOT (read-only).
        mount --bind "$status_dir" "$FAST_ROOT$status_dir"
        echo "guest: files through the cached 9p share $FAST_TAG"
        rc=0
        chroot "$FAST_ROOT" /bin/bash "$SELF" --in-guest-chroot "${@:2}" || rc=$?
        exit "$rc"
    fi
    echo "guest: no cached 9p share: files through virtme-ng's uncached root (slower)"
    rc=0; run_suite "${@:2}" || rc=$?
    exit "$rc"
fi

# ---- on the host: install what is missing (idempotent) -------------------------------------
export CI="${CI:-true}" DEBIAN_FRONTEND=noninteractive
cd "$ROOT"
[[ -x "$PY" ]] || die "$PY not found: install the project first (make demo sets up .venv)"

apt_install() {
    apt-get -o DPkg::Lock::Timeout=300 install -y -q --no-install-recommends "$@"
}

install_deps() {
    local missing=() p
    for p in "${APT_PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2> /dev/null | grep -q "install ok installed" \
            || missing+=("$p")
    done
    if ((${#missing[@]})); then
        [[ "$(id -u)" == 0 ]] || die "missing packages ${missing[*]}: run as root, or install them"
        say "apt-get install ${missing[*]}"
        if ! ls /var/lib/apt/lists/*_Packages* > /dev/null 2>&1; then
            apt-get -o DPkg::Lock::Timeout=300 update -q || true
        fi
        # A stale package list gives 404s: refresh it once and try again.
        apt_install "${missing[@]}" || {
            apt-get -o DPkg::Lock::Timeout=300 update -q || true
            apt_install "${missing[@]}"
        }
    fi
    # virtme-ng in its own venv, so that the project's .venv stays exactly what pyproject.toml
    # installs; made with the project's interpreter, pinned for repeatable boots.
    if ! "$VNG_VENV/bin/vng" --version 2> /dev/null | grep -qx "virtme-ng $VNG_VERSION"; then
        say "pip install virtme-ng==$VNG_VERSION into $VNG_VENV"
        rm -rf "$VNG_VENV"
        "$PY" -m venv "$VNG_VENV"
        "$VNG_VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
            "virtme-ng==$VNG_VERSION"
    fi
}

# The newest installed kernel whose module tree has vcan.
find_kernel() {
    local k ver
    for k in $(ls -1 /boot/vmlinuz-* 2> /dev/null | sort -rV); do
        ver="${k#/boot/vmlinuz-}"
        if [[ -n "$(find "/lib/modules/$ver" -name 'vcan.ko*' -print -quit 2> /dev/null)" ]]; then
            echo "$k"
            return 0
        fi
    done
    return 1
}

install_t0=$(now)
install_deps
KERNEL="$(find_kernel)" || die "no kernel under /boot has a vcan module (linux-image-amd64?)"
install_s=$(secs "$install_t0" "$(now)")
say "install: ${install_s} s (kernel $KERNEL, virtme-ng $VNG_VERSION)"
[[ "${1:-}" == "--install-only" ]] && exit 0

export PATH="$VNG_VENV/bin:$PATH"      # vng runs virtme-run from PATH

# ---- booting -------------------------------------------------------------------------------
# vm ACCEL_ARGS... -- GUEST_COMMAND: one bounded VM run; its status is vng's.
vm() {
    local args=() cmd
    while [[ "$1" != "--" ]]; do args+=("$1"); shift; done
    shift
    cmd="$*"
    # qemu opens /proc/self/fd/1 and /proc/self/fd/2 again for the guest's output, and a file
    # is truncated then: a CI log redirected to a file would lose all that came before. Through
    # pipes the log stays whole; pipefail keeps vng's status.
    timeout --kill-after=30 "$VM_TIMEOUT_S" vng -r "$KERNEL" "${args[@]}" --cpus 2 \
        --memory 2G --rwdir "$status_dir" \
        --qemu-opts="-virtfs local,path=/,mount_tag=$FAST_TAG,security_model=none,readonly=on,multidevs=remap" \
        --exec "$cmd" < /dev/null 2> >(cat >&2) | cat
}

kvm_boots() {
    [[ -r /dev/kvm && -w /dev/kvm ]] || return 1
    local probe_dir
    probe_dir="$(mktemp -d)"
    timeout --kill-after=5 30 vng -r "$KERNEL" --cpus 2 --rwdir "$probe_dir" \
        --exec "touch $probe_dir/ok" < /dev/null > /dev/null 2>&1 || true
    [[ -e "$probe_dir/ok" ]] && { rm -rf "$probe_dir"; return 0; }
    rm -rf "$probe_dir"
    return 1
}

case "$ACCEL" in
    tcg) accel_args=(--disable-kvm) ;;
    kvm) accel_args=() ;;
    auto)
        if kvm_boots; then accel_args=(); say "KVM probe booted: using KVM"
        else accel_args=(--disable-kvm); say "KVM probe did not boot: using software emulation"
        fi ;;
    *) die "SERVOTUNE_VCAN_ACCEL must be tcg, kvm or auto (got '$ACCEL')" ;;
esac

# shellcheck disable=SC2206  # split on purpose: a list of pytest arguments
PYTEST_ARGS=(${SERVOTUNE_VCAN_PYTEST_ARGS:-})
status_dir="$(mktemp -d "${TMPDIR:-/tmp}/servotune-vcan.XXXXXX")"
watcher=""
cleanup() {
    [[ -n "$watcher" ]] && kill "$watcher" 2> /dev/null || true
    rm -rf "$status_dir"
}
trap cleanup EXIT

run_vm() {
    rm -f "$status_dir"/* "$status_dir/.seen"
    vm_t0=$(now)
    # The guest's clock starts from the emulated RTC (whole seconds): the boot time is taken
    # on the host, when the guest's first file appears in the shared folder.
    (while [[ ! -e "$status_dir/guest_start" ]]; do sleep 0.2; done; now > "$status_dir/.seen") &
    watcher=$!
    vm_rc=0
    # The guest does not inherit this environment: everything it needs is on its command line.
    local guest_cmd
    guest_cmd="bash $(printf '%q ' "$SELF" --in-guest "$status_dir" "${PYTEST_ARGS[@]}")"
    vm "${accel_args[@]}" -- "$guest_cmd" || vm_rc=$?
    kill "$watcher" 2> /dev/null || true
    wait "$watcher" 2> /dev/null || true
    watcher=""
    vm_s=$(secs "$vm_t0" "$(now)")
}

mode="software emulation"; ((${#accel_args[@]})) || mode="KVM"
say "booting $KERNEL ($mode, 2 CPUs, timeout ${VM_TIMEOUT_S} s)"
run_vm
if [[ ! -e "$status_dir/pytest_rc" && "$mode" == "KVM" && "$vm_rc" != 124 ]]; then
    say "the KVM run never reached the tests (vng exit $vm_rc): again with software emulation"
    accel_args=(--disable-kvm); mode="software emulation"
    run_vm
fi

boot_s="?"
[[ -e "$status_dir/.seen" ]] && boot_s=$(secs "$vm_t0" "$(cat "$status_dir/.seen")")
suite_s="?"
[[ -e "$status_dir/suite_s" ]] && suite_s=$(cat "$status_dir/suite_s")
say "timings: install ${install_s} s, boot ${boot_s} s, suite ${suite_s} s, VM total ${vm_s} s ($mode)"

if [[ "$vm_rc" == 124 || "$vm_rc" == 137 ]]; then
    die "the VM did not finish within ${VM_TIMEOUT_S} s (SERVOTUNE_VM_TIMEOUT_S)"
fi
if [[ ! -e "$status_dir/pytest_rc" ]]; then
    die "the VM ended (vng exit $vm_rc) before pytest finished: see the console output above"
fi
rc="$(cat "$status_dir/pytest_rc")"
if [[ "$rc" != "$vm_rc" ]]; then
    say "note: vng exited $vm_rc, the guest's pytest $rc: using pytest's"
fi
case "$rc" in
    0) say "vcan tests passed" ;;
    5) say "error: pytest collected no vcan tests inside the VM (exit 5)" >&2 ;;
    *) say "error: vcan tests failed inside the VM (pytest exit $rc)" >&2 ;;
esac
exit "$rc"
}
