"""The race, switcher and fine-tuning goal rows read back from their committed tables."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from models.training.dataset import DataError
from models.training.system_goals import SYSTEM_GOALS, system_goals


def _race(uds: float, lap: float, fixed: dict[str, tuple[float, float | None]]) -> dict[str, object]:
    methods = {"uds": {"success_rate": uds, "lap_time_mean_s": lap},
               "threshold": {"success_rate": 1.0, "lap_time_mean_s": 1.0}}  # a switching method: not fixed
    methods.update({m: {"success_rate": s, "lap_time_mean_s": t} for m, (s, t) in fixed.items()})
    return {"methods": methods}


def _write(root: Path, rel: str, data: object) -> None:
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    (root / rel).write_text(json.dumps(data))


def test_goal_rows_from_hand_made_tables(tmp_path: Path) -> None:
    _write(tmp_path, "race/heavy/result.json",
           _race(0.85, 14.0, {"min-acc": (0.5, 10.0), "min-jerk": (0.9, 12.0), "ruckig": (0.8, None)}))
    _write(tmp_path, "race/paper/result.json", _race(1.0, 11.0, {"min-acc": (0.8, 10.0), "min-jerk": (0.95, 12.0)}))
    _write(tmp_path, "switcher_eval/held_out_own.json",
           {"test_mean_cost": {"min-acc": 5.0, "min-jerk": 4.0, "uds": 3.5, "oracle": 2.0, "threshold": 3.0}})
    _write(tmp_path, "switcher_eval/held_out_random.json",
           {"test_mean_cost": {"min-acc": 5.0, "min-jerk-stop": 4.0, "uds": 4.5}})
    g = system_goals(tmp_path)
    assert set(g) == set(SYSTEM_GOALS)
    assert g["race_heavy_uds_success"]["met"] is True
    assert g["race_heavy_uds_success_minus_best_fixed"]["value"] == pytest.approx(-0.05)
    assert g["race_heavy_uds_success_minus_best_fixed"]["met"] is False
    assert g["race_paper_uds_success"]["met"] is True
    assert g["race_paper_uds_lap_over_fastest_fixed"]["value"] == pytest.approx(1.1)  # the oracle/threshold skipped
    # The switcher against the cheapest single class, never against the oracle or the threshold rule.
    assert g["switcher_own_flights_cost_minus_best_single_class"]["value"] == pytest.approx(-0.5)
    assert g["switcher_own_flights_cost_minus_best_single_class"]["met"] is True
    assert g["switcher_random_flights_cost_minus_best_single_class"]["met"] is False
    # No fine-tuning table: not measured, not a guess.
    assert g["fine_tuned_r_mae_over_in_distribution"] == {
        "value": None, "goal": "<= 1.5", "met": None, "source": str(tmp_path / "fine_tune" / "result.json")}


def test_a_tie_with_the_best_single_class_is_not_a_win(tmp_path: Path) -> None:
    _write(tmp_path, "switcher_eval/held_out_own.json", {"test_mean_cost": {"min-jerk": 4.0, "uds": 4.0}})
    assert system_goals(tmp_path)["switcher_own_flights_cost_minus_best_single_class"]["met"] is False


def test_a_missing_or_corrupt_table_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no such folder"):
        system_goals(tmp_path / "nope")
    _write(tmp_path, "fine_tune/result.json", {})
    (tmp_path / "fine_tune" / "result.json").write_text("{not json")
    with pytest.raises(DataError, match="unreadable"):
        system_goals(tmp_path)


def test_the_committed_tables_give_every_row() -> None:
    cards = Path(__file__).resolve().parents[1] / "models" / "cards"
    g = system_goals(cards)
    assert all(row["value"] is not None for row in g.values())


def test_eval_perception_refuses_a_missing_goal_folder_before_the_work(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "perception", "--data", str(tmp_path), "--goal-cards", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such folder" in err[0]


def test_perception_goals_per_style_family() -> None:
    from models.training.eval_styles import goals_by_style

    def block(r_clean: float, r_dist: float | None, empty: float, gate: float, flagged: float | None = None
              ) -> dict[str, object]:
        return {"mae_clean_visible_2_10m": {"r_m": r_clean}, "mae_disturbed": {"r_m": r_dist},
                "visibility": {"empty_said_no_gate": empty, "gate_said_gate": gate},
                "r_err_over_1m_flagged_3x": flagged}

    dronet = {"by_style": {"classic": block(0.12, 0.3, 0.96, 0.995), "dim": block(0.2, 0.2, 0.5, 0.99)}}
    held = {"by_style": {"shapes": block(0.35, 0.9, 0.97, 0.999, 0.8)}}
    g = goals_by_style(dronet, held)
    assert g["classic"]["r_mae_clean_2_10m_m"]["met"] is True and g["classic"]["r_mae_disturbed_m"]["met"] is False
    assert g["dim"]["empty_frames_said_no_gate"]["met"] is False and g["dim"]["gate_frames_said_gate"]["met"] is True
    # The held-out family is held to its own range target (0.4 m), and to flagging its big errors.
    assert g["shapes"]["held_out"] is True and g["shapes"]["r_mae_clean_2_10m_m"]["met"] is True
    assert g["shapes"]["r_err_over_1m_flagged_3x"] == {"value": 0.8, "goal": ">= 1", "met": False}
    assert "r_err_over_1m_flagged_3x" not in g["classic"] and goals_by_style(dronet, None).keys() == {"classic", "dim"}
