"""PDOs (CiA 301 7.2.2): communication and mapping records, packing, scheduling.

Objects: RPDO communication 0x1400+k, RPDO mapping 0x1600+k, TPDO communication
0x1800+k, TPDO mapping 0x1A00+k (k = PDO number - 1). Communication sub-entries:
1 COB-ID (bit 31 = not valid, bit 30 = no RTR, bit 29 = 29-bit id), 2 transmission
type, 3 inhibit time (100 us), 5 event timer (ms). Mapping sub0 = count, sub1..8 =
``index << 16 | subindex << 8 | bits``.

Reconfiguration follows the standard sequence (invalidate, count 0, entries, count n,
validate). Choices where practice differs (same as CANopenNode):
- changing a mapping entry or the count while the PDO is valid, or an entry while the
  count is not 0, aborts 0x06010000 (unsupported access);
- changing the CAN-ID of a valid PDO, a 29-bit id, a restricted CAN-ID, the inhibit
  time of a valid TPDO, or a transmission type other than 0-240/254/255 aborts 0x06090030;
- mapping an object that is not PDO-mappable, not readable (TPDO) or writable (RPDO),
  or with a bit length other than the object's size aborts 0x06040041; a missing object
  0x06020000/0x06090011; more than 64 bits in total 0x06040042.
Not implemented: RTR-triggered TPDOs (types 252/253), dummy mapping, SYNC start value,
RPDO deadline monitoring (event timer of an RPDO is stored but not watched).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.cobid import check_node_id, rpdo_cobid, tpdo_cobid
from protocol.emcy import EmcyCode
from protocol.heartbeat import TIME_EPSILON_S
from protocol.errors import PdoError, SdoAbortCode, SdoAbortError
from protocol.od import Access, DataType, ObjectDictionary, OdEntry

PDO_NOT_VALID = 1 << 31
RTR_NOT_ALLOWED = 1 << 30
FRAME_29BIT = 1 << 29
MAX_MAPPED = 8
MAX_BITS = 64

COMM_BASE = {"rpdo": 0x1400, "tpdo": 0x1800}
MAP_BASE = {"rpdo": 0x1600, "tpdo": 0x1A00}

# CiA 301 restricted CAN-IDs (table 75): a PDO may not be validated on these
_RESTRICTED = [(0x000, 0x000), (0x001, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F),
               (0x6E0, 0x6FF), (0x701, 0x77F), (0x780, 0x7FF)]


class TransmissionType:
    """Transmission type values (sub2)."""

    SYNC_ACYCLIC = 0        # at SYNC, only after an event
    SYNC_MAX = 240          # 1..240: every n-th SYNC
    EVENT_MANUFACTURER = 254
    EVENT_PROFILE = 255


def _kind(kind: str) -> str:
    if kind not in COMM_BASE:
        raise PdoError(f"PDO kind must be 'rpdo' or 'tpdo', got {kind!r}")
    return kind


def comm_index(kind: str, n: int) -> int:
    return COMM_BASE[_kind(kind)] + n - 1


def map_index(kind: str, n: int) -> int:
    return MAP_BASE[_kind(kind)] + n - 1


def mapping_value(index: int, subindex: int, bits: int) -> int:
    """The UNSIGNED32 of one mapping entry."""
    return (index & 0xFFFF) << 16 | (subindex & 0xFF) << 8 | (bits & 0xFF)


def split_mapping(value: int) -> tuple[int, int, int]:
    return value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF


def is_restricted(can_id: int) -> bool:
    return any(lo <= can_id <= hi for lo, hi in _RESTRICTED)


def pdo_count(od: ObjectDictionary, kind: str) -> int:
    n = 0
    while n < 512 and comm_index(kind, n + 1) in od:
        n += 1
    return n


# --- objects -----------------------------------------------------------------------
def add_pdo_objects(od: ObjectDictionary, node_id: int, n_rpdo: int = 4, n_tpdo: int = 4) -> None:
    """Add the communication and mapping records with their validation hooks.

    PDOs 1-4 get the predefined COB-IDs, all start not valid (bit 31) with nothing
    mapped; TPDOs carry bit 30 (no RTR). :func:`set_default_mapping` configures them.
    """
    check_node_id(node_id)
    for kind, count in (("rpdo", n_rpdo), ("tpdo", n_tpdo)):
        if not 0 <= count <= 512:
            raise ValueError(f"{kind} count must be 0..512, got {count}")
        for n in range(1, count + 1):
            base = (rpdo_cobid if kind == "rpdo" else tpdo_cobid)(n, node_id) if n <= 4 else 0
            cobid = PDO_NOT_VALID | base | (RTR_NOT_ALLOWED if kind == "tpdo" else 0)
            ci, mi = comm_index(kind, n), map_index(kind, n)
            label = f"{kind.upper()[0]}PDO{n}"
            od.add_record(ci, f"{label} communication parameter", [
                OdEntry(ci, 1, "COB-ID", DataType.UNSIGNED32, Access.RW, cobid),
                OdEntry(ci, 2, "Transmission type", DataType.UNSIGNED8, Access.RW, 255),
                OdEntry(ci, 3, "Inhibit time", DataType.UNSIGNED16, Access.RW, 0, unit="100 us"),
                OdEntry(ci, 5, "Event timer", DataType.UNSIGNED16, Access.RW, 0, unit="ms"),
            ])
            od.add_record(mi, f"{label} mapping parameter", [
                OdEntry(mi, 0, "Number of mapped objects", DataType.UNSIGNED8, Access.RW, 0,
                        min=0, max=MAX_MAPPED)] + [
                OdEntry(mi, s, f"Mapped object {s}", DataType.UNSIGNED32, Access.RW, 0)
                for s in range(1, MAX_MAPPED + 1)])
            _install_hooks(od, kind, n)


def _valid(od: ObjectDictionary, kind: str, n: int) -> bool:
    return not od.get((comm_index(kind, n), 1)) & PDO_NOT_VALID


def _install_hooks(od: ObjectDictionary, kind: str, n: int) -> None:
    ci, mi = comm_index(kind, n), map_index(kind, n)

    def cobid_hook(value: int) -> None:
        if value & FRAME_29BIT or value & 0x1FFFF800:
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 1, "only 11-bit CAN-IDs are supported")
        if value & PDO_NOT_VALID:
            return
        old = od.get((ci, 1))
        if not old & PDO_NOT_VALID and (old & 0x7FF) != (value & 0x7FF):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 1,
                                "the CAN-ID of a valid PDO cannot change: set bit 31 first")
        if is_restricted(value & 0x7FF):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 1,
                                f"CAN-ID 0x{value & 0x7FF:03X} is restricted")

    def trans_hook(value: int) -> None:
        if not (value <= TransmissionType.SYNC_MAX or value in (254, 255)):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 2,
                                "transmission types 0-240, 254 and 255 are supported")

    def inhibit_hook(value: int) -> None:
        if kind == "tpdo" and _valid(od, kind, n):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 3,
                                "the inhibit time of a valid TPDO cannot change")

    def count_hook(value: int) -> None:
        if _valid(od, kind, n):
            raise SdoAbortError(SdoAbortCode.UNSUPPORTED_ACCESS, mi, 0, "PDO is valid: set bit 31 first")
        entries = [od.get((mi, s)) for s in range(1, value + 1)]
        check_mapping(od, kind, entries, index=mi)

    od.on_write((ci, 1), cobid_hook)
    od.on_write((ci, 2), trans_hook)
    od.on_write((ci, 3), inhibit_hook)
    od.on_write((mi, 0), count_hook)
    for s in range(1, MAX_MAPPED + 1):
        def entry_hook(value: int, s=s) -> None:
            if _valid(od, kind, n):
                raise SdoAbortError(SdoAbortCode.UNSUPPORTED_ACCESS, mi, s, "PDO is valid: set bit 31 first")
            if od.get((mi, 0)) != 0:
                raise SdoAbortError(SdoAbortCode.UNSUPPORTED_ACCESS, mi, s,
                                    "write 0 to the number of mapped objects first")
            if value:
                check_mapping(od, kind, [value], index=mi, sub=s)
        od.on_write((mi, s), entry_hook)


def check_mapping(od: ObjectDictionary, kind: str, entries: list[int], *, index: int = 0,
                  sub: int = 0) -> int:
    """Validate mapping values for ``kind``; returns the total bits or raises SdoAbortError."""
    total = 0
    for value in entries:
        obj_index, obj_sub, bits = split_mapping(value)
        if value == 0:
            raise SdoAbortError(SdoAbortCode.NOT_MAPPABLE, index, sub,
                                "an empty mapping entry is counted: write the entries first")
        try:
            entry = od.entry((obj_index, obj_sub))
        except SdoAbortError as exc:
            raise SdoAbortError(exc.code, index, sub,
                                f"mapped object 0x{obj_index:04X}:{obj_sub:02X} does not exist") from None
        direction_ok = entry.readable if kind == "tpdo" else entry.writable
        if not entry.pdo_mappable or not direction_ok or bits != entry.size_bits:
            raise SdoAbortError(SdoAbortCode.NOT_MAPPABLE, index, sub,
                                f"0x{obj_index:04X}:{obj_sub:02X} ({bits} bits) cannot be mapped to a {kind}")
        total += bits
        if total > MAX_BITS:
            raise SdoAbortError(SdoAbortCode.PDO_TOO_LONG, index, sub, f"{total} bits > 64")
    return total


def set_default_mapping(od: ObjectDictionary, kind: str, n: int,
                        entries: list[tuple[int, int, int]], *, cobid: int | None = None,
                        trans_type: int | None = None, inhibit_100us: int | None = None,
                        event_timer_ms: int | None = None, enabled: bool = True) -> None:
    """Configure PDO ``n`` locally (the device's defaults): mapping ``[(index, sub, bits)]``
    and communication parameters. ``cobid`` is the 11-bit CAN-ID (default: keep the current
    one). Validates like a remote write and raises SdoAbortError when the mapping is refused.
    """
    ci, mi = comm_index(kind, n), map_index(kind, n)
    od.entry((ci, 1))
    if len(entries) > MAX_MAPPED:
        raise SdoAbortError(SdoAbortCode.PDO_TOO_LONG, mi, 0, f"{len(entries)} entries > 8")
    values = [mapping_value(*e) for e in entries]
    check_mapping(od, kind, values, index=mi)
    old = od.get((ci, 1))
    can_id = (old & 0x7FF) if cobid is None else cobid
    if not 0 <= can_id <= 0x7FF:
        raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 1, "only 11-bit CAN-IDs are supported")
    if enabled and is_restricted(can_id):
        raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 1, f"CAN-ID 0x{can_id:03X} is restricted")
    if trans_type is not None:
        if not (trans_type <= 240 or trans_type in (254, 255)):
            raise SdoAbortError(SdoAbortCode.VALUE_RANGE, ci, 2, "unsupported transmission type")
        od.set((ci, 2), trans_type)
    if inhibit_100us is not None:
        od.set((ci, 3), inhibit_100us)
    if event_timer_ms is not None:
        od.set((ci, 5), event_timer_ms)
    for s in range(1, MAX_MAPPED + 1):
        od.set((mi, s), values[s - 1] if s <= len(values) else 0)
    od.set((mi, 0), len(values))
    od.set((ci, 1), (old & RTR_NOT_ALLOWED) | can_id | (0 if enabled else PDO_NOT_VALID))


# --- packing -----------------------------------------------------------------------
def mapping(od: ObjectDictionary, kind: str, n: int) -> list[tuple[int, int, int]]:
    """The mapped objects of PDO ``n`` as [(index, sub, bits)]."""
    mi = map_index(kind, n)
    try:
        count = od.get((mi, 0))
        return [split_mapping(od.get((mi, s))) for s in range(1, count + 1)]
    except SdoAbortError:
        raise PdoError(f"{kind.upper()}{n} does not exist") from None


def pack_pdo(od: ObjectDictionary, kind: str, n: int) -> bytes:
    """The payload of PDO ``n``: mapped values, least significant bit first, in map order."""
    acc = 0
    offset = 0
    for index, sub, bits in mapping(od, kind, n):
        try:
            raw = od.read_raw(index, sub)
        except SdoAbortError as exc:
            raise PdoError(f"{kind.upper()}{n}: {exc}", aborts=(exc,)) from None
        acc |= (int.from_bytes(raw, "little") & ((1 << bits) - 1)) << offset
        offset += bits
    return acc.to_bytes((offset + 7) // 8, "little")


def unpack_pdo(od: ObjectDictionary, kind: str, n: int, data: bytes) -> None:
    """Write the values of a received PDO through the dictionary (access, range, hooks).

    A frame shorter than the mapping raises PdoError (emcy_code 0x8210) and writes
    nothing; extra bytes are ignored. Objects refusing their value are skipped and
    reported together in one PdoError after the others were written.
    """
    entries = mapping(od, kind, n)
    total = sum(bits for _, _, bits in entries)
    if len(data) * 8 < total:
        raise PdoError(f"{kind.upper()}{n}: {len(data)} bytes, mapping needs {(total + 7) // 8}",
                       emcy_code=EmcyCode.PDO_LENGTH)
    acc = int.from_bytes(bytes(data), "little")
    offset = 0
    aborts = []
    for index, sub, bits in entries:
        value = (acc >> offset) & ((1 << bits) - 1)
        offset += bits
        try:
            od.write_raw(index, sub, value.to_bytes((bits + 7) // 8, "little"))
        except SdoAbortError as exc:
            aborts.append(exc)
    if aborts:
        raise PdoError(f"{kind.upper()}{n}: {len(aborts)} mapped object(s) refused: {aborts[0]}",
                       aborts=tuple(aborts))


# --- scheduling --------------------------------------------------------------------
@dataclass(slots=True)
class _Tx:
    sync_count: int = 0
    pending: bool = True          # event-driven TPDOs send once when they start
    last_sent_s: float | None = None
    next_event_s: float | None = None


class PdoScheduler:
    """Decides when TPDOs go out and applies received RPDOs; call only in OPERATIONAL.

    - ``on_sync(counter)``: applies the buffered synchronous RPDOs (types 0-240), then
      returns the synchronous TPDOs due: type 0 after :meth:`trigger`, type n every n-th SYNC.
    - ``on_time(now_s)``: event-driven TPDOs (254/255) due by the event timer or a trigger,
      never closer than the inhibit time; each starts with one transmission. Call
      ``sent(cobid, t_s)`` once a frame is on the bus: the inhibit time counts from then.
    - ``on_rpdo(can_id, data)``: True when a valid RPDO has this COB-ID; events (254/255)
      are applied at once, synchronous ones at the next SYNC. Failures are kept in
      ``errors`` (newest last, at most 32) for the device to report as EMCY; the RPDOs whose
      last frame was too short (0x8210) are in ``length_faults`` until a frame of the right
      length comes (the device then reports the error gone).
    Communication parameters are read from the dictionary on every call, so a
    reconfiguration takes effect immediately.
    """

    def __init__(self, od: ObjectDictionary) -> None:
        self.od = od
        self.n_rpdo = pdo_count(od, "rpdo")
        self.n_tpdo = pdo_count(od, "tpdo")
        self.errors: list[PdoError] = []
        self.length_faults: set[int] = set()     # RPDOs whose last frame was too short
        self.reset()

    def reset(self) -> None:
        """Forget timers and buffered RPDOs (call on every NMT state change)."""
        self._tx = {n: _Tx() for n in range(1, self.n_tpdo + 1)}
        self._rx_buffer: dict[int, bytes] = {}

    def trigger(self, n: int) -> None:
        """An application event for TPDO ``n`` (change of state)."""
        self._tx[n].pending = True

    def _comm(self, kind: str, n: int) -> tuple[int, int]:
        ci = comm_index(kind, n)
        return self.od.get((ci, 1)), self.od.get((ci, 2))

    def _record(self, exc: PdoError) -> None:
        self.errors.append(exc)
        del self.errors[:-32]

    def _apply(self, n: int, data: bytes) -> None:
        """Unpack RPDO ``n``; a length error is kept in ``length_faults`` until that RPDO
        comes with the right length (the error is gone, CiA 301)."""
        try:
            unpack_pdo(self.od, "rpdo", n, data)
        except PdoError as exc:
            self._record(exc)
            if exc.emcy_code == EmcyCode.PDO_LENGTH:
                self.length_faults.add(n)
                return
        self.length_faults.discard(n)

    def _send(self, n: int, cobid: int) -> tuple[int, bytes] | None:
        if self.od.get((map_index("tpdo", n), 0)) == 0:
            return None
        try:
            return cobid & 0x7FF, pack_pdo(self.od, "tpdo", n)
        except PdoError as exc:
            self._record(exc)
            return None

    def on_sync(self, counter: int | None = None) -> list[tuple[int, bytes]]:
        for n, data in sorted(self._rx_buffer.items()):
            self._apply(n, data)
        self._rx_buffer.clear()
        out = []
        for n, tx in self._tx.items():
            cobid, tt = self._comm("tpdo", n)
            if cobid & PDO_NOT_VALID or tt > TransmissionType.SYNC_MAX:
                continue
            if tt == TransmissionType.SYNC_ACYCLIC:
                due = tx.pending
            else:
                tx.sync_count += 1
                due = tx.sync_count >= tt
            if due:
                tx.sync_count = 0
                tx.pending = False
                frame = self._send(n, cobid)
                if frame is not None:
                    out.append(frame)
        return out

    def on_time(self, now_s: float) -> list[tuple[int, bytes]]:
        out = []
        for n, tx in self._tx.items():
            cobid, tt = self._comm("tpdo", n)
            if cobid & PDO_NOT_VALID or tt <= TransmissionType.SYNC_MAX:
                continue
            ci = comm_index("tpdo", n)
            inhibit_s = self.od.get((ci, 3)) * 100e-6
            event_s = self.od.get((ci, 5)) / 1000.0
            if event_s > 0:
                if tx.next_event_s is None:
                    tx.next_event_s = now_s + event_s
                elif now_s >= tx.next_event_s - TIME_EPSILON_S:
                    tx.pending = True
            if not tx.pending:
                continue
            if tx.last_sent_s is not None and now_s - tx.last_sent_s < inhibit_s - TIME_EPSILON_S:
                continue
            tx.pending = False
            tx.last_sent_s = now_s
            if event_s > 0:
                tx.next_event_s = now_s + event_s
            frame = self._send(n, cobid)
            if frame is not None:
                out.append(frame)
        return out

    def sent(self, cobid: int, t_s: float) -> None:
        """The event-driven TPDO with ``cobid`` reached the bus at ``t_s`` (after the send
        returned): the inhibit time counts from here, not from the decision in
        :meth:`on_time`, so a frame that left late does not bring the next one closer."""
        for n, tx in self._tx.items():
            own, tt = self._comm("tpdo", n)
            if (own & 0x7FF) == (cobid & 0x7FF) and tt > TransmissionType.SYNC_MAX \
                    and tx.last_sent_s is not None:
                tx.last_sent_s = max(tx.last_sent_s, t_s)

    def on_rpdo(self, can_id: int, data: bytes) -> bool:
        for n in range(1, self.n_rpdo + 1):
            cobid, tt = self._comm("rpdo", n)
            if cobid & PDO_NOT_VALID or (cobid & 0x7FF) != can_id:
                continue
            if tt <= TransmissionType.SYNC_MAX:
                self._rx_buffer[n] = bytes(data)
            else:
                self._apply(n, data)
            return True
        return False
