"""Between a tuning session and the live page's browsers: never blocks the session.

The session calls the hub (``TuningSession(observer=hub)``) with each event: ``started``,
``samples`` (a batch of the 100 ms log), ``applied`` (a parameter set is on the drive),
``window`` (a decision record), ``state`` and ``finished``. The call only puts the event into a
bounded queue (``put_nowait``); when the queue is full the event is dropped and counted
(``dropped``), so a stalled hub costs the session nothing. A worker thread folds the events into
one state (the last HISTORY_S of samples, the start and current sets, the windows) under a lock.

Browsers do not get a queue each: every client keeps cursors into that state (the index of the
last sample row it got, the number of windows) and takes what is new at most every
SEND_PERIOD_S. A slow browser therefore never holds anything back: it gets a bigger step next
time, and rows that left the 30 s history meanwhile are simply gone for it (dropped updates,
never a delayed window). A new session (the demo's second scenario) starts a new epoch: every
client then gets a whole snapshot.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque

import numpy as np

HISTORY_S = 30.0        # drive time kept for the charts [s]
RECORD_S = 0.1          # one record of the drive's 100 ms log [s]
EVENT_QUEUE = 4096      # events the session may be ahead of the worker before drops
MAX_ROWS = 4096         # rows kept at most (30 s of a 100 ms log is 300)
SEND_PERIOD_S = 0.1     # a client gets an update at most this often (10 per second) ...
IDLE_PERIOD_S = 0.2     # ... and at least this often (the state: progress, time left)

# One chart row: drive time, velocities, their error, following error, torques.
ROW_FIELDS = ("t_s", "cmd_vel_mm_s", "act_vel_mm_s", "vel_err_mm_s", "following_error_mm",
              "cmd_trq_pct", "act_trq_pct")


def _rows(cols: dict) -> list[list[float]]:
    """The chart rows of one batch of log columns (tools.logs.table.COLUMNS)."""
    t = np.asarray(cols["t_s"], dtype=np.float64)
    cmd = np.asarray(cols["cmd_vel_mm_s"], dtype=np.float64)
    act = np.asarray(cols["act_vel_mm_s"], dtype=np.float64)
    table = np.column_stack([t, cmd, act, act - cmd,
                             np.asarray(cols["following_error_mm"], dtype=np.float64),
                             np.asarray(cols["cmd_trq_pct"], dtype=np.float64),
                             np.asarray(cols["act_trq_pct"], dtype=np.float64)])
    return np.round(table, 4).tolist()


def _clean(value):
    """JSON-safe: NaN and infinities become None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class LiveHub:
    """The session's observer and the browsers' source (see the module docstring)."""

    def __init__(self, mode: str = "live", *, controls: bool = False,
                 keep_best: bool | None = None, queue_size: int = EVENT_QUEUE) -> None:
        self.mode = mode                        # "live" or "replay"
        self.controls = controls                # the Stop button does something
        self.keep_best = controls if keep_best is None else keep_best   # ... Keep-best too
        self.dropped = 0                        # events the session's queue could not take
        self.events = 0                         # events taken
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._cond = threading.Condition()
        self._rows: deque = deque(maxlen=MAX_ROWS)      # (index, row)
        self._next_index = 0
        self._epoch = 0
        self._state = self._fresh_state()
        self._wall0 = time.monotonic()
        self._t0_s: float | None = None         # drive time of the session's first record
        self._records_in_window = 0
        self._worker = threading.Thread(target=self._work, name="servotune-live-hub",
                                        daemon=True)
        self._worker.start()

    # -- the session's side: never blocks ------------------------------------------------------
    def __call__(self, kind: str, data: dict) -> None:
        try:
            self._queue.put_nowait((kind, data, time.monotonic()))
        except queue.Full:
            self.dropped += 1

    def put(self, kind: str, data: dict) -> None:
        """An event that must not be dropped (the replay, which may wait): blocks while the
        queue is full."""
        self._queue.put((kind, data, time.monotonic()))

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the worker after the events already queued (bounded wait)."""
        try:
            self._queue.put((None, None, 0.0), timeout=timeout_s)
        except queue.Full:
            return
        self._worker.join(timeout_s)

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait until the worker took every queued event (tests, replay); True if it did."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._queue.unfinished_tasks == 0:
                return True
            time.sleep(0.01)
        return False

    # -- the worker: fold events into the state -------------------------------------------------
    def _fresh_state(self) -> dict:
        return {"mode": self.mode, "controls": self.controls, "keep_best": self.keep_best,
                "state": "waiting for the drive",
                "name": None, "program": None, "drive": None, "start_params": None,
                "params": None, "param_set": None, "windows": [], "max_windows": None,
                "window_n": None, "validate": True, "records": 0, "result": None,
                "error": None, "time_left_s": None, "drive_s_per_wall_s": None,
                "dropped": 0, "t_last_s": None, "scenarios_done": []}

    def _work(self) -> None:
        while True:
            kind, data, wall = self._queue.get()
            try:
                if kind is None:
                    return
                with self._cond:
                    self._fold(kind, data, wall)
                    self.events += 1
                    self._state["dropped"] = self.dropped
                    self._cond.notify_all()
            except Exception:       # noqa: BLE001 - a malformed event must not stop the view
                pass
            finally:
                self._queue.task_done()

    def _fold(self, kind: str, data: dict, wall: float) -> None:
        st = self._state
        if kind == "started":
            done = st["scenarios_done"]
            self._state = st = self._fresh_state()
            st["scenarios_done"] = done
            self._epoch += 1
            self._rows.clear()
            self._wall0 = wall
            self._t0_s = None
            self._records_in_window = 0
            st.update(name=data["name"], program=data["program"], drive=data["drive"],
                      start_params=dict(data["params"]), params=dict(data["params"]),
                      max_windows=data["max_windows"], window_n=data["window_n"],
                      validate=data.get("validate", True), state="starting")
        elif kind == "samples":
            rows = _rows(data["cols"])
            for row in rows:
                self._rows.append((self._next_index, row))
                self._next_index += 1
            if rows:
                if self._t0_s is None:
                    self._t0_s = rows[0][0]
                last = rows[-1][0]
                st["t_last_s"] = last
                while self._rows and self._rows[0][1][0] < last - HISTORY_S:
                    self._rows.popleft()
                st["records"] += len(rows)
                self._records_in_window += len(rows)
                if wall > self._wall0:
                    st["drive_s_per_wall_s"] = round((last - self._t0_s) / (wall - self._wall0), 3)
        elif kind == "applied":
            st["params"] = dict(data["params"])
            st["param_set"] = data.get("param_set")
        elif kind == "window":
            st["windows"].append(_clean(data["entry"]))
            self._records_in_window = 0
        elif kind == "state":
            st["state"] = data["state"]
        elif kind == "finished":
            st["state"] = f"finished: {data['status']}"
            st["error"] = data.get("error")
            st["result"] = _clean(data.get("result"))
            st["scenarios_done"].append({"name": st["name"], "status": data["status"]})
        st["time_left_s"] = self._time_left()

    def _time_left(self) -> float | None:
        """Drive time still ahead at most [s] (every window up to max_windows, the validation
        window) over the measured drive-time rate: wall seconds."""
        st = self._state
        if st["window_n"] is None or not st["drive_s_per_wall_s"]:
            return None
        if st["state"].startswith("finished"):
            return 0.0
        windows_left = max(0, st["max_windows"] - len(st["windows"]))
        records = windows_left * st["window_n"] - self._records_in_window
        if st["state"] == "validating":
            records = st["window_n"] - self._records_in_window
        elif st["validate"]:
            records += st["window_n"]
        return round(max(0.0, records) * RECORD_S / st["drive_s_per_wall_s"], 1)

    # -- the browsers' side --------------------------------------------------------------------
    def snapshot(self) -> dict:
        """The whole state and the rows of the history (a new client, /state)."""
        with self._cond:
            return self._snapshot_locked()

    def _snapshot_locked(self) -> dict:
        rows = [r for _, r in self._rows]
        return {"type": "snapshot", "epoch": self._epoch, "fields": ROW_FIELDS,
                "state": _clean(dict(self._state, windows=list(self._state["windows"]))),
                "rows": rows}

    def client(self) -> "ClientCursor":
        return ClientCursor(self)


class ClientCursor:
    """One browser's place in the hub's state: what it has been sent so far."""

    def __init__(self, hub: LiveHub) -> None:
        self.hub = hub
        self.epoch = -1
        self.row_index = -1
        self.windows = 0
        self.sent = 0
        self._last_send = 0.0

    def next_message(self, stop: threading.Event) -> dict | None:
        """Block (at most IDLE_PERIOD_S, and never less than SEND_PERIOD_S after the last
        message) until there is something to send; None when ``stop`` is set."""
        wait = self._last_send + SEND_PERIOD_S - time.monotonic()
        if wait > 0 and stop.wait(wait):
            return None
        hub = self.hub
        with hub._cond:
            if hub._epoch == self.epoch and (not hub._rows or hub._rows[-1][0] <= self.row_index) \
                    and len(hub._state["windows"]) == self.windows:
                hub._cond.wait(IDLE_PERIOD_S)
            if stop.is_set():
                return None
            msg = self._message_locked()
        self._last_send = time.monotonic()
        self.sent += 1
        return msg

    def _message_locked(self) -> dict:
        hub = self.hub
        st = hub._state
        if hub._epoch != self.epoch:
            msg = hub._snapshot_locked()
        else:
            new_rows = [r for i, r in hub._rows if i > self.row_index]
            msg = {"type": "update", "epoch": hub._epoch,
                   "state": _clean({k: v for k, v in st.items() if k != "windows"}),
                   "windows_from": self.windows,
                   "windows": list(st["windows"][self.windows:]), "rows": new_rows}
        self.epoch = hub._epoch
        self.row_index = hub._rows[-1][0] if hub._rows else hub._next_index - 1
        self.windows = len(st["windows"])
        return msg
