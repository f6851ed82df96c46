"""DriveLink over CANopen: SDO for parameters and the log, NMT/heartbeat for liveness, SYNC for time.

The master (this session) produces its own heartbeat and sets the drive's heartbeat consumer
(0x1016), so the drive stops safely if the tuner dies; it watches the drive's heartbeat (0x1017)
and raises DriveLost naming node and interface when it stops.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from protocol.canbus import CanPort
from protocol.cobid import heartbeat_cobid, nmt_cobid, sync_cobid
from protocol.errors import ProtocolError, SdoAbortError, SdoTimeoutError
from protocol.od import DataType
from protocol.sdo import SdoClient
from protocol.vendor import (CAPTURE_INDEX, CAPTURE_SAMPLE_SIZE, LOG_EMPTY_SEQ, CaptureStatus,
                             CaptureSub, decode_capture_samples, decode_records)
from tools import interrupt
from tools.links.base import (ApplyError, DriveLink, DriveLost, FastLook, Identity, LinkError,
                              LogOverrun, fast_look_plan)
from tools.profiles.profile import DriveProfile, ParamMap

def _seq(raw: int) -> int:
    return -1 if raw == LOG_EMPTY_SEQ else int(raw)


_DT = {
    "UNSIGNED8": DataType.UNSIGNED8, "UNSIGNED16": DataType.UNSIGNED16,
    "UNSIGNED32": DataType.UNSIGNED32, "INTEGER8": DataType.INTEGER8,
    "INTEGER16": DataType.INTEGER16, "INTEGER32": DataType.INTEGER32,
}


LOG_READ_ATTEMPTS = 3
# SDO aborts that say a transfer broke on the way, not that the drive refuses it (CiA 301): the
# server saw a frame out of step (a retried request met it still inside a transfer, a lost
# segment), a toggle or sequence error, a CRC error, or its own timeout.
_TRANSFER_BROKEN = frozenset((0x05030000, 0x05040000, 0x05040001, 0x05040003, 0x05040004))


class CanopenLink(DriveLink):
    """A CiA 402 drive reached over CANopen through one python-can bus."""

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        profile: DriveProfile,
        *,
        interface_desc: str = "",
        master_node_id: int = 127,
        sdo_timeout_s: float = 0.5,
        sdo_retries: int = 2,
        heartbeat_ms: int = 100,
        drive_heartbeat_ms: int = 100,
        consumer_timeout_ms: int = 1000,
        drive_consumer_ms: int = 1000,
        lockstep: bool = False,
        block_upload: bool = True,
        trace: can.Listener | None = None,
    ) -> None:
        self.node_id = node_id
        self.profile = profile
        self.description = f"node {node_id} on {interface_desc or 'the CAN bus'}"
        self._bus = bus
        self._port = CanPort(bus)
        self._trace = trace
        if trace is not None:
            self._unsub_trace = self._port.subscribe(None, self._record)
        # In lockstep the drive is an emulator that simulates each SYNC when it reaches it: a
        # request sent after a burst of SYNCs waits behind them, for longer on a busy machine.
        # While its heartbeat keeps coming it is alive and behind, not lost: the SDO client
        # waits on (protocol.sdo.SdoClient ``busy``). A real drive's SDO timeout stays as set.
        self._sdo = SdoClient(self._port, node_id, timeout=sdo_timeout_s, retries=sdo_retries,
                              busy=self._drive_alive if lockstep else None, busy_limit_s=30.0)
        self._master_id = master_node_id
        self._hb_period = heartbeat_ms / 1000.0
        self._drive_hb_ms = drive_heartbeat_ms
        self._consumer_timeout_s = consumer_timeout_ms / 1000.0
        self._drive_consumer_ms = drive_consumer_ms
        self._lockstep = lockstep
        self._block = block_upload
        self._cycle_s = 0.01
        self._last_drive_hb: float | None = None
        self._drive_state: int | None = None
        self._hb_lock = threading.Lock()
        self._stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self._unsub_hb = self._port.subscribe(heartbeat_cobid(node_id), self._on_heartbeat)
        self._closed = False
        self.log_retries = 0              # log reads repeated after a broken transfer
        self._no_capture = False          # the drive answered that it has no 0x2F31

    # -- frames -----------------------------------------------------------------------------
    def _record(self, can_id: int, data: bytes, timestamp: float) -> None:
        self._trace.on_message_received(
            can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                        timestamp=timestamp or time.time()))

    def _send(self, can_id: int, data: bytes) -> None:
        self._port.send(can_id, data)

    def _on_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 1:
            with self._hb_lock:
                self._last_drive_hb = time.monotonic()
                self._drive_state = data[0] & 0x7F

    def _heartbeat_loop(self) -> None:
        cobid = heartbeat_cobid(self._master_id)
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self._send(cobid, bytes([0x05]))  # master is OPERATIONAL
            except (can.CanError, ProtocolError, OSError):
                pass  # a send failure shows up as the drive's heartbeat loss
            next_t += self._hb_period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    # -- SDO helpers ------------------------------------------------------------------------
    def _read(self, index: int, sub: int, dt: DataType):
        try:
            return self._sdo.read(index, sub, dt)
        except SdoTimeoutError:
            raise DriveLost(
                f"no answer from {self.description} (SDO upload 0x{index:04X}:{sub:02X} timed out)"
            ) from None

    def _write(self, index: int, sub: int, value, dt: DataType) -> None:
        try:
            self._sdo.write(index, sub, value, dt)
        except SdoTimeoutError:
            raise DriveLost(
                f"no answer from {self.description} (SDO download 0x{index:04X}:{sub:02X} timed out)"
            ) from None

    # -- any object (identification, the drive's scope) -----------------------------------
    def read_object(self, index: int, sub: int, dt: DataType):
        """SDO read of one object; DriveLost on timeout, SdoAbortError when the drive refuses."""
        return self._read(index, sub, dt)

    def write_object(self, index: int, sub: int, value, dt: DataType) -> None:
        """SDO write of one object; DriveLost on timeout, SdoAbortError when the drive refuses."""
        self._write(index, sub, value, dt)

    def upload_domain(self, index: int, sub: int) -> bytes:
        """Upload a DOMAIN (block upload unless the link was made with block_upload=False)."""
        try:
            return (self._sdo.upload_block(index, sub) if self._block
                    else self._sdo.upload(index, sub))
        except SdoTimeoutError:
            raise DriveLost(f"no answer from {self.description} (upload of 0x{index:04X}:"
                            f"{sub:02X} timed out)") from None

    @property
    def lockstep(self) -> bool:
        """True when drive time advances only by this link's SYNC frames (sync timing)."""
        return self._lockstep

    # -- connection -------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Find the drive, read its identity, set up both heartbeats. Raises LinkError."""
        try:
            ident = self.identify()
        except DriveLost:
            raise LinkError(
                f"no answer from {self.description}: check the node id, the interface and "
                f"channel, the bitrate and the wiring (SDO upload of 0x1018 timed out)") from None
        if self._lockstep:
            period_us = self._read(0x1006, 0, DataType.UNSIGNED32)
            self._cycle_s = max(period_us, 1) / 1e6
        self._write(0x1017, 0, self._drive_hb_ms, DataType.UNSIGNED16)
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, name="master-heartbeat",
                                           daemon=True)
        self._hb_thread.start()
        consumer = (self._master_id << 16) | self._drive_consumer_ms
        self._write(0x1016, 1, consumer, DataType.UNSIGNED32)
        with self._hb_lock:
            self._last_drive_hb = time.monotonic()
        return ident

    def identify(self) -> Identity:
        vendor = self._read(0x1018, 1, DataType.UNSIGNED32)
        product = self._read(0x1018, 2, DataType.UNSIGNED32)
        revision = self._read(0x1018, 3, DataType.UNSIGNED32)
        serial = self._read(0x1018, 4, DataType.UNSIGNED32)
        try:
            name = self._sdo.upload(0x1008, 0).decode("ascii", "replace")
        except (SdoAbortError, SdoTimeoutError):
            name = ""
        return Identity(vendor, product, revision, serial, name)

    def _drive_alive(self) -> bool:
        """The drive's heartbeat came within the consumer timeout (it is alive, maybe busy)."""
        with self._hb_lock:
            last = self._last_drive_hb
        return last is not None and time.monotonic() - last <= self._consumer_timeout_s

    def check_alive(self) -> None:
        with self._hb_lock:
            last = self._last_drive_hb
        if last is not None and time.monotonic() - last > self._consumer_timeout_s:
            raise DriveLost(
                f"lost {self.description}: no heartbeat for {self._consumer_timeout_s:.1f} s")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            # Switch the drive's consumer off before our heartbeat stops: a clean end is no fault.
            self._sdo.write(0x1016, 1, 0, DataType.UNSIGNED32)
        except (ProtocolError, can.CanError, OSError):
            pass
        self._stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=2.0)
        self._port.close()

    # -- parameters -------------------------------------------------------------------------
    def read_raw(self, pm: ParamMap) -> int:
        return int(self._read(pm.index, pm.subindex, _DT[pm.type]))

    def param_set_counter(self) -> int:
        st = self.profile.staging
        return int(self._read(st["index"], st["counter_subindex"], DataType.UNSIGNED16))

    def apply_raw(self, values: dict[str, int]) -> int:
        st = self.profile.staging
        idx = st["index"]
        params = self.profile.params
        try:
            self._write(idx, st["stage_subindex"], 1, DataType.UNSIGNED8)
            for name, raw in values.items():
                pm = params[name]
                self._write(pm.index, pm.subindex, raw, _DT[pm.type])
            self._write(idx, st["commit_subindex"], 1, DataType.UNSIGNED8)
            self._write(idx, st["stage_subindex"], 0, DataType.UNSIGNED8)
        except SdoAbortError as exc:
            try:
                self._write(idx, st["discard_subindex"], 1, DataType.UNSIGNED8)
                self._write(idx, st["stage_subindex"], 0, DataType.UNSIGNED8)
            except (ProtocolError, LinkError):
                pass
            raise ApplyError(
                f"{self.description} refused a parameter write: 0x{exc.index:04X}:"
                f"{exc.subindex:02X} abort 0x{exc.code:08X} ({exc.meaning})") from None
        for name, raw in values.items():
            got = self.read_raw(params[name])
            if got != raw:
                raise ApplyError(
                    f"{self.description}: read-back of {name} gave {got}, wrote {raw}")
        return self.param_set_counter()

    # -- log --------------------------------------------------------------------------------
    def set_log_chunk(self, count: int) -> None:
        lg = self.profile.log
        self._write(lg["index"], lg["max_per_read_subindex"], count, DataType.UNSIGNED16)

    def log_bounds(self) -> tuple[int, int]:
        lg = self.profile.log
        oldest = self._read(lg["index"], lg["oldest_subindex"], DataType.UNSIGNED32)
        newest = self._read(lg["index"], lg["newest_subindex"], DataType.UNSIGNED32)
        # An empty log reports 0xFFFFFFFF (-1 as UNSIGNED32) for both.
        return _seq(oldest), _seq(newest)

    def read_log(self, from_seq: int, max_count: int) -> np.ndarray:
        """The records from ``from_seq`` on. A transfer broken on the way (a lost frame, a
        timeout, a server still inside the previous transfer) is read again from ``from_seq``,
        the last good sequence number, up to LOG_READ_ATTEMPTS times before DriveLost or
        LinkError; each repeat is counted in ``log_retries``."""
        lg = self.profile.log
        for attempt in range(1, LOG_READ_ATTEMPTS + 1):
            try:
                self._write(lg["index"], lg["read_seq_subindex"], from_seq, DataType.UNSIGNED32)
                data = (self._sdo.upload_block(lg["index"], lg["records_subindex"])
                        if self._block else self._sdo.upload(lg["index"], lg["records_subindex"]))
                break
            except (SdoTimeoutError, DriveLost):
                if attempt == LOG_READ_ATTEMPTS:
                    raise DriveLost(f"no answer from {self.description} (log upload timed out "
                                    f"{LOG_READ_ATTEMPTS} times from record {from_seq})") from None
            except SdoAbortError as exc:
                if exc.code in (0x08000020, 0x06090032):  # overwritten before it was read
                    raise LogOverrun(f"{self.description}: log record {from_seq} was overwritten "
                                     f"before it was read ({exc.meaning})") from None
                if exc.code not in _TRANSFER_BROKEN or attempt == LOG_READ_ATTEMPTS:
                    raise LinkError(f"{self.description} refused the log read: abort "
                                    f"0x{exc.code:08X} ({exc.meaning})") from None
            self.log_retries += 1
        # Every record of the upload is returned, also beyond max_count: a drive that logged
        # more since the caller read the newest seq sends them, and dropping them would lose them.
        return decode_records(data)

    # -- CiA 402 ----------------------------------------------------------------------------
    def statusword(self) -> int:
        return int(self._read(0x6041, 0, DataType.UNSIGNED16))

    def write_controlword(self, value: int) -> None:
        self._write(0x6040, 0, value, DataType.UNSIGNED16)

    def prepare_enable(self) -> None:
        self._send(nmt_cobid(), bytes([0x01, self.node_id]))  # NMT start: OPERATIONAL

    def start_program(self, program: str) -> None:
        tr = self.profile.test_run
        self._write(tr["index"], tr["program_subindex"], self.program_number(program),
                    DataType.UNSIGNED8)
        self._write(0x6060, 0, int(tr["mode_of_operation"]), DataType.INTEGER8)

    # -- the fast look ------------------------------------------------------------------------
    def fast_look(self, seconds: float) -> FastLook | None:
        """Start the drive's capture (0x2F31) by SDO, ``advance(seconds)`` (SYNCs in lockstep,
        else wall time), wait for it to finish, upload the samples. None when the drive has no
        such object (a drive of another family: abort 0x06020000 / 0x06090011), remembered
        for the next call."""
        if self._no_capture:
            return None
        C = CaptureSub
        try:
            servo_hz = self._read(CAPTURE_INDEX, C.SERVO_RATE_HZ, DataType.UNSIGNED32)
            capacity = self._read(CAPTURE_INDEX, C.CAPACITY, DataType.UNSIGNED32)
        except SdoAbortError as exc:
            if exc.code in (0x06020000, 0x06090011):
                self._no_capture = True
                return None
            raise LinkError(f"{self.description} refused the capture: abort 0x{exc.code:08X} "
                            f"({exc.meaning})") from None
        if self._lockstep:
            cycles = max(1, int(round(seconds / self._cycle_s)))
            seconds = cycles * self._cycle_s
        rate_hz, n = fast_look_plan(seconds, float(servo_hz), int(capacity))
        try:
            self._write(CAPTURE_INDEX, C.CONTROL, 0, DataType.UNSIGNED8)
            self._write(CAPTURE_INDEX, C.RATE_HZ, rate_hz, DataType.UNSIGNED32)
            self._write(CAPTURE_INDEX, C.SAMPLE_COUNT, n, DataType.UNSIGNED32)
            self._write(CAPTURE_INDEX, C.CONTROL, 1, DataType.UNSIGNED8)
            self.advance(seconds)
            self._wait_capture(n, seconds)
            self._write(CAPTURE_INDEX, C.READ_OFFSET, 0, DataType.UNSIGNED32)
            chunks, got = [], 0
            while got < n:
                data = self.upload_domain(CAPTURE_INDEX, C.DATA)
                if not data:
                    break
                chunks.append(data)
                got += len(data) // CAPTURE_SAMPLE_SIZE
        except SdoAbortError as exc:
            raise LinkError(f"{self.description} refused the capture: 0x{exc.index:04X}:"
                            f"{exc.subindex:02X} abort 0x{exc.code:08X} ({exc.meaning})") from None
        samples = decode_capture_samples(b"".join(chunks))
        if len(samples) != n:
            raise LinkError(f"{self.description}: the capture gave {len(samples)} samples, "
                            f"{n} were asked for")
        return FastLook.from_samples(float(servo_hz) / round(servo_hz / rate_hz), samples)

    def _wait_capture(self, n: int, seconds: float) -> None:
        """Until 0x2F31 shows DONE. In lockstep the drive answers the read after it has
        simulated the SYNCs sent before it, so the first read shows DONE (no extra drive time
        is spent here); a wall-clock drive may need a little more than ``seconds``."""
        deadline = time.monotonic() + max(2.0, 0.5 * seconds)
        while True:
            status = self._read(CAPTURE_INDEX, CaptureSub.STATUS, DataType.UNSIGNED8)
            if status == CaptureStatus.DONE:
                return
            if status != CaptureStatus.RECORDING or time.monotonic() > deadline:
                recorded = self._read(CAPTURE_INDEX, CaptureSub.RECORDED, DataType.UNSIGNED32)
                raise LinkError(f"{self.description}: the capture did not finish ({recorded} "
                                f"of {n} samples, status {status})")
            interrupt.sleep(0.01)

    # -- time -------------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        interrupt.check()
        if self._lockstep:
            n = max(1, int(round(seconds / self._cycle_s)))
            cobid = sync_cobid()
            for _ in range(n):
                self._send(cobid, b"")
        else:
            interrupt.sleep(seconds)
        self.check_alive()
