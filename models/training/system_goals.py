"""The goals measured outside `uds eval perception`, read back from the tables their own commands commit.

The race (`uds bench race`, one `result.json` per noise level), the switcher decision by decision on
held-out flights (`uds eval switcher --held-out-flights`) and fine-tuning from a recording
(`python -m models.training.bench_fine_tune`) each take longer than the perception evaluation and run in
their own ship scripts; this module turns their committed JSON into goal rows beside the perception
goals, so one report says where every goal stands. A table that is not there gives a row with no value
(not measured), never a guess.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from app.core.planners import SELECTORS, SWITCHER_CLASSES, Strategy
from models.training.dataset import DataError
from models.training.eval_styles import check_goal

# The race methods that fly one trajectory family throughout (the switching methods are the rest).
FIXED_RACE_METHODS = tuple(n for n in SELECTORS if n in {s.value for s in Strategy})
SWITCHER_SINGLE_CLASSES = tuple(s.value for s in SWITCHER_CLASSES)
SYSTEM_GOALS: dict[str, tuple[str, float]] = {
    "race_heavy_uds_success": (">=", 0.80),
    "race_heavy_uds_success_minus_best_fixed": (">=", 0.0),  # at least as safe as every fixed planner
    "race_paper_uds_success": (">=", 0.975),
    "race_paper_uds_lap_over_fastest_fixed": ("<=", 1.15),
    "switcher_own_flights_cost_minus_best_single_class": ("<", 0.0),
    "switcher_random_flights_cost_minus_best_single_class": ("<", 0.0),
    "fine_tuned_r_mae_over_in_distribution": ("<=", 1.5),
}


def _read(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable ({exc})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a result table")
    return data


def race_values(race: dict[str, Any] | None, noise: str) -> dict[str, float | None]:
    """UDS's success, its margin over the safest fixed planner, and its lap over the fastest fixed one's."""
    methods = (race or {}).get("methods") or {}
    uds = methods.get("uds")
    fixed = [methods[m] for m in FIXED_RACE_METHODS if m in methods]
    if uds is None:
        return {f"race_{noise}_uds_success": None, f"race_{noise}_uds_success_minus_best_fixed": None,
                f"race_{noise}_uds_lap_over_fastest_fixed": None}
    best = max((m["success_rate"] for m in fixed), default=None)
    laps = [m["lap_time_mean_s"] for m in fixed if m.get("lap_time_mean_s")]
    lap = uds.get("lap_time_mean_s")
    margin = None if best is None else round(uds["success_rate"] - best, 4)
    return {f"race_{noise}_uds_success": uds["success_rate"], f"race_{noise}_uds_success_minus_best_fixed": margin,
            f"race_{noise}_uds_lap_over_fastest_fixed": round(lap / min(laps), 4) if lap and laps else None}


def switcher_margin(held_out: dict[str, Any] | None) -> float | None:
    """The switcher's mean decision cost minus the cheapest single class's, on the same decisions (< 0: it wins)."""
    cost = (held_out or {}).get("test_mean_cost") or {}
    singles = [cost[c] for c in SWITCHER_SINGLE_CLASSES if cost.get(c) is not None]
    if cost.get("uds") is None or not singles:
        return None
    return round(cost["uds"] - min(singles), 4)


def system_goals(cards: str | Path) -> dict[str, dict[str, Any]]:
    """The goal rows from the tables under CARDS (race/{paper,heavy}/result.json,
    switcher_eval/held_out_{own,random}.json, fine_tune/result.json), each with the file it came from."""
    root = Path(cards)
    if not root.is_dir():
        raise DataError(f"{root}: no such folder of result tables")
    src = {"race_heavy": root / "race" / "heavy" / "result.json", "race_paper": root / "race" / "paper" / "result.json",
           "own": root / "switcher_eval" / "held_out_own.json",
           "random": root / "switcher_eval" / "held_out_random.json", "fine": root / "fine_tune" / "result.json"}
    rows: dict[str, tuple[float | None, Path]] = {}
    for noise in ("heavy", "paper"):
        race = src[f"race_{noise}"]
        rows.update({k: (v, race) for k, v in race_values(_read(race), noise).items()})
    rows.update({
        "switcher_own_flights_cost_minus_best_single_class": (switcher_margin(_read(src["own"])), src["own"]),
        "switcher_random_flights_cost_minus_best_single_class": (switcher_margin(_read(src["random"])),
                                                                 src["random"]),
        "fine_tuned_r_mae_over_in_distribution": ((_read(src["fine"]) or {}).get("ratio_after_to_in_distribution"),
                                                  src["fine"]),
    })
    # the race's rows include paper's margin over the best fixed planner, which is not a goal: only goals are kept
    return {k: {**check_goal(rows[k][0], rule), "source": str(rows[k][1])} for k, rule in SYSTEM_GOALS.items()}
