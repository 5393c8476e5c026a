"""`python -m models.training.label_summary`: per preset, what a label set says of each class it rolled out."""

from __future__ import annotations

import numpy as np
import pytest

from models.training.label_summary import main, summary_rows

NAN = np.nan


def _labels() -> dict[str, np.ndarray]:
    # Two `heavy` decisions (preset 2), min-acc and min-jerk rolled out (columns 1 and 2), the rest NaN.
    row = [NAN, 0.0, 0.0, NAN, NAN]
    return {"preset": np.array([2, 2], np.int8),
            "arrival_s": np.array([[NAN, 1.0, 2.0, NAN, NAN], [NAN, 3.0, 2.0, NAN, NAN]]),
            "dist_m": np.array([row, row]),
            "crash_frac": np.array([[NAN, 1.0, 0.0, NAN, NAN], row]),
            "costs": np.zeros((2, 5))}


def test_each_rolled_out_class_gets_its_time_cost_crash_share_and_wins() -> None:
    rows = summary_rows(_labels(), crash_penalty_s=60.0)
    assert [r[2] for r in rows] == ["min-acc", "min-jerk"]  # only the rolled-out classes, only `heavy`
    acc, jerk = rows
    # min-acc: (1 + 60) and 3 s → mean 32; crashed once in two; cheapest in neither decision
    assert acc == ["heavy", "2", "min-acc", "2.00", "50.0 %", "32.00", "0.0 %"]
    assert jerk == ["heavy", "2", "min-jerk", "2.00", "0.0 %", "2.00", "100.0 %"]


def test_a_missing_label_folder_is_one_line_and_exit_2(tmp_path: object, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "missing" in err
