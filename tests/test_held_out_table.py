"""The held-out decision table is rendered from the evaluation's JSON: the cheapest fixed class in bold, the
switcher's margin over it signed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from models.training.held_out_table import COLUMNS, main, table


def _result(cost: dict[str, float], penalty_s: float) -> dict[str, object]:
    return {"test_mean_cost": cost, "test_crash_rate": {k: 0.0 for k in cost}, "test": {"size": 7},
            "crash_penalty_s": penalty_s}


def test_the_cheapest_fixed_class_is_bold_and_the_margin_is_against_it(tmp_path: Path) -> None:
    cost = {k: 10.0 + i for i, k in enumerate(COLUMNS)}  # uds 10, min-acc 11, min-jerk 12, ...
    cost["min-jerk"] = 9.5  # cheaper than the switcher's picks
    for name in ("random", "own"):
        (tmp_path / f"held_out_{name}.json").write_text(json.dumps(_result(cost, 240.0)))
        (tmp_path / f"held_out_{name}_60s.json").write_text(json.dumps(_result(cost, 60.0)))
    text = table(tmp_path)
    assert text.count("**9.50**") == 4 and "**" not in text.replace("**9.50**", "")
    assert "random, 240 s: the switcher's picks +0.500 s a decision against min-jerk always" in text
    assert "| a random behaviour, 60 s | 7 |" in text


def test_a_missing_result_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("held_out_table:") and "\n" not in err
