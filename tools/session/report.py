"""What a person reads after a session: terminal tables, report.md and the plots."""

from __future__ import annotations

from pathlib import Path

from firmware_py.params import NOTCH_OFF_HZ
from tools.logs.atomic import atomic_write_text
from tools.session.plots import (plot_errors_vs_time, plot_velocity_vs_position,
                                 plot_window_metrics)

# Logical parameter -> (label as in the paper's Tables 2-5, unit)
PARAM_LABELS = {
    "inertia_ratio_pct": ("Inertia ratio", "%"),
    "pos_gain1": ("Position loop gain 1", "1/s"),
    "spd_gain1": ("Speed loop gain 1", "Hz"),
    "spd_int1": ("Speed loop integral 1", "ms"),
    "trq_filt1": ("Torque filter 1", "ms"),
    "pos_gain2": ("Position loop gain 2", "1/s"),
    "spd_gain2": ("Speed loop gain 2", "Hz"),
    "spd_int2": ("Speed loop integral 2", "ms"),
    "trq_filt2": ("Torque filter 2", "ms"),
    "pos_cmd_filter": ("Position cmd filter", "ms"),
    "stiffness": ("Stiffness level", "-"),
    "notch1_hz": ("Notch 1 frequency (5000 = off)", "Hz"),
    "notch1_width": ("Notch 1 width", "-"),
    "notch1_depth": ("Notch 1 depth", "%"),
    "notch2_hz": ("Notch 2 frequency (5000 = off)", "Hz"),
    "notch2_width": ("Notch 2 width", "-"),
    "notch2_depth": ("Notch 2 depth", "%"),
}
RESULT_LABELS = (
    ("mae_vel", "MAE_vel", "mm/s"),
    ("mae_pos", "MAE_pos", "mm"),
    ("zcr", "zero-crossing rate", "-"),
    ("vel_band", "velocity band on plateaus (max |err|)", "mm/s"),
)


def _num(v, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    for r in rows:
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                             for i, (c, w) in enumerate(zip(r, widths))))
    return out


# Shown digits: the drive's raw resolution (0.1 /s, 0.1 Hz, 0.1 ms, 0.01 ms, 1 %).
_DIGITS = {"inertia_ratio_pct": 0, "trq_filt1": 2, "trq_filt2": 2, "stiffness": 0}


_DIGITS.update({f"notch{n}_{k}": d for n in (1, 2) for k, d in (("hz", 0), ("width", 2),
                                                                   ("depth", 0))})


def _notch_on(params: dict, n: int) -> bool:
    hz = params.get(f"notch{n}_hz")
    return hz is not None and hz < NOTCH_OFF_HZ


def params_table(before: dict, after: dict) -> list[str]:
    """Before/after rows; a notch's rows only when it is on in either set."""
    rows = []
    for key, (label, unit) in PARAM_LABELS.items():
        if key.startswith("notch") and not (_notch_on(before, int(key[5]))
                                            or _notch_on(after, int(key[5]))):
            continue
        d = _DIGITS.get(key, 1)
        rows.append([f"{label} [{unit}]", _num(before.get(key), d), _num(after.get(key), d)])
    return _table(["Parameter", "before", "after"], rows)


def results_table(result: dict) -> list[str]:
    b = result.get("before") or {}
    a = result.get("after") or {}
    rows = []
    for key, label, unit in RESULT_LABELS:
        digits = 3 if key in ("zcr", "mae_pos") else 2
        rows.append([f"{label} [{unit}]", _num(b.get(key), digits), _num(a.get(key), digits)])
    setting_after = (result.get("params_after") or {}).get("inertia_ratio_pct")
    true = result.get("true_inertia_ratio_pct")
    rows.append(["inertia ratio setting on the drive [%]", _num(
        (result.get("params_before") or {}).get("inertia_ratio_pct"), 0), _num(setting_after, 0)])
    rows.append(["inertia ratio estimated by the tuner [%]", "-",
                 _num(result.get("inertia_estimate_pct"), 0)])
    if true is not None:
        rows.append(["inertia ratio true (emulator) [%]", _num(true, 0), _num(true, 0)])
    return _table(["Result", "before", "after"], rows)


def summary_lines(result: dict) -> list[str]:
    lines = [
        f"scenario {result['name']} (test-run program {result['program']}): "
        f"{result['windows']} windows, status {result['status']}, "
        f"lost records {result['lost_records']}, {result['seconds']:.1f} s"
        + (f", noise seed {result['seed']} ({result['seed_source']})"
           if result.get("seed") is not None else ""),
    ]
    if result.get("error"):
        lines.append(f"note: {result['error']}")
    lines.append("")
    lines += params_table(result["params_before"], result["params_after"])
    lines.append("")
    lines += results_table(result)
    return lines


def write_report(session, result: dict) -> None:
    """report.md and the plots of one session, into its folder."""
    out = Path(result["out_dir"])
    title = f"servotune session: {result['name']}"
    plots = []
    if session.before_cols is not None:
        plot_velocity_vs_position(out / "velocity_vs_position.png", session.before_cols,
                                  session.after_cols, result["name"])
        plots.append("velocity_vs_position.png")
        plot_errors_vs_time(out / "errors_vs_time.png", session.before_cols,
                            session.after_cols, result["name"])
        plots.append("errors_vs_time.png")
    if session.windows:
        plot_window_metrics(out / "metrics_per_window.png", session.windows, result["name"],
                            session.config, session.after)
        plots.append("metrics_per_window.png")
    md = [f"# {title}", "", f"Drive: {session.link.description}  ", f"Profile: {session.profile.path}",
          "", "```", *summary_lines(result), "```", "", "## Windows", "",
          "| window | MAE_vel [mm/s] | MAE_pos [mm] | ZCR | inertia [%] | R |",
          "|---|---|---|---|---|---|"]
    for i, w in enumerate(session.windows, start=1):
        md.append(f"| {i} | {_num(w.get('mae_vel'))} | {_num(w.get('mae_pos'), 3)} | "
                  f"{_num(w.get('zcr'), 3)} | {_num(w.get('inertia_ratio_pct'), 0)} | "
                  f"{w.get('stiffness')} |")
    md += ["", "## Files", "",
           "- `params_before.json`: the snapshot taken before anything was changed (rollback point)",
           "- `params_after.json`: the set left on the drive",
           "- `decisions.jsonl`: one line per window (metrics, regime, factors, what changed, why)",
           "- `log.csv`: every 100 ms log record read from the drive",
           "- `trace.*`: the CAN trace of the whole session (python-can logger)"]
    md += [f"- `{p}`" for p in plots]
    md += [""] + [f"![{p}]({p})" for p in plots]
    atomic_write_text(out / "report.md", "\n".join(md) + "\n")
