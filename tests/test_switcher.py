"""Switcher: numpy forward = torch forward, flight-disjoint splits, the threshold tuner, and a tiny
label-generation + training smoke run through the CLI (with the shipped perception in the loop)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from app.planners import SWITCHER_CLASSES
from models.dronet import save_checkpoint
from models.switcher import ARCH_SWITCHER, build_mlp, load_switcher
from models.train_switcher import _Arch, split_by_flight, tune_threshold

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "weights"


def test_numpy_forward_matches_torch(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_mlp()
    mean, std = np.arange(17, dtype=float), np.linspace(1, 2, 17)
    save_checkpoint(tmp_path / "s.pt", ARCH_SWITCHER, _Arch(), model.state_dict(),
                    {"feature_mean": mean.tolist(), "feature_std": std.tolist(), "threshold": {}})
    w, _ = load_switcher(tmp_path / "s.pt")
    x = np.random.default_rng(0).normal(size=(6, 17)) * 3
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(((x - mean) / std).astype(np.float32))), dim=1).numpy()
    np.testing.assert_allclose(w.probs(x), ref, atol=1e-5)


def test_splits_are_disjoint_by_flight() -> None:
    seeds = np.repeat(np.arange(900_000, 900_050), 7).astype(np.int32)
    m = split_by_flight(seeds, 0)
    assert not (m["train"] & m["val"]).any() and not (m["train"] & m["test"]).any() and not (m["val"] & m["test"]).any()
    assert (m["train"] | m["val"] | m["test"]).all()
    for a in ("train", "val", "test"):
        for b in ("train", "val", "test"):
            if a != b:
                assert not set(seeds[m[a]]) & set(seeds[m[b]])


def test_threshold_tuner_finds_the_regimes() -> None:
    """Low σ²_sum: min-acc cheapest; high: safe cheapest; the tuner must find both."""
    rng = np.random.default_rng(1)
    v = rng.uniform(0, 2, 400)
    feats = np.zeros((400, 17))
    feats[:, 16] = v
    costs = np.full((400, 5), 10.0)
    costs[v < 1.0, 1] = 1.0
    costs[v >= 1.0, 4] = 1.0
    th = tune_threshold(feats, costs)
    assert th["val_mean_cost"] < 1.5
    assert th["strategies"][0] == "min-acc" and th["strategies"][-1] == "safe"


@pytest.mark.skipif(not (WEIGHTS / "covnet.onnx").is_file(), reason="shipped perception weights not present")
def test_label_generation_and_training_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "planner"
    assert main(["data", "planner", "--flights", "2", "--flight-limit", "4", "--horizon", "0.6", "--workers", "1",
                 "--out", str(data), "--quiet", "--json"]) == 0
    meta = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert meta["samples"] > 0 and sum(meta["class_counts"].values()) == meta["samples"]
    with np.load(data / "samples.npz") as z:
        assert z["features"].shape == (meta["samples"], 17) and z["costs"].shape == (meta["samples"], 5)
        assert np.array_equal(z["labels"], np.argmin(z["costs"], axis=1))
    assert main(["train", "switcher", "--data", str(data), "--out", str(tmp_path / "w"), "--epochs", "2",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", "switcher", "--data", str(data), "--switcher", str(tmp_path / "w" / "switcher.pt"),
                 "--json", "--figure", str(tmp_path / "c.png"), "--card", str(tmp_path / "card")]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"train", "val", "test", "majority_baseline_accuracy"} <= set(res)
    assert res["classes"] == [s.value for s in SWITCHER_CLASSES]
    assert (tmp_path / "card" / "switcher.md").stat().st_size > 200


def test_missing_planner_data_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "switcher", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "uds data planner" in err[0]
