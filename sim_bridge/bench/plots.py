"""Plots of the race benchmark (`uds bench race --out DIR`), drawn with matplotlib's Agg backend:

- `tradeoff_png`: success rate (with its 95 % Wilson interval) against mean lap time, one point per method;
  several result.json dicts (one per noise preset) share one figure, a marker per preset;
- `sigma_timeline_png`: one flight's σ²_sum against time, coloured by the strategy flown at each tick;
- `trajectories_png`: top-down true trajectories of one seed's flight per method over the course's gates.

The trade-off plot of committed results, from the command line:

    python -m sim_bridge.bench.plots tradeoff OUT.png DIR1/result.json DIR2/result.json ...

matplotlib is a development dependency only: it is imported inside the functions.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

STRATEGY_COLOURS = {"min-vel": "tab:blue", "min-acc": "tab:orange", "min-jerk": "tab:red",
                    "min-jerk-stop": "tab:purple", "safe": "tab:green", "ruckig": "tab:brown"}
PRESET_MARKERS = ("o", "s", "^", "D", "v", "P", "X")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def _method_colours(names: list[str]) -> dict[str, Any]:
    plt = _pyplot()
    cmap = plt.get_cmap("tab10")
    return {n: cmap(k % 10) for k, n in enumerate(names)}


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path


def tradeoff_png(results: list[dict[str, Any]], path: Path | str) -> Path:
    """Success rate (%, with its 95 % Wilson interval) against mean lap time over successful flights (s): one
    point per method and result, a colour per method and a marker per result (noise preset). Methods without
    a successful flight have no lap time; they are listed under the plot instead."""
    plt = _pyplot()
    from matplotlib.lines import Line2D

    names = list(dict.fromkeys(n for r in results for n in r["methods"]))
    colours = _method_colours(names)
    fig, ax = plt.subplots(figsize=(10, 5.5))
    no_lap: list[str] = []
    presets: list[Line2D] = []
    for k, r in enumerate(results):
        marker = PRESET_MARKERS[k % len(PRESET_MARKERS)]
        label = f"noise {r.get('noise', '?')} ({r.get('flights', '?')} flights)"
        presets.append(Line2D([], [], color="black", marker=marker, linestyle="none", label=label))
        for n, m in r["methods"].items():
            if m.get("lap_time_mean_s") is None or m.get("success_rate") is None:
                no_lap.append(f"{n} ({r.get('noise', '?')})")
                continue
            x, y = m["lap_time_mean_s"], 100 * m["success_rate"]
            lo, hi = (100 * v for v in m["success_ci95"])
            ax.errorbar(x, y, yerr=[[y - lo], [hi - y]], fmt=marker, color=colours[n], capsize=3, markersize=7)
            ax.annotate(n, (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8, color=colours[n])
    ax.set_xlabel("mean lap time over successful flights (s)")
    ax.set_ylabel("success rate (%), 95 % Wilson interval")
    ax.set_ylim(-5, 105)
    ax.set_title("Race benchmark: success against lap time")
    ax.grid(alpha=0.3)
    methods = [Line2D([], [], color=colours[n], marker="o", linestyle="none", label=n) for n in names]
    ax.legend(handles=presets + methods, fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    if no_lap:
        fig.text(0.01, 0.01, "no successful flight: " + ", ".join(no_lap), fontsize=7)
    fig.tight_layout(rect=(0, 0.03 if no_lap else 0, 1, 1))
    return _save(fig, Path(path))


def _first_seed(traces: list[dict[str, Any]]) -> int | None:
    seeds = [t["seed"] for t in traces if t.get("trace")]
    return min(seeds) if seeds else None


def _empty(path: Path, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.set_axis_off()
    ax.set_title(title)
    ax.text(0.5, 0.5, "no flight trace in this result", ha="center", va="center")
    return _save(fig, path)


def sigma_timeline_png(traces: list[dict[str, Any]], path: Path | str) -> Path:
    """σ²_sum against time for the first seed's flight (method `uds` if it flew, else the first method), each
    tick's point coloured by the strategy flown. Ticks while CovNet warms up have no σ²_sum and are left out."""
    path = Path(path)
    seed = _first_seed(traces)
    flights = [t for t in traces if t["seed"] == seed and t.get("trace")]
    if not flights:
        return _empty(path, "σ²_sum timeline")
    f = next((t for t in flights if t["planner"] == "uds"), flights[0])
    tr = f["trace"]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    pts = [(t, s, st) for t, s, st in zip(tr["t_s"], tr["sigma2_sum"], tr["strategy"], strict=True)
           if s is not None]
    t0 = tr["t_s"][0] if tr["t_s"] else 0.0
    if pts:
        ax.plot([p[0] - t0 for p in pts], [p[1] for p in pts], color="0.7", linewidth=1, zorder=1)
        for strat in dict.fromkeys(p[2] for p in pts):
            sel = [p for p in pts if p[2] == strat]
            ax.scatter([p[0] - t0 for p in sel], [p[1] for p in sel], s=12, zorder=2, label=strat,
                       color=STRATEGY_COLOURS.get(strat, "black"))
        if min(p[1] for p in pts) > 0 and max(p[1] for p in pts) > 10 * min(p[1] for p in pts):
            ax.set_yscale("log")  # the variances span decades near and far from a gate
        ax.legend(title="strategy flown", fontsize=8)
    outcome = "success" if f["success"] else f"crash: {f['crash']}"
    ax.set_xlabel("time since the race started (s)")
    ax.set_ylabel("σ²_sum (m² + rad², CovNet's 4 variances)")
    ax.set_title(f"{f['planner']}, course random:{seed} ({outcome})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def trajectories_png(traces: list[dict[str, Any]], path: Path | str) -> Path:
    """Top-down true trajectory (sampled at the ticks) of the first seed's flight per method over the course's
    gates, east on x and north on y; a cross where a flight crashed or missed a gate."""
    from sim_bridge.world.tracks import GATE_OUTER_M, load_track

    path = Path(path)
    seed = _first_seed(traces)
    flights = [t for t in traces if t["seed"] == seed and t.get("trace")]
    if not flights:
        return _empty(path, "trajectories")
    plt = _pyplot()
    colours = _method_colours([f["planner"] for f in flights])
    track = load_track(f"random:{seed}")
    fig, ax = plt.subplots(figsize=(8, 8))
    for i, g in enumerate(track.gates):
        n, e, yaw = float(g.pos[0]), float(g.pos[1]), g.yaw_rad
        # The gate's frame spans across its passage direction (cos ψ, sin ψ) in (north, east).
        dn, de = -math.sin(yaw) * GATE_OUTER_M / 2, math.cos(yaw) * GATE_OUTER_M / 2
        ax.plot([e - de, e + de], [n - dn, n + dn], color="black", linewidth=3,
                label="gate" if i == 0 else None, zorder=1)
        ax.annotate(str(i + 1), (e, n), textcoords="offset points", xytext=(5, 5), fontsize=8)
    s = track.start.pos
    ax.scatter([s[1]], [s[0]], marker="*", s=120, color="black", label="start", zorder=3)
    crashed = False
    for f in flights:
        tr, c = f["trace"], colours[f["planner"]]
        ax.plot(tr["east_m"] + [tr["end_ne_m"][1]], tr["north_m"] + [tr["end_ne_m"][0]], color=c,
                linewidth=1.5, label=f"{f['planner']} ({'success' if f['success'] else f['crash']})", zorder=2)
        if f["crash"]:
            ax.scatter([tr["end_ne_m"][1]], [tr["end_ne_m"][0]], marker="x", s=80, color=c,
                       linewidths=2.5, zorder=4, label=None if crashed else "crash")
            crashed = True
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"True trajectories, course random:{seed}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.bench.plots", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("tradeoff", help="success against lap time of several result.json on one figure")
    t.add_argument("out", type=Path, help="the PNG to write")
    t.add_argument("results", type=Path, nargs="+", help="result.json files of `uds bench race --out`")
    args = ap.parse_args(argv)
    results = [json.loads(p.read_text()) for p in args.results]
    print(tradeoff_png(results, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
