"""The sine sweep over CANopen: the drive's own signal generator (0x2F20) and trace (0x2F30).

For each frequency of the sweep (log-spaced, ``pipeline.SweepConfig``) the master writes the
amplitude [um/s], the frequency [mHz] and the settle time [ms] of the generator and the sample
count of the trace, starts the generator, lets the drive run (SYNC frames for a drive in sync
timing, the wall clock otherwise) until the trace says done, uploads the trace DOMAIN (block
upload) and estimates the response with the least-squares fit of Zhao et al. (2015) eqs. 12-15
(``sinefit.frequency_point``) on the commanded and the measured velocity, sampled at the same
instants. The velocity ratio needs no unit conversion (both are um/s).

The drive must be in Operation enabled in a velocity mode (PV or CSV) with the axis free to
move: ``prepare_drive`` puts it there (mode PV, target 0) and the sweep refuses to start
otherwise, as the drive itself does (abort 0x08000022).

Bad input is refused before a frame is sent where the master can tell (a frequency at or above
the trace's Nyquist limit, a record longer than the trace buffer), and the drive's aborts are
translated into messages that say what to change.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from protocol.cia402 import OpMode
from protocol.errors import SdoAbortCode, SdoAbortError
from protocol.od import DataType
from protocol.vendor import (FEED_INDEX, GENERATOR_INDEX, TRACE_INDEX, TRACE_SAMPLE_SIZE,
                             GeneratorStatus, GeneratorSub, TraceSub, decode_trace_samples)
from tools.model import IdentError
from tools.model.pipeline import Sweep, SweepConfig
from tools.model.sinefit import frequency_point
from tools.links.base import LinkError, state_name

__all__ = ["TraceInfo", "feed_um_per_rev", "trace_info", "prepare_drive", "sweep_plan",
           "sweep_over_canopen", "SweepRefused"]

MODE_PV, MODE_CSV = int(OpMode.PV), int(OpMode.CSV)

U8, U16, U32, I8, I32 = (DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32,
                         DataType.INTEGER8, DataType.INTEGER32)

_STATUS = {status: status.name.lower() for status in GeneratorStatus}


class SweepRefused(IdentError):
    """The sweep cannot run as asked (drive state, trace limits); the message says why."""


@dataclass(frozen=True)
class TraceInfo:
    rate_hz: int
    capacity: int
    max_per_read: int


def feed_um_per_rev(link) -> float:
    """Linear travel per motor revolution from 0x6092 (feed / shaft revolutions) [um/rev]."""
    feed = link.read_object(FEED_INDEX, 1, U32)
    revs = link.read_object(FEED_INDEX, 2, U32)
    if feed <= 0 or revs <= 0:
        raise IdentError(f"{link.description} reports a feed constant of {feed} um per {revs} "
                         "revolutions: 0x6092 must be positive")
    return feed / revs


def trace_info(link) -> TraceInfo:
    try:
        rate = link.read_object(TRACE_INDEX, TraceSub.RATE_HZ, U32)
        cap = link.read_object(TRACE_INDEX, TraceSub.CAPACITY, U32)
        per = link.read_object(TRACE_INDEX, TraceSub.MAX_PER_READ, U16)
    except SdoAbortError as exc:
        raise SweepRefused(
            f"{link.description} has no trace object 0x{TRACE_INDEX:04X} (abort 0x{exc.code:08X}, "
            f"{exc.meaning}): identification needs a drive with a signal generator and a "
            "trace (the emulated drive has both)") from None
    return TraceInfo(int(rate), int(cap), int(per))


def prepare_drive(link, mode: int = MODE_PV) -> None:
    """Velocity mode with target 0, then the CiA 402 walk to Operation enabled."""
    link.write_object(0x60FF, 0, 0, I32)
    link.write_object(0x6060, 0, mode, I8)
    link.enable()


def _frequencies(cfg: SweepConfig) -> np.ndarray:
    f = np.logspace(math.log10(cfg.f_min_hz), math.log10(cfg.f_max_hz), cfg.count)
    return np.round(f * 1000.0) / 1000.0          # the generator's 1 mHz resolution


def sweep_plan(cfg: SweepConfig, rate_hz: float, capacity: int) -> list[tuple[float, int, float]]:
    """(frequency [Hz], samples, settle [s]) per point; SweepRefused when one cannot be traced."""
    if not (0 < cfg.f_min_hz < cfg.f_max_hz and cfg.count >= 2):
        raise SweepRefused("the sweep needs 0 < f_min < f_max and at least 2 frequencies")
    if cfg.f_max_hz >= rate_hz / 2:
        raise SweepRefused(
            f"sweep top {cfg.f_max_hz:g} Hz is at or above the trace's Nyquist limit "
            f"{rate_hz / 2:g} Hz (trace rate {rate_hz:g} Hz): lower --f-max or raise the trace "
            "rate (--trace-rate)")
    plan = []
    for f in _frequencies(cfg):
        periods = max(2, math.ceil(cfg.record_s * f))
        n = int(round(periods * rate_hz / f))
        if n > capacity:
            raise SweepRefused(
                f"{periods} periods of {f:g} Hz at {rate_hz:g} Hz are {n} samples, more than the "
                f"drive's trace buffer holds ({capacity}): raise --f-min, shorten --record or "
                "lower the trace rate")
        plan.append((float(f), n, max(cfg.settle_periods / f, cfg.min_settle_s)))
    return plan


def _refusal(link, exc: SdoAbortError, what: str) -> SweepRefused:
    if exc.code == SdoAbortCode.CANNOT_STORE_DEVICE_STATE:
        sw = link.statusword()
        mode = link.read_object(0x6061, 0, I8)
        return SweepRefused(
            f"{link.description} refused {what} (abort 0x08000022, present device state): the "
            f"drive is in {state_name(sw)} (statusword 0x{sw:04X}) in mode {mode}; the "
            "generator runs only in OPERATION ENABLED in velocity mode (PV 3 or CSV 9)")
    where = f"0x{exc.index:04X}:{exc.subindex:02X}"
    hint = {
        (GENERATOR_INDEX, GeneratorSub.FREQUENCY_MHZ):
            "the frequency is at or above the trace's Nyquist limit (rate / 2)",
        (TRACE_INDEX, TraceSub.SAMPLE_COUNT): "the sample count is beyond the drive's trace buffer",
        (TRACE_INDEX, TraceSub.RATE_HZ): "the trace rate must divide the drive's servo rate",
    }.get((exc.index, exc.subindex), exc.meaning)
    return SweepRefused(f"{link.description} refused {what} at {where}: abort "
                        f"0x{exc.code:08X} ({hint})")


def _run_point(link, f_hz: float, n: int, settle_s: float, amp_um_s: int, rate_hz: int,
               timeout_s: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        link.write_object(TRACE_INDEX, TraceSub.SAMPLE_COUNT, n, U32)
        link.write_object(GENERATOR_INDEX, GeneratorSub.AMPLITUDE_UM_S, amp_um_s, U32)
        link.write_object(GENERATOR_INDEX, GeneratorSub.FREQUENCY_MHZ, int(round(f_hz * 1000.0)),
                          U32)
        link.write_object(GENERATOR_INDEX, GeneratorSub.SETTLE_MS,
                          int(math.ceil(settle_s * 1000.0)), U16)
        link.write_object(GENERATOR_INDEX, GeneratorSub.CONTROL, 1, U8)
    except SdoAbortError as exc:
        raise _refusal(link, exc, f"the sine at {f_hz:g} Hz") from None
    run_s = math.ceil(settle_s * 1000.0) / 1000.0 + n / rate_hz
    deadline = time.monotonic() + timeout_s + (0.0 if link.lockstep else 2.0 * run_s)
    link.advance(run_s)
    while True:
        status = link.read_object(GENERATOR_INDEX, GeneratorSub.STATUS, U8)
        if status == GeneratorStatus.DONE:
            break
        if status in (GeneratorStatus.IDLE, GeneratorStatus.ABORTED):
            sw = link.statusword()
            raise SweepRefused(
                f"{link.description}: the sine at {f_hz:g} Hz ended {_STATUS[status]} before the "
                f"trace was complete (drive now {state_name(sw)}, statusword 0x{sw:04X})")
        if time.monotonic() > deadline:
            raise LinkError(f"{link.description}: the trace at {f_hz:g} Hz did not complete "
                            f"(generator status {_STATUS.get(status, status)})")
        link.advance(0.01)
    link.write_object(TRACE_INDEX, TraceSub.READ_OFFSET, 0, U32)
    chunks = []
    got = 0
    while got < n:
        data = link.upload_domain(TRACE_INDEX, TraceSub.DATA)
        if len(data) % TRACE_SAMPLE_SIZE or not data:
            raise LinkError(f"{link.description}: trace upload of {len(data)} bytes is not a "
                            f"whole number of {TRACE_SAMPLE_SIZE}-byte samples")
        chunks.append(data)
        got += len(data) // TRACE_SAMPLE_SIZE
    samples = decode_trace_samples(b"".join(chunks))[:n]
    return samples["cmd_vel_um_s"].astype(float), samples["act_vel_um_s"].astype(float)


def sweep_over_canopen(link, cfg: SweepConfig = SweepConfig(),
                       rate_hz: int | None = None,
                       progress: Callable[[str], None] | None = None,
                       point_timeout_s: float = 30.0) -> tuple[Sweep, dict]:
    """Run the sweep on a drive already in Operation enabled in velocity mode.

    ``cfg.amplitude_radps`` is converted to um/s with the feed constant. ``rate_hz`` sets the
    trace rate first (None: the drive's setting). Returns the ``Sweep`` (complex omega / command
    per frequency) and figures: wall time, simulated time, samples and bytes uploaded.
    """
    if rate_hz is not None:
        try:
            link.write_object(TRACE_INDEX, TraceSub.RATE_HZ, int(rate_hz), U32)
        except SdoAbortError as exc:
            raise SweepRefused(
                f"{link.description} refused the trace rate {rate_hz} Hz (abort "
                f"0x{exc.code:08X}, {exc.meaning}): it must divide the drive's servo rate") from None
    info = trace_info(link)
    feed = feed_um_per_rev(link)
    amp_um_s = int(round(cfg.amplitude_radps * feed / (2.0 * math.pi)))
    if amp_um_s < 1:
        raise SweepRefused(f"amplitude {cfg.amplitude_radps} rad/s is below 1 um/s on this axis")
    sw = link.statusword()
    if state_name(sw) != "OPERATION ENABLED":
        raise SweepRefused(
            f"{link.description} is in {state_name(sw)} (statusword 0x{sw:04X}): the sweep needs "
            "OPERATION ENABLED in velocity mode (PV or CSV)")
    plan = sweep_plan(cfg, info.rate_hz, info.capacity)
    freqs = np.array([p[0] for p in plan])
    h = np.empty(len(plan), dtype=complex)
    wall0 = time.perf_counter()
    samples = 0
    sim_s = 0.0
    for i, (f, n, settle) in enumerate(plan):
        u, y = _run_point(link, f, n, settle, amp_um_s, info.rate_hz, point_timeout_s)
        t = (np.arange(n) + 1) / info.rate_hz
        h[i] = frequency_point(t, u, y, f)
        samples += n
        sim_s += math.ceil(settle * 1000.0) / 1000.0 + n / info.rate_hz
        if progress is not None:
            progress(f"sweep {i + 1}/{len(plan)}: {f:7.3f} Hz  {20 * math.log10(abs(h[i])):6.2f} dB"
                     f"  {math.degrees(np.angle(h[i])):7.1f} deg  ({n} samples)")
    wall = time.perf_counter() - wall0
    figures = {"wall_s": wall, "simulated_s": sim_s, "samples": samples,
               "bytes_uploaded": samples * TRACE_SAMPLE_SIZE, "trace_rate_hz": info.rate_hz,
               "amplitude_um_s": amp_um_s, "feed_um_per_rev": feed}
    return Sweep(freqs, h, samples, sim_s), figures
