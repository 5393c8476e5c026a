"""Figures for the field tools, drawn with matplotlib (the `plots` extra: `pip install 'uds[plots]'`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from app.core.planners import Strategy

STRATEGY_COLOURS = {Strategy.MIN_VEL.value: "#4c72b0", Strategy.MIN_ACC.value: "#55a868",
                    Strategy.MIN_JERK.value: "#c44e52", Strategy.MIN_JERK_STOP.value: "#8172b2",
                    Strategy.SAFE.value: "#937860", Strategy.RUCKIG.value: "#da8bc3", "": "#dddddd"}


class PlotsMissing(RuntimeError):
    """matplotlib is not installed."""


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or PlotsMissing with the one line that says what to install."""
    try:
        import matplotlib
    except ImportError:
        raise PlotsMissing("this needs matplotlib: pip install 'uds[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bands(ax: Any, t: list[float], labels: list[str], colours: dict[str, str], y0: float, h: float) -> None:
    """Horizontal bands: each run of equal labels as one coloured box."""
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or labels[k] != labels[start]:
            end = t[k] if k < len(t) else t[-1]
            ax.broken_barh([(t[start], max(end - t[start], 1e-3))], (y0, h), color=colours.get(labels[start], "#999"))
            start = k


def dry_run_timeline(rows: list[dict[str, Any]], out: Path, title: str) -> Path:
    """The variances (log scale) and σ²_sum over time, above the strategy that flies as a timeline."""
    plt = pyplot()
    ticks = [r for r in rows if r["ticked"]]
    t = [r["t"] for r in ticks]
    fig, (ax_var, ax_strat) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True,
                                           gridspec_kw={"height_ratios": [3, 1]})
    for key, label in (("var_r", "σ²_r (m²)"), ("var_theta", "σ²_θ (rad²)"),
                       ("var_psi", "σ²_ψ (rad²)"), ("var_phi", "σ²_φ (rad²)"), ("var_sum", "σ²_sum")):
        y = [r[key] if math.isfinite(r[key]) else math.nan for r in ticks]
        ax_var.plot(t, y, label=label, lw=2.2 if key == "var_sum" else 1.2)
    ax_var.set_yscale("log")
    ax_var.set_ylabel("CovNet variance")
    ax_var.legend(loc="upper right", ncol=5, fontsize=8)
    ax_var.grid(True, which="both", alpha=0.3)
    ax_var.set_title(f"dry run: {title}")
    labels = [r["strategy"] for r in ticks]
    _bands(ax_strat, t, labels, STRATEGY_COLOURS, 0.0, 1.0)
    ax_strat.set_yticks([])
    ax_strat.set_xlabel("video time (s)")
    ax_strat.set_ylabel("flies")
    seen = [s for s in STRATEGY_COLOURS if s in set(labels) and s]
    ax_strat.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=STRATEGY_COLOURS[s]) for s in seen], labels=seen,
                    loc="upper right", ncol=len(seen) or 1, fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


PHASE_COLOURS = {"climb": "#e8f0fa", "race": "#eaf6ea", "finish": "#f3eefa", "hold": "#fdf1dc",
                 "landing": "#fbe3e3", "landed": "#eeeeee", "aborted": "#f7d4d4"}


def _phase_spans(records: list[dict[str, Any]]) -> list[tuple[float, float, str]]:
    """(start, end, phase) from the mission records; the last phase lasts to the log's end."""
    changes = [(r["t_s"], str(r["to"])) for r in records if r.get("kind") == "mission"]
    end = max((r["t_s"] for r in records if isinstance(r.get("t_s"), (int, float))), default=0.0)
    return [(t, changes[k + 1][0] if k + 1 < len(changes) else end, ph) for k, (t, ph) in enumerate(changes)]


