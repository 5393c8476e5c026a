"""The variant study's guard rails and its table."""

from __future__ import annotations

import pytest

from models.training.variants import VARIANTS, main, summary_md


def _row(success: float, lap: float | None) -> dict[str, object]:
    return {"success_rate": success, "lap_time_mean_s": lap}


def test_summary_table_has_every_variant_and_baseline() -> None:
    s = {"data": "d", "flights": 20, "seed0": 990000, "noise": "paper",
         "variants": {"time-regress-30": {"objective": "regress", "label_cost": "time", "crash_penalty_s": 30.0,
                                          "test_accuracy": 0.6, "test_crash_rate": 0.02, "test_arrival_s": 1.3,
                                          "race": _row(0.95, 9.5), "dwell_race": _row(0.9, 9.7),
                                          "threshold_race": _row(1.0, 12.0)}},
         "baselines": {"min-acc": _row(0.8, 8.8), "min-jerk": _row(1.0, None)}}
    md = summary_md(s)
    assert "| time-regress-30 | regress | time (crash 30 s) |" in md and "95 % | 9.50" in md
    assert "| min-acc | 80 % | 8.80 |" in md and "| min-jerk | 100 % | — |" in md


def test_variants_refuse_benchmark_seeds_and_unknown_names() -> None:
    with pytest.raises(SystemExit):
        main(["--data", "x", "--seed0", "1000000"])
    with pytest.raises(SystemExit):
        main(["--data", "x", "--variants", "nope"])
    assert "paper-ce" in VARIANTS and VARIANTS["paper-ce"][:2] == ("ce", "paper")
