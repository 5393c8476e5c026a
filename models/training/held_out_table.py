"""The switcher's held-out decision table, from the `uds eval switcher --held-out-flights --json` results.

    python -m models.training.held_out_table models/cards/switcher_eval

Reads `held_out_random.json`, `held_out_own.json` and their `_60s` twins in that folder and prints the
markdown table of `models/cards/switcher_eval/held_out.md` (mean cost per decision of the switcher's picks,
of each class flown always, the threshold rule and the oracle; with the crash share at the switcher's own
crash penalty; the cheapest fixed class in bold), then, per set, the switcher's margin over that class
(positive: the class always is cheaper). Nothing is flown or evaluated here.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

FIXED = ("min-acc", "min-jerk", "min-jerk-stop", "min-vel")
COLUMNS = ("uds", *FIXED, "threshold", "oracle")
HEADINGS = {"uds": "switcher's picks", "threshold": "threshold rule", "oracle": "oracle"}  # the rest: "K always"
HEADER = "| flown by | decisions | " + " | ".join(HEADINGS.get(k, f"{k} always") for k in COLUMNS) + " |"
SETS = (("a random behaviour", " (seeds 905,000…)", "random"), ("the switcher itself", " (seeds 905,100…)", "own"))


def _row(label: str, result: dict[str, Any], with_crashes: bool) -> tuple[str, str, float]:
    cost, crash = result["test_mean_cost"], result["test_crash_rate"]
    best = min(FIXED, key=lambda k: cost[k])
    cells = []
    for k in COLUMNS:
        cell = f"**{cost[k]:.2f}**" if k == best else f"{cost[k]:.2f}"
        if with_crashes:
            cell += " (0 %)" if crash[k] == 0 else f" ({100 * crash[k]:.1f} %)"
        cells.append(cell)
    return f"| {label} | {result['test']['size']} | " + " | ".join(cells) + " |", best, cost["uds"] - cost[best]


def table(folder: Path) -> str:
    rows, margins = [HEADER, "| --- " * (2 + len(COLUMNS)) + "|"], []
    for suffix, with_crashes in (("", True), ("_60s", False)):
        for flown_by, seeds, name in SETS:  # the seeds are named on the first row of each set only
            result = json.loads((folder / f"held_out_{name}{suffix}.json").read_text())
            penalty = f"{result['crash_penalty_s']:g} s"
            label = f"{flown_by}{'' if suffix else seeds}, {penalty}"
            line, best, margin = _row(label, result, with_crashes)
            rows.append(line)
            margins.append(f"{name}, {penalty}: the switcher's picks {margin:+.3f} s a decision against {best} always")
    return "\n".join(rows) + "\n\n" + "\n".join(margins)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m models.training.held_out_table", description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path, help="the folder holding held_out_{random,own}[_60s].json")
    args = ap.parse_args(argv)
    try:
        print(table(args.folder))
    except (OSError, ValueError, KeyError) as e:
        print(f"held_out_table: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
