"""Replay a finished session folder into a LiveHub (``servotune view``).

A session folder holds params_before.json, decisions.jsonl (one entry per window), log.csv
(every record read, 100 ms each) and params_after.json; a demo folder holds one session folder
per scenario, replayed in turn. The log has no window marks, so a window's row appears where its
share of the log ends: the log is cut into equal parts, one per window, and one more for the
validation window when the session ended normally (params_after.json without "restored": a
rolled-back session has it, and ran no validation window). The replay runs at ``speed_x`` drive
seconds per wall second.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from tools.errors import UserError
from tools.live.hub import RECORD_S, LiveHub
from tools.logs.table import COLUMNS, LogTableError, read_csv

TICK_S = 0.1        # one batch of rows per tick [s of wall time]
SESSION_FILES = ("params_before.json", "decisions.jsonl", "log.csv")


def session_folders(path: Path) -> list[Path]:
    """The session folders under ``path`` (itself, or a demo's scenario folders), checked."""
    if not path.is_dir():
        raise UserError(f"{path}: no such folder")
    if (path / "params_before.json").exists():
        found = [path]
    else:
        found = sorted(p for p in path.iterdir() if (p / "params_before.json").exists())
    if not found:
        raise UserError(f"{path}: not a session folder (no params_before.json in it or in a "
                        "folder below it)")
    for folder in found:
        missing = [f for f in SESSION_FILES if not (folder / f).exists()]
        if missing:
            raise UserError(f"{folder}: not a whole session folder (missing {', '.join(missing)})")
    return found


def _load(folder: Path) -> dict:
    try:
        before = json.loads((folder / "params_before.json").read_text(encoding="utf-8"))
        entries = [json.loads(line) for line in
                   (folder / "decisions.jsonl").read_text(encoding="utf-8").splitlines()
                   if line.strip()]
        after_path = folder / "params_after.json"
        after = json.loads(after_path.read_text(encoding="utf-8")) if after_path.exists() else None
        cols = read_csv(folder / "log.csv")
    except (json.JSONDecodeError, LogTableError, OSError) as exc:
        raise UserError(f"{folder}: cannot read the session ({exc})") from None
    return {"before": before, "entries": entries, "after": after, "cols": cols}


def window_marks(n_rows: int, n_windows: int, validated: bool) -> list[int]:
    """The row count after which window k (1..n_windows) is shown."""
    if n_windows == 0:
        return []
    parts = n_windows + (1 if validated else 0)
    return [min(n_rows, round(k * n_rows / parts)) for k in range(1, n_windows + 1)]


def replay_folder(hub: LiveHub, folder: Path, speed_x: float, stop: threading.Event) -> None:
    s = _load(folder)
    cols, entries, after = s["cols"], s["entries"], s["after"]
    n = len(cols["seq"])
    rolled_back = after is not None and "restored" in after
    status = after.get("status", "replayed") if rolled_back else "replayed"
    validated = after is not None and not rolled_back
    hub.put("started", {"name": folder.name, "program": None,
                        "drive": s["before"].get("drive"), "params": s["before"]["engineering"],
                        "max_windows": len(entries), "window_n": None, "validate": validated})
    hub.put("state", {"state": "replaying"})
    marks = window_marks(n, len(entries), validated)
    per_tick = max(1, round(speed_x * TICK_S / RECORD_S))
    done, k = 0, 0
    while done < n or k < len(entries):
        if stop.wait(TICK_S):
            return
        end = min(n, done + per_tick)
        while k < len(entries) and marks[k] <= end:      # rows up to the mark, then the window
            cut = max(done, marks[k])
            if cut > done:
                hub.put("samples", {"cols": {c: cols[c][done:cut] for c in COLUMNS}})
                done = cut
            hub.put("window", {"entry": entries[k]})
            if entries[k].get("params_next"):
                hub.put("applied", {"params": entries[k]["params_next"]})
            k += 1
        if end > done:
            hub.put("samples", {"cols": {c: cols[c][done:end] for c in COLUMNS}})
            done = end
    if after is not None:
        hub.put("applied", {"params": after["engineering"]})
    hub.put("finished", {"status": status, "result": None,
                         "error": None if after is None else
                         (f"{after.get('restored')} restored" if rolled_back else None)})


def start_replay(hub: LiveHub, folders: list[Path], speed_x: float) -> tuple[threading.Thread,
                                                                           threading.Event]:
    """Replay ``folders`` in a daemon thread; set the returned event to stop it."""
    stop = threading.Event()

    def run() -> None:
        for folder in folders:
            replay_folder(hub, folder, speed_x, stop)
            if stop.is_set():
                return

    thread = threading.Thread(target=run, name="servotune-live-replay", daemon=True)
    thread.start()
    return thread, stop
