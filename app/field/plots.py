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
    t = [r["t_s"] for r in ticks]
    fig, (ax_var, ax_strat) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True,
                                           gridspec_kw={"height_ratios": [3, 1]})
    for key, label in (("var_r_m2", "σ²_r (m²)"), ("var_theta_rad2", "σ²_θ (rad²)"),
                       ("var_psi_rad2", "σ²_ψ (rad²)"), ("var_phi_rad2", "σ²_φ (rad²)"), ("var_sum", "σ²_sum")):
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
