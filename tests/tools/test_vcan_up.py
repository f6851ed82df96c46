"""`servotune vcan-up`: the decisions on a fake host tree, and the user's messages on this host.

The success path on a real kernel is tested inside the VM (tests/vcan/test_vcan_up_vm.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from tools.errors import JobError, UserError
from tools.commands.vcan_up import HostPaths, validate_name, vcan_up

RELEASE = "6.1.0-50-amd64"
SERVOTUNE = Path(sys.executable).with_name("servotune")


class FakeKernel:
    """A sysfs and module tree under tmp_path, and a runner that acts on it as Linux would."""

    def __init__(self, root: Path, *, module: str = "file", euid: int = 0,
                 modprobe_rc: int = 0, add_rc: int = 0, missing_tools: tuple[str, ...] = ()):
        self.root = root
        self.calls: list[list[str]] = []
        self.modprobe_rc = modprobe_rc
        self.add_rc = add_rc
        self.missing_tools = missing_tools
        (root / "sys" / "class" / "net").mkdir(parents=True)
        (root / "sys" / "module").mkdir()
        mods = root / "lib" / "modules" / RELEASE
        mods.mkdir(parents=True)
        if module == "file":        # installed but not listed in modules.dep (a partial tree)
            (mods / "kernel" / "drivers" / "net" / "can").mkdir(parents=True)
            (mods / "kernel" / "drivers" / "net" / "can" / "vcan.ko.xz").write_bytes(b"")
        elif module == "dep":
            (mods / "modules.dep").write_text(
                "kernel/net/can/can.ko:\nkernel/drivers/net/can/vcan.ko:\n")
        elif module == "builtin":
            (mods / "modules.builtin").write_text("kernel/drivers/net/can/vcan.ko\n")
        elif module == "loaded":
            (root / "sys" / "module" / "vcan").mkdir()
        elif module == "vxcan-only":   # a neighbour module whose name contains "can"
            (mods / "modules.dep").write_text("kernel/drivers/net/can/vxcan.ko:\n")
        self.host = HostPaths(sys_root=root / "sys", modules_root=root / "lib" / "modules",
                              kernel_release=RELEASE, euid=lambda: euid, run=self.run)

    def add_link(self, name: str, link_type: int = 280, up: bool = False) -> None:
        d = self.root / "sys" / "class" / "net" / name
        d.mkdir()
        (d / "type").write_text(f"{link_type}\n")
        (d / "flags").write_text("0x1\n" if up else "0x0\n")

    def run(self, argv):
        argv = list(argv)
        self.calls.append(argv)
        if argv[0] in self.missing_tools:
            raise FileNotFoundError(argv[0])
        if argv[0] == "modprobe":
            if self.modprobe_rc:
                return subprocess.CompletedProcess(
                    argv, self.modprobe_rc, "", "modprobe: FATAL: Module vcan not found in "
                    f"directory /lib/modules/{RELEASE}\n")
            (self.root / "sys" / "module" / "vcan").mkdir(exist_ok=True)
        elif argv[:3] == ["ip", "link", "add"]:
            if self.add_rc:
                return subprocess.CompletedProcess(argv, 2, "", "RTNETLINK answers: "
                                                   "Operation not supported\n")
            self.add_link(argv[4])
        elif argv[:4] == ["ip", "link", "set", "up"]:
            (self.root / "sys" / "class" / "net" / argv[4] / "flags").write_text("0x1\n")
        return subprocess.CompletedProcess(argv, 0, "", "")


def test_vcan_up_absent_with_module_file_runs_modprobe_add_and_up_in_order(tmp_path):
    k = FakeKernel(tmp_path, module="file")
    assert vcan_up("vcan0", k.host) == f"vcan0: up (vcan, kernel {RELEASE})"
    assert k.calls == [["modprobe", "vcan"],
                       ["ip", "link", "add", "dev", "vcan0", "type", "vcan"],
                       ["ip", "link", "set", "up", "vcan0"]]


def test_vcan_up_module_listed_in_modules_dep_is_loaded_with_modprobe(tmp_path):
    k = FakeKernel(tmp_path, module="dep")
    vcan_up("vcan1", k.host)
    assert k.calls[0] == ["modprobe", "vcan"]


@pytest.mark.parametrize("module", ["loaded", "builtin"])
def test_vcan_up_loaded_or_builtin_module_skips_modprobe(tmp_path, module):
    k = FakeKernel(tmp_path, module=module)
    vcan_up("vcan0", k.host)
    assert [c[0] for c in k.calls] == ["ip", "ip"]


def test_vcan_up_already_up_does_nothing_and_needs_no_root(tmp_path):
    k = FakeKernel(tmp_path, module="missing", euid=1000)
    k.add_link("vcan0", up=True)
    assert vcan_up("vcan0", k.host) == "vcan0: already up, nothing to do"
    assert k.calls == []


def test_vcan_up_existing_down_interface_is_only_raised(tmp_path):
    k = FakeKernel(tmp_path, module="missing")
    k.add_link("vcan0", up=False)
    vcan_up("vcan0", k.host)
    assert k.calls == [["ip", "link", "set", "up", "vcan0"]]


@pytest.mark.parametrize("module", ["missing", "vxcan-only"])
def test_vcan_up_kernel_without_vcan_says_so_with_release_and_runs_nothing(tmp_path, module):
    k = FakeKernel(tmp_path, module=module, euid=1000)
    with pytest.raises(UserError) as exc:
        vcan_up("vcan0", k.host)
    msg = str(exc.value)
    assert f"this kernel ({RELEASE}) has no vcan support" in msg
    assert "needs root" not in msg    # root would not help: the kernel is checked first
    assert "\n" not in msg
    assert k.calls == []


@pytest.mark.parametrize("present", [False, True])
def test_vcan_up_not_root_says_root_is_needed_and_runs_nothing(tmp_path, present):
    k = FakeKernel(tmp_path, module="file", euid=1000)
    if present:
        k.add_link("vcan0", up=False)
    with pytest.raises(UserError) as exc:
        vcan_up("vcan0", k.host)
    verb = "raising" if present else "creating"
    assert str(exc.value).startswith(f"{verb} vcan0 needs root (CAP_NET_ADMIN)")
    assert "sudo" in str(exc.value)
    assert k.calls == []


def test_vcan_up_failing_modprobe_reports_its_last_line(tmp_path):
    k = FakeKernel(tmp_path, module="file", modprobe_rc=1)
    with pytest.raises(UserError) as exc:
        vcan_up("vcan0", k.host)
    assert str(exc.value) == (f"modprobe vcan failed on kernel {RELEASE}: modprobe: FATAL: "
                              f"Module vcan not found in directory /lib/modules/{RELEASE}")


@pytest.mark.parametrize("tool,package", [("modprobe", "kmod"), ("ip", "iproute2")])
def test_vcan_up_missing_tool_names_the_package(tmp_path, tool, package):
    k = FakeKernel(tmp_path, module="file", missing_tools=(tool,))
    with pytest.raises(UserError, match=f"^{tool} not found: install {package}$"):
        vcan_up("vcan0", k.host)


def test_vcan_up_failing_link_add_is_a_job_error_with_ip_message(tmp_path):
    k = FakeKernel(tmp_path, module="file", add_rc=2)
    with pytest.raises(JobError, match="Operation not supported$"):
        vcan_up("vcan0", k.host)


def test_vcan_up_existing_non_can_interface_is_refused(tmp_path):
    k = FakeKernel(tmp_path, module="file")
    k.add_link("eth0", link_type=1, up=True)      # ARPHRD_ETHER
    with pytest.raises(UserError, match="^eth0 exists but is not a CAN interface"):
        vcan_up("eth0", k.host)
    assert k.calls == []


@pytest.mark.parametrize("name", ["", "a" * 16, "vcan 0", "../x", ".", "..", "vcan0\n", "v/c"])
def test_validate_name_rejects_what_linux_rejects(name):
    with pytest.raises(UserError, match="is not a valid interface name"):
        validate_name(name)


@given(st.text(max_size=20))
def test_validate_name_any_text_is_accepted_or_refused_with_user_error(name):
    # Linux (dev_valid_name) refuses "", ".", "..", names of 16+ bytes, '/', ':' and spaces;
    # we accept a stricter subset: anything we accept must pass that rule too.
    try:
        validate_name(name)
    except UserError:
        return
    assert 0 < len(name.encode()) < 16 and name not in (".", "..")
    assert not any(c in name for c in "/: \t\n")


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(SERVOTUNE), "vcan-up", *args], capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)


def _host_has_vcan() -> bool:
    mods = Path("/lib/modules") / os.uname().release
    builtin = mods / "modules.builtin"
    return (Path("/sys/module/vcan").exists()
            or (builtin.exists() and "/vcan.ko" in builtin.read_text(errors="replace"))
            or (mods.is_dir() and next(mods.rglob("vcan.ko*"), None) is not None))


@pytest.mark.skipif(_host_has_vcan(), reason="this host's kernel has vcan: the message for a "
                    "kernel without it cannot be seen here (the fake-host tests cover it)")
def test_cli_on_this_kernel_without_vcan_exits_2_with_one_line_and_no_traceback():
    proc = _run_cli("vcan0")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"servotune vcan-up: error: this kernel ({os.uname().release}) "
                               "has no vcan support")


def test_cli_on_loopback_refuses_a_non_can_interface_with_exit_2():
    proc = _run_cli("lo")             # every Linux host has lo, and it is not CAN
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("servotune vcan-up: error: lo exists but is not a CAN "
                                   "interface (link type 772); pick another name")


def test_cli_invalid_name_exits_2_without_traceback():
    proc = _run_cli("no such name")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "is not a valid interface name" in proc.stderr
