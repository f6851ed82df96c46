"""An independent client: Debian's mbpoll (libmodbus) reads and writes the drive over TCP.

Values are checked byte for byte against the dictionary's raw (SDO) encoding: a register
pair read as hex by mbpoll, high word first, is the little-endian SDO bytes reversed.
mbpoll is installed by .ci/install-mbpoll.sh when missing (the test setup below runs it).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from .test_modbus_fixtures import NODE, FakeDrive, drive_like_od, served

INSTALLER = Path(__file__).resolve().parents[2] / ".ci" / "install-mbpoll.sh"
_LINE = re.compile(r"^\[(\d+)\]:\s+(\S+)\s*$", re.MULTILINE)


@pytest.fixture(scope="module")
def mbpoll() -> str:
    path = shutil.which("mbpoll")
    if path is None:
        done = subprocess.run(["bash", str(INSTALLER)], capture_output=True, text=True,
                              timeout=600)
        path = shutil.which("mbpoll")
        assert path is not None, f"mbpoll is missing and {INSTALLER} failed: {done.stderr[-500:]}"
    return path


@pytest.fixture
def drive():
    od = drive_like_od()
    fake = FakeDrive(od)
    od.set((0x2E00, 2), 0x12345678)
    od.set(0x6064, -1234567)
    with served(od, lock=fake.lock) as handle:
        fake.handle = handle
        yield fake


def run(mbpoll: str, handle, *args: str, values: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    cmd = [mbpoll, "-m", "tcp", "-a", str(NODE), "-p", str(handle.port), "-0", "-1", "-o", "2",
           *args, "127.0.0.1"]
    if values:
        cmd += ["--", *values]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=20)


def values_of(out: str) -> dict[int, str]:
    return {int(a): v for a, v in _LINE.findall(out)}


def test_mbpoll_reads_a_parameter_byte_for_byte(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "4:hex", "-r", "3", "-c", "1")
    assert done.returncode == 0, done.stderr
    register = int(values_of(done.stdout)[3], 16)
    assert register.to_bytes(2, "big") == drive.od.read_raw(0x3101, 0)[::-1]  # 750 = 0x02EE


def test_mbpoll_reads_the_parameter_block_as_decimal(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "4", "-r", "0", "-c", "15")
    assert done.returncode == 0, done.stderr
    got = values_of(done.stdout)
    assert [int(got[a]) for a in range(15)] == [
        10, 100, 500, 750, 500, 50, 300, 500, 500, 50, 300, 0, 1, 0, 3000]


def test_mbpoll_writes_a_parameter_and_the_sdo_bytes_match(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "4", "-r", "2", values=("654",))
    assert done.returncode == 0, done.stderr
    assert drive.od.read_raw(0x3100, 0) == bytes([654 & 0xFF, 654 >> 8])
    assert drive.active[0x3100] == 654


def test_mbpoll_reads_a_32_bit_value_high_word_first(mbpoll, drive):
    as_int = run(mbpoll, drive.handle, "-t", "4:int", "-B", "-r", "203", "-c", "1")
    as_hex = run(mbpoll, drive.handle, "-t", "4:hex", "-r", "203", "-c", "2")
    assert as_int.returncode == 0 and as_hex.returncode == 0, as_int.stderr + as_hex.stderr
    assert int(values_of(as_int.stdout)[203]) == 0x12345678
    words = values_of(as_hex.stdout)
    wire = int(words[203], 16).to_bytes(2, "big") + int(words[204], 16).to_bytes(2, "big")
    assert wire == drive.od.read_raw(0x2E00, 2)[::-1]


def test_mbpoll_writes_a_32_bit_value_and_the_sdo_bytes_match(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "4:int", "-B", "-r", "203", values=("2882400018",))
    assert done.returncode == 0, done.stderr
    assert drive.od.read_raw(0x2E00, 2) == bytes.fromhex("12 EF CD AB")  # 0xABCDEF12


def test_mbpoll_reads_a_negative_input_register_value(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "3:int", "-B", "-r", "2", "-c", "1")
    assert done.returncode == 0, done.stderr
    assert int(values_of(done.stdout)[2]) == -1234567


def test_mbpoll_out_of_range_write_reports_illegal_data_value(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "4", "-r", "2", values=("40000",))
    assert done.returncode != 0
    assert "Illegal data value" in done.stderr
    assert drive.od.get(0x3100) == 500


def test_mbpoll_coil_read_reports_illegal_function(mbpoll, drive):
    done = run(mbpoll, drive.handle, "-t", "0", "-r", "0")
    assert done.returncode != 0 and "Illegal function" in done.stderr
