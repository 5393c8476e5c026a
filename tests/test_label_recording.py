"""`uds label recording`: a recorded flight and the gates' survey become a DroNet training set."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.core.frames import rot_z
from app.flight.course import load_course, save_track
from models.training.dataset import load_frames
from models.training.label_recording import passed, pose_at


def test_poses_between_samples_are_interpolated() -> None:
    ts = np.array([0.0, 0.02])
    pos = np.array([[0.0, 0.0, -1.0], [0.1, 0.0, -1.0]])
    q_yaw = np.array([np.cos(0.05), 0.0, 0.0, np.sin(0.05)])  # 0.1 rad of yaw
    quat = np.array([[1.0, 0.0, 0.0, 0.0], -q_yaw])  # the same rotation written with the other sign
    got = pose_at(0.01, (ts, pos, quat))
    assert got is not None
    p, q = got
    np.testing.assert_allclose(p, [0.05, 0.0, -1.0])
    assert abs(2 * np.arctan2(q[3], q[0]) - 0.05) < 1e-3  # halfway, the short way round
    assert pose_at(0.03, (ts, pos, quat)) is None


def test_a_pass_is_a_forward_crossing_near_the_centre() -> None:
    track = load_course("paper")
    g = track.gates[0]
    d = rot_z(g.yaw_rad)[:, 0]
    side = rot_z(g.yaw_rad)[:, 1]
    assert passed(track, 0, g.pos - 0.2 * d, g.pos + 0.2 * d)
    assert not passed(track, 0, g.pos + 0.2 * d, g.pos - 0.2 * d)  # backwards
    assert not passed(track, 0, g.pos - 0.2 * d + 3.0 * side, g.pos + 0.2 * d + 3.0 * side)  # beside it


@pytest.mark.slow
def test_a_recorded_flight_is_labelled_as_dronet_sees_it(recorded_flight: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The labels from telemetry and the survey agree with the shipped DroNet to within its own error, every
    gate of the course is labelled in order, and the set trains (a fine-tuning step from the shipped DroNet)."""
    from models.runtime.perception import load_perception

    course = tmp_path / "survey.json"
    save_track(load_course("paper"), course)
    out = tmp_path / "labelled"
    assert main(["label", "recording", str(recorded_flight / "flight.rec"), "--course", str(course), "--out",
                 str(out), "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    train, val = load_frames(out / "dronet_train"), load_frames(out / "dronet_val")
    assert summary["dronet_train"]["frames"] == len(train) and len(val) > 0
    gates = np.concatenate([train.labels["gate_index"], val.labels["gate_index"]])
    seen_gates = gates[gates >= 0]
    assert np.all(np.diff(seen_gates) >= 0) and set(seen_gates) == set(range(len(load_course("paper").gates)))
    p = load_perception("onnx")
    mean, std = np.array(p.meta.norm_mean), np.array(p.meta.norm_std)
    visible = np.flatnonzero(train.labels["vis"] == 0)
    pred = np.array([p.backend.dronet(np.ascontiguousarray(train.images[i]))[:4] * std + mean for i in visible])
    err = np.abs(pred - train.labels["pose"][visible])
    assert len(visible) > 50
    assert np.median(err[:, 0]) < 0.3 and np.median(np.degrees(err[:, 1:3])) < 3.0  # metres; θ, ψ degrees
    ft = tmp_path / "ft"
    assert main(["train", "dronet", "--init", "models/weights/dronet.pt", "--data", str(out), "--out", str(ft),
                 "--max-steps", "2", "--quiet"]) == 0
    assert (ft / "dronet.pt").is_file()


def test_bad_recordings_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["label", "recording", str(tmp_path), "--course", "paper", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a recording" in err[0]


@pytest.mark.slow
def test_fine_tuning_refuses_to_overwrite_its_start(recorded_flight: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "labelled"
    assert main(["label", "recording", str(recorded_flight / "flight.rec"), "--course", "paper", "--out",
                 str(out), "--quiet"]) == 0
    w = tmp_path / "w"
    w.mkdir()
    shutil.copy("models/weights/dronet.pt", w / "dronet.pt")
    capsys.readouterr()
    assert main(["train", "dronet", "--init", str(w / "dronet.pt"), "--data", str(out), "--out", str(w),
                 "--quiet"]) == 2
    assert "choose another --out" in capsys.readouterr().err


@pytest.mark.slow
def test_the_whole_loop_on_a_recording_in_the_held_out_style(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """Record a flight rendered in the style DroNet never trained on, label it from telemetry and the survey,
    fine-tune from the shipped DroNet and fit its novelty statistics: the steps a user takes on a new course."""
    from models.nets.dronet import load_dronet
    from models.runtime.novelty import load_novelty
    from models.runtime.version import file_sha256

    rec = tmp_path / "rec"
    main(["sim", "--planner", "min-vel", "--style", "shapes", "--track", "paper", "--seed", "1000001",
          "--noise", "none", "--record", str(rec), "--quiet"])  # the flight may hold; the recording is the point
    course = tmp_path / "survey.json"
    save_track(load_course("paper"), course)
    data = tmp_path / "labelled"
    assert main(["label", "recording", str(rec / "flight.rec"), "--course", str(course), "--out", str(data),
                 "--quiet"]) == 0
    train = load_frames(data / "dronet_train")
    assert len(train) >= 24 and (train.labels["vis"] <= 1).sum() >= 12  # however short the flight was
    assert np.all(train.labels["gate_pixels_any"] >= train.labels["pixels"])
    ft = tmp_path / "ft"
    assert main(["train", "dronet", "--init", "models/weights/dronet.pt", "--data", str(data), "--out", str(ft),
                 "--max-steps", "3", "--quiet"]) == 0
    load_dronet(ft / "dronet.pt")
    assert main(["train", "novelty", "--data", str(data), "--dronet", str(ft / "dronet.pt"), "--out", str(ft),
                 "--quiet"]) == 0
    load_novelty(ft / "novelty.npz", file_sha256(ft / "dronet.pt"))
    # CovNet relearns the new DroNet's errors from the recording alone (no simulated sequences)
    assert main(["train", "covnet", "--data", str(tmp_path / "no-sim-data"), "--recorded", str(data), "--dronet",
                 str(ft / "dronet.pt"), "--out", str(ft), "--max-steps", "3", "--quiet"]) == 0
    shutil.copy(ft / "covnet_nll.pt", ft / "covnet.pt")
    capsys.readouterr()
    main(["sim", "--planner", "min-jerk", "--style", "shapes", "--track", "paper", "--seed", "1000002", "--noise",
          "none", "--perception-backend", "torch", "--weights", str(ft), "--quiet", "--json"])
    flown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert flown["planner"] == "min-jerk" and flown["track"] == "paper"  # it flew on the fine-tuned networks
