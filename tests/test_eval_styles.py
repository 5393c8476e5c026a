"""The "no gate" split and the goal table of `uds eval perception`, on hand-made labels."""

from __future__ import annotations

import numpy as np

from models.training.eval_styles import GOALS, Predictions, blank_frames, perception_goals, visibility_split


def _labels(vis: list[int], pixels: list[int], any_px: list[int]) -> dict[str, np.ndarray]:
    return {"vis": np.array(vis, np.int8), "pixels": np.array(pixels, np.int32),
            "gate_pixels_any": np.array(any_px, np.int32)}


def test_empty_frames_are_those_without_any_gate_pixel() -> None:
    # two gate frames, one frame showing only another gate, two empty frames
    lab = _labels([0, 1, 3, 3, 3], [900, 400, 0, 0, 0], [1200, 400, 300, 0, 0])
    prob = np.array([0.9, 0.4, 0.8, 0.2, 0.7])
    v = visibility_split(lab, prob)
    assert (v["gate_frames"], v["other_gate_frames"], v["empty_frames"]) == (2, 1, 2)
    assert v["gate_said_gate"] == 0.5 and v["other_gate_said_gate"] == 1.0 and v["empty_said_no_gate"] == 0.5


def test_goals_compare_each_value_in_its_own_direction() -> None:
    dronet = {"mae_clean_visible_2_10m": {"r_m": 0.12}, "mae_disturbed": {"r_m": 0.3},
              "visibility": {"empty_said_no_gate": 0.97, "gate_said_gate": 0.985}}
    held_out = {"all": {"mae_clean_visible_2_10m": {"r_m": 0.39}, "r_err_over_1m_flagged_3x": 0.6}}
    bench = {"backends": {"onnx": {"threads_1": {"tick": {"p99_ms": 4.2}}}}}
    g = perception_goals(dronet, held_out, bench)
    assert set(g) == set(GOALS)
    met = {k: v["met"] for k, v in g.items()}
    assert met == {"r_mae_clean_2_10m_in_distribution_m": True, "r_mae_disturbed_in_distribution_m": False,
                   "r_mae_clean_2_10m_held_out_m": True, "held_out_r_err_over_1m_flagged_3x": False,
                   "empty_frames_said_no_gate": True, "gate_frames_said_gate": False,
                   "tick_p99_ms_onnx_1_thread": True}
    unmeasured = perception_goals(dronet, None, None)
    assert unmeasured["r_mae_clean_2_10m_held_out_m"]["met"] is None
    assert unmeasured["tick_p99_ms_onnx_1_thread"]["met"] is None


def test_a_blank_frame_counts_as_no_gate_and_is_reported_apart() -> None:
    # frames 0 and 2 are blank: DroNet says gate on both; the flight (and so the split) says no gate
    lab = _labels([0, 1, 3, 3, 3], [900, 400, 0, 0, 0], [1200, 400, 300, 0, 0])
    lab["pose"] = np.array([[6.0, 1.6, 0, 0], [4.0, 1.6, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], np.float32)
    lab["levels"] = np.array([[4, 0, 0, 3, 0, 0.6]] + [[0] * 6] * 4, np.float32)
    pose = np.array([[3.5, 1.6, 0, 0], [4.2, 1.6, 0, 0], [3.5, 1.6, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], float)
    pred = Predictions(pose, np.array([0.83, 0.9, 0.83, 0.2, 0.7]), None, np.array([0.2, 12.0, 0.3, 9.0, 15.0]))
    np.testing.assert_array_equal(pred.prob, [0.0, 0.9, 0.0, 0.2, 0.7])
    v = visibility_split(lab, pred.prob)
    assert v["gate_said_gate"] == 0.5 and v["other_gate_said_gate"] == 0.0
    b = blank_frames(lab, pred)
    assert (b["frames"], b["clean"], b["gate_frames"], b["dronet_said_gate"]) == (2, 1, 1, 1.0)
    assert b["r_mae_seen_m"] == 2.5 and b["r_mae_seen_not_blank_m"] == 0.2 and b["gate_said_gate_not_blank"] == 1.0
    assert b["clean_contrast_min_grey"] == 0.3  # frame 2: clean, yet blank (a flat scene)