def flight_log_figure(records: list[dict[str, Any]], rows: list[dict[str, Any]], out: Path, title: str) -> Path:
    """Track from above (gates, estimates), altitude, speed against the limit, σ²_sum and the strategy; the
    mission's phases shaded, safety events marked."""
    plt = pyplot()
    start = next((r for r in records if r.get("kind") == "start"), {})
    gates = start.get("gates") or []
    limit = ((start.get("config") or {}).get("safety") or {}).get("max_speed_m_s")
    states = [r for r in rows if r["kind"] == "state" and r["north_m"] is not None]
    ticks = [r for r in rows if r["kind"] == "tick"]
    spans = _phase_spans(records)
    safety = [r for r in records if r.get("kind") == "safety"]
    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(4, 2, width_ratios=[1.0, 1.5])
    ax_top = fig.add_subplot(grid[:, 0])
    ax_alt = fig.add_subplot(grid[0, 1])
    ax_spd = fig.add_subplot(grid[1, 1], sharex=ax_alt)
    ax_var = fig.add_subplot(grid[2, 1], sharex=ax_alt)
    ax_str = fig.add_subplot(grid[3, 1], sharex=ax_alt)

    # Top-down: east right, north up.
    ax_top.plot([r["east_m"] for r in states], [r["north_m"] for r in states], color="#333", lw=1.2,
                label="vehicle (telemetry)")
    est = [r for r in records if r.get("kind") == "tick" and r.get("gate_pos_ned_m")]
    if est:
        ax_top.scatter([r["gate_pos_ned_m"][1] for r in est], [r["gate_pos_ned_m"][0] for r in est], s=4,
                       color="#c44e52", alpha=0.35, label="gate estimates")
    for k, g in enumerate(gates):
        n, e = g["pos_ned_m"][0], g["pos_ned_m"][1]
        yaw = float(g["yaw_rad"])
        # a gate's bar is across its passage direction: 0.8 m each side
        dn, de = -0.8 * math.sin(yaw), 0.8 * math.cos(yaw)
        ax_top.plot([e - de, e + de], [n - dn, n + dn], color="#1f77b4", lw=3,
                    label="gates (the course file)" if k == 0 else None)
        ax_top.annotate(str(k + 1), (e, n), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax_top.set_xlabel("east (m)")
    ax_top.set_ylabel("north (m)")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(True, alpha=0.3)
    ax_top.legend(loc="best", fontsize=8)
    ax_top.set_title(title, fontsize=10)

    t = [r["t_s"] for r in states]
    ax_alt.plot(t, [-r["down_m"] for r in states], color="#333")
    ax_alt.set_ylabel("altitude (m)")
    ax_spd.plot(t, [r["speed_m_s"] for r in states], color="#333", label="speed")
    if isinstance(limit, (int, float)):
        ax_spd.axhline(limit, color="#c44e52", ls="--", lw=1, label=f"limit {limit:g} m/s")
    ax_spd.set_ylabel("speed (m/s)")
    ax_spd.legend(loc="upper right", fontsize=8)
    tt = [r["t_s"] for r in ticks]
    ax_var.plot(tt, [r["var_sum"] if r["var_sum"] is not None else math.nan for r in ticks], color="#8172b2")
    ax_var.set_yscale("log")
    ax_var.set_ylabel("σ²_sum")
    labels = [r["strategy"] or "" for r in ticks]
    if tt:
        _bands(ax_str, tt, labels, STRATEGY_COLOURS, 0.0, 1.0)
    seen = [s for s in STRATEGY_COLOURS if s and s in set(labels)]
    ax_str.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=STRATEGY_COLOURS[s]) for s in seen], labels=seen,
                  loc="upper right", ncol=max(1, len(seen)), fontsize=8)
    ax_str.set_yticks([])
    ax_str.set_ylabel("flies")
    ax_str.set_xlabel("flight time (s)")
    for ax in (ax_alt, ax_spd, ax_var, ax_str):
        for a, b, ph in spans:
            ax.axvspan(a, b, color=PHASE_COLOURS.get(ph, "#f5f5f5"), zorder=0, lw=0)
        for ev in safety:
            ax.axvline(ev["t_s"], color="#d62728", lw=0.8, alpha=0.7)
        ax.grid(True, alpha=0.3)
    for a, b, ph in spans:
        ax_alt.annotate(ph, ((a + b) / 2, 1.0), xycoords=("data", "axes fraction"), ha="center", va="bottom",
                        fontsize=7)
    for ev in safety[:12]:
        ax_var.annotate(str(ev.get("event")), (ev["t_s"], 1.0), xycoords=("data", "axes fraction"), rotation=90,
                        fontsize=6, va="top", ha="right", color="#d62728")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
