"""`servotune vcan-up [NAME]`: create and raise a virtual SocketCAN interface on Linux.

Every step is skipped when it is already done, so running the command twice is harmless:

1. NAME exists and is up: nothing to do (no root needed).
2. The kernel can provide vcan: the module is loaded (``/sys/module/vcan``), built in
   (``modules.builtin``), or installed (``modules.dep`` or a ``vcan.ko*`` file under
   ``/lib/modules/<release>/``). Otherwise one line says that this kernel lacks vcan; root
   would not help, so this is checked before the privileges.
3. Root is needed from here on (strictly CAP_NET_ADMIN; the effective uid 0 is checked).
4. ``modprobe vcan`` (unless loaded or built in), ``ip link add dev NAME type vcan`` (unless
   it exists), ``ip link set up NAME``; the result is read back from sysfs.

The host is described by :class:`HostPaths` so that tests can point it at a fake sysfs and
module tree; the command line always uses the real one.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tools.errors import JobError, UserError

# ---- Linux facts --------------------------------------------------------------------------
ARPHRD_CAN = 280          # include/uapi/linux/if_arp.h: /sys/class/net/<if>/type of CAN devices
IFF_UP = 0x1              # include/uapi/linux/if.h: bit 0 of /sys/class/net/<if>/flags
IFNAMSIZ = 16             # include/uapi/linux/if.h: names are at most 15 characters + NUL
_NAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,%d}" % (IFNAMSIZ - 1))

Runner = Callable[[Sequence[str]], subprocess.CompletedProcess]


def _run(argv: Sequence[str]) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=30,
                          stdin=subprocess.DEVNULL, check=False)


@dataclass(frozen=True, slots=True)
class HostPaths:
    """Where the facts about this host are read from, and how commands are run."""

    sys_root: Path = Path("/sys")
    modules_root: Path = Path("/lib/modules")
    kernel_release: str = field(default_factory=lambda: os.uname().release)
    euid: Callable[[], int] = os.geteuid
    run: Runner = _run

    @property
    def modules_dir(self) -> Path:
        return self.modules_root / self.kernel_release

    def net_dir(self, name: str) -> Path:
        return self.sys_root / "class" / "net" / name


# ---- reading the host ---------------------------------------------------------------------
def validate_name(name: str) -> None:
    """Raise UserError unless NAME is a valid Linux interface name (1..15 plain characters)."""
    if not _NAME_RE.fullmatch(name) or name in (".", ".."):
        raise UserError(
            f"{name!r} is not a valid interface name: use 1 to {IFNAMSIZ - 1} letters, digits, "
            "'_', '-' or '.', e.g. vcan0")


def _read_int(path: Path, base: int) -> int | None:
    try:
        return int(path.read_text().strip(), base)
    except (OSError, ValueError):
        return None


def interface_state(host: HostPaths, name: str) -> str:
    """'absent', 'up' or 'down' for a CAN interface; UserError if NAME is not CAN."""
    d = host.net_dir(name)
    if not d.exists():
        return "absent"
    kind = _read_int(d / "type", 10)
    if kind != ARPHRD_CAN:
        raise UserError(
            f"{name} exists but is not a CAN interface (link type {kind}); pick another name")
    flags = _read_int(d / "flags", 16) or 0
    return "up" if flags & IFF_UP else "down"


def _listed(path: Path, module_file: str) -> bool:
    try:
        text = path.read_text()
    except OSError:
        return False
    return any(line.split(":", 1)[0].rsplit("/", 1)[-1].startswith(module_file)
               for line in text.splitlines())


def vcan_availability(host: HostPaths) -> str:
    """'loaded', 'builtin', 'module' or 'missing': how this kernel can provide vcan."""
    if (host.sys_root / "module" / "vcan").exists():
        return "loaded"
    mdir = host.modules_dir
    if _listed(mdir / "modules.builtin", "vcan.ko"):
        return "builtin"
    if _listed(mdir / "modules.dep", "vcan.ko"):
        return "module"
    if mdir.is_dir() and next(mdir.rglob("vcan.ko*"), None) is not None:
        return "module"
    return "missing"


# ---- changing the host --------------------------------------------------------------------
def _command(host: HostPaths, argv: Sequence[str], package: str) -> subprocess.CompletedProcess:
    try:
        return host.run(argv)
    except FileNotFoundError:
        raise UserError(f"{argv[0]} not found: install {package}") from None
    except subprocess.TimeoutExpired:
        raise JobError(f"`{' '.join(argv)}` did not finish within 30 s") from None


def _last_line(proc: subprocess.CompletedProcess) -> str:
    lines = (proc.stderr or proc.stdout or "").strip().splitlines()
    return lines[-1] if lines else f"exit status {proc.returncode}"


def vcan_up(name: str, host: HostPaths | None = None) -> str:
    """Make NAME an up vcan interface; return the one-line outcome for the user.

    Raises UserError for what the user can fix (name, kernel, privileges, missing tools) and
    JobError when a command that should have worked failed.
    """
    host = host or HostPaths()
    validate_name(name)
    state = interface_state(host, name)
    if state == "up":
        return f"{name}: already up, nothing to do"
    release = host.kernel_release
    if state == "absent" and vcan_availability(host) == "missing":
        raise UserError(
            f"this kernel ({release}) has no vcan support (no vcan module under "
            f"{host.modules_dir} and none built in): install the kernel's extra modules "
            f"(e.g. linux-modules-extra-{release} on Ubuntu) or boot a kernel with "
            "CONFIG_CAN_VCAN; `make test-vcan` runs the vcan tests in a VM instead")
    if host.euid() != 0:
        what = "creating" if state == "absent" else "raising"
        raise UserError(
            f"{what} {name} needs root (CAP_NET_ADMIN): run it as root, e.g. "
            f"sudo \"$(command -v servotune)\" vcan-up {name}")
    if state == "absent":
        if vcan_availability(host) == "module":
            proc = _command(host, ["modprobe", "vcan"], "kmod")
            if proc.returncode != 0:
                raise UserError(
                    f"modprobe vcan failed on kernel {release}: {_last_line(proc)}")
        proc = _command(host, ["ip", "link", "add", "dev", name, "type", "vcan"], "iproute2")
        # Another process may have created it in the meantime: that is the same outcome.
        if proc.returncode != 0 and not host.net_dir(name).exists():
            raise JobError(f"ip link add dev {name} type vcan failed: {_last_line(proc)}")
    proc = _command(host, ["ip", "link", "set", "up", name], "iproute2")
    if proc.returncode != 0:
        raise JobError(f"ip link set up {name} failed: {_last_line(proc)}")
    if interface_state(host, name) != "up":
        raise JobError(f"{name} is still down after `ip link set up {name}`")
    return f"{name}: up (vcan, kernel {release})"


# ---- command line -------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser(
        "vcan-up",
        help="create and raise a virtual CAN interface (Linux SocketCAN, needs root)",
        description=(
            "Load the vcan kernel module, create the virtual CAN interface NAME and set it up, "
            "so that `servotune emulate` and `servotune tune` can meet on it with "
            "--interface socketcan --channel NAME. Does nothing when NAME is already up."),
    )
    p.add_argument("name", nargs="?", default="vcan0", metavar="NAME",
                   help="interface name (default: %(default)s)")
    p.set_defaults(func=run)


def run(args) -> int:
    if not sys.platform.startswith("linux"):
        raise UserError(f"vcan is part of Linux SocketCAN; this system is {sys.platform}")
    print(vcan_up(args.name))
    return 0
