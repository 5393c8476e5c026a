"""`uds log plot FLIGHT.jsonl` and `uds log csv FLIGHT.jsonl`: a flight log as a figure and as one table.

The figure shows first what PX4's Flight Review shows first, for this program: the track from above with
the gates and the program's estimates of them, the altitude, the speed against its limit, CovNet's σ²_sum
with the strategy that flew, the mission's phases shaded behind every panel and the safety events marked.

The CSV has one row per telemetry (`state`) or perception (`tick`) record, in time order, with the columns
PlotJuggler or a spreadsheet wants: `t_s`, `kind`, position, velocity, speed, mode, armed, phase, and for
ticks the pose estimate, the variances, σ²_sum, the strategy and the switcher's pick.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.core.results import Result
from app.flight.flight_log import read_log

CSV_COLUMNS = ("t_s", "kind", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "speed_m_s", "mode",
               "armed", "phase", "gate_prob", "r_m", "theta_rad", "psi_rad", "phi_rad", "var_r_m2",
               "var_theta_rad2", "var_psi_rad2", "var_phi_rad2", "var_sum", "novelty", "unfamiliarity", "contrast",
               "strategy", "chosen", "target_gate")


class LogError(ValueError):
    """A flight log that cannot be read or holds no flight: one line."""


@dataclass(frozen=True)
class LogOutput(Result):
    log: str
    out: str
    records: int
    states: int
    ticks: int
    ending: str | None


def load(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise LogError(f"{path}: no such flight log")
    try:
        records = read_log(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: cannot read it ({exc})") from None
    if not records or not any(r.get("kind") in ("state", "tick") for r in records):
        raise LogError(f"{path}: not a flight log with telemetry or ticks (uds fly and uds sim write one)")
    return records


def _ending(records: list[dict[str, Any]]) -> str | None:
    end = next((r for r in reversed(records) if r.get("kind") == "end"), None)
    return None if end is None else f"{end.get('phase')}, {end.get('reason')} (exit {end.get('exit_code')})"


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for r in records:
        kind = r.get("kind")
        if kind == "state":
            p, v = r.get("pos_ned_m") or [None] * 3, r.get("vel_ned_m_s") or [None] * 3
            speed = math.sqrt(sum(_num(x) ** 2 for x in v))
            out.append({"t_s": r["t_s"], "kind": kind, "north_m": p[0], "east_m": p[1], "down_m": p[2],
                        "vn_m_s": v[0], "ve_m_s": v[1], "vd_m_s": v[2], "speed_m_s": speed, "mode": r.get("mode"),
                        "armed": r.get("armed"), "phase": r.get("phase")})
        elif kind == "tick":
            pose, var = r.get("pose") or [None] * 4, r.get("var") or [None] * 4
            vs = sum(_num(x) for x in var)
            out.append({"t_s": r["t_s"], "kind": kind, "phase": r.get("phase"), "gate_prob": r.get("gate_prob"),
                        "r_m": pose[0], "theta_rad": pose[1], "psi_rad": pose[2], "phi_rad": pose[3],
                        "var_r_m2": var[0], "var_theta_rad2": var[1], "var_psi_rad2": var[2], "var_phi_rad2": var[3],
                        "var_sum": vs if math.isfinite(vs) else None, "novelty": r.get("novelty"),
                        "unfamiliarity": r.get("unfamiliarity"), "contrast": r.get("contrast"),
                        "strategy": r.get("strategy"),
                        "chosen": r.get("chosen"), "target_gate": r.get("target_gate")})
    return out


def write_csv(log: Path, out: Path) -> LogOutput:
    records = load(log)
    table = rows(records)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CSV_COLUMNS), restval="")
        w.writeheader()
        w.writerows(table)
    return LogOutput(str(log), str(out), len(records), sum(r["kind"] == "state" for r in table),
                     sum(r["kind"] == "tick" for r in table), _ending(records))


def plot(log: Path, out: Path) -> LogOutput:
    from app.field.plots import flight_log_figure

    records = load(log)
    out.parent.mkdir(parents=True, exist_ok=True)
    flight_log_figure(records, rows(records), out, log.name)
    table = rows(records)
    return LogOutput(str(log), str(out), len(records), sum(r["kind"] == "state" for r in table),
                     sum(r["kind"] == "tick" for r in table), _ending(records))
