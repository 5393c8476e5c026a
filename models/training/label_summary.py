"""Per disturbance preset, what a label set says of each class it rolled out.

    python -m models.training.label_summary data/planner5_h5 data/planner5_g2 --crash-penalty 60

For each folder (or comma-joined folders) and preset: the decisions, and per rolled-out class the mean
rollout length, the share of rollouts that crashed or missed, the mean cost under the `time` label recipe
(`models.training.train_switcher.label_costs`) and the share of decisions where it is the cheapest. A
markdown table on stdout. It reads the labels only; nothing is flown.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.planners import SWITCHER_CLASSES
from models.training.dataset import DataError
from models.training.train_switcher import label_costs, load_samples
from sim_bridge.world.disturbances import PRESETS


def summary_rows(data: dict[str, NDArray[Any]], crash_penalty_s: float) -> list[list[str]]:
    """One row per (preset with decisions, rolled-out class): preset, decisions, class, mean rollout s, crash
    share, mean cost, share cheapest."""
    costs = label_costs(data, "time", crash_penalty_s)
    rolled = [k for k in range(len(SWITCHER_CLASSES)) if np.isfinite(costs[:, k]).all()]
    cheapest = np.argmin(np.where(np.isnan(costs), np.inf, costs), axis=1)
    rows = []
    for p, preset in enumerate(PRESETS):
        m = data["preset"] == p
        if not m.any():
            continue
        for k in rolled:
            rows.append([preset, f"{int(m.sum()):,}", SWITCHER_CLASSES[k].value,
                         f"{data['arrival_s'][m, k].mean():.2f}", f"{100 * data['crash_frac'][m, k].mean():.1f} %",
                         f"{costs[m, k].mean():.2f}", f"{100 * np.mean(cheapest[m] == k):.1f} %"])
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m models.training.label_summary", description=__doc__.split("\n")[0])
    ap.add_argument("data", nargs="+", help="`uds data planner` folders (A,B joins folders into one set)")
    ap.add_argument("--crash-penalty", type=float, default=60.0, help="seconds a crash or miss costs (default 60)")
    args = ap.parse_args(argv)
    try:
        tables = {folder: summary_rows(load_samples(folder), args.crash_penalty) for folder in args.data}
    except DataError as exc:
        print(f"label_summary: {exc}", file=sys.stderr)
        return 2
    print("| labels | preset | decisions | class | mean rollout (s) | crashed | mean cost (s) | cheapest |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for folder, rows in tables.items():
        for row in rows:
            print("| " + " | ".join([f"`{folder}`", *row]) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
