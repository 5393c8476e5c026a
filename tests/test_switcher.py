"""Switcher: numpy forward = torch forward, flight-disjoint splits, the threshold tuner, and a tiny
label-generation + training smoke run through the CLI (with the shipped perception in the loop)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from app.core.planners import SWITCHER_CLASSES
from models.nets.dronet import save_checkpoint
from models.runtime.switcher import ARCH_SWITCHER, build_mlp, export_switcher_npz, load_switcher
from models.runtime.version import ModelLoadError
from models.training.train_switcher import _Arch, split_by_flight, tune_threshold

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "weights"
RULE = {"thresholds": [1, 2], "strategies": ["min-vel", "min-jerk", "safe"]}  # a whole threshold rule


def test_numpy_forward_matches_torch(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_mlp()
    mean, std = np.arange(17, dtype=float), np.linspace(1, 2, 17)
    save_checkpoint(tmp_path / "s.pt", ARCH_SWITCHER, _Arch(), model.state_dict(),
                    {"feature_mean": mean.tolist(), "feature_std": std.tolist()})
    w, _ = load_switcher(tmp_path / "s.pt")
    x = np.random.default_rng(0).normal(size=(6, 17)) * 3
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(((x - mean) / std).astype(np.float32))), dim=1).numpy()
    np.testing.assert_allclose(w.probs(x), ref, atol=1e-5)


def test_npz_copy_matches_and_loads_without_torch(tmp_path: Path) -> None:
    torch.manual_seed(1)
    save_checkpoint(tmp_path / "s.pt", ARCH_SWITCHER, _Arch(), build_mlp().state_dict(),
                    {"feature_mean": [0.5] * 17, "feature_std": [2.0] * 17, "threshold": RULE})
    export_switcher_npz(tmp_path / "s.pt", tmp_path / "s.npz")
    w_pt, _ = load_switcher(tmp_path / "s.pt")
    w_np, meta = load_switcher(tmp_path / "s.npz")
    x = np.random.default_rng(1).normal(size=(20, 17))
    np.testing.assert_array_equal(w_pt.probs(x), w_np.probs(x))
    assert meta["threshold"] == {"thresholds": [1.0, 2.0], "strategies": RULE["strategies"]}
    assert len(meta["source_sha256"]) == 64
    code = ("import sys; from models.runtime.switcher import load_switcher; load_switcher(sys.argv[1]); "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "s.npz")], check=True, timeout=120)


@pytest.mark.parametrize("content", [b"", b"not a zip", b"PK\x03\x04broken"])
def test_corrupt_switcher_npz_is_a_load_error(tmp_path: Path, content: bytes) -> None:
    (tmp_path / "s.npz").write_bytes(content)
    with pytest.raises(ModelLoadError, match="s.npz"):
        load_switcher(tmp_path / "s.npz")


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


@pytest.mark.slow
def test_label_generation_and_training_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "planner"
    assert main(["data", "planner", "--flights", "2", "--flight-limit", "4", "--horizon", "0.6", "--jobs", "1",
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
    assert res["test"]["size"] == 0 or set(res["permutation_importance_test"]) >= {"none", "variances", "dpos"}
    assert (tmp_path / "w" / "switcher.npz").is_file()
    with np.load(data / "samples.npz") as z:  # what a label recipe needs to re-cost offline
        assert z["arrival_s"].shape == z["crash_frac"].shape == z["dist_m"].shape == (meta["samples"], 5)
        assert np.all((z["crash_frac"] >= 0) & (z["crash_frac"] <= 1)) and np.all(z["dist_m"] >= 0)
    # The risk-aware recipe: time to the gate + a crash penalty, each class's cost regressed.
    assert main(["train", "switcher", "--data", str(data), "--out", str(tmp_path / "r"), "--epochs", "2",
                 "--objective", "regress", "--label-cost", "time", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["eval", "switcher", "--data", str(data), "--switcher", str(tmp_path / "r" / "switcher.pt"),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["label_cost"] == "time"
    assert res["test"]["size"] == 0 or set(res["test_crash_rate"]) >= {"uds", "oracle", "min-acc"}
    # Scored with another crash penalty: its own (30 s) gives the same figures; another is named in the result
    # and leaves the recipe-free crash rates alone. A paper-label switcher has no crash penalty to change.
    for penalty in ("30", "1000"):
        assert main(["eval", "switcher", "--data", str(data), "--switcher", str(tmp_path / "r" / "switcher.pt"),
                     "--json", "--crash-penalty", penalty]) == 0
        other = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert other["crash_penalty_s"] == float(penalty) and other["test_crash_rate"] == res["test_crash_rate"]
        if penalty == "30":
            assert other == res
    assert main(["eval", "switcher", "--data", str(data), "--switcher", str(tmp_path / "w" / "switcher.pt"),
                 "--crash-penalty", "60"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "time label only" in err[0]
    # Restricted to two classes: the others can never win the argmax, on the torch-free copy too.
    assert main(["train", "switcher", "--data", str(data), "--out", str(tmp_path / "a"), "--epochs", "2",
                 "--objective", "regress", "--label-cost", "time", "--classes", "min-acc,min-jerk", "--quiet"]) == 0
    w2, _ = load_switcher(tmp_path / "a" / "switcher.npz")
    probe = np.random.default_rng(0).normal(size=(64, 17)) * w2.std + w2.mean
    assert set(w2.probs(probe).argmax(axis=1).tolist()) <= {1, 2}
    # On-policy data: the trained switcher flies while the labels are made.
    assert main(["data", "planner", "--flights", "1", "--seed0", "900100", "--flight-limit", "4", "--horizon",
                 "0.6", "--jobs", "1", "--behaviour", str(tmp_path / "r" / "switcher.npz"),
                 "--out", str(tmp_path / "onp"), "--quiet", "--json"]) == 0
    onp = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert onp["config"]["behaviour"] == str(tmp_path / "r" / "switcher.npz")
    # The labels name the behaviour by its bytes too: a path can later hold another switcher.
    from models.runtime.version import file_sha256

    assert file_sha256(tmp_path / "r" / "switcher.npz") in onp["files_sha256"].values()
    assert json.loads((tmp_path / "onp" / "meta.json").read_text())["files_sha256"] == onp["files_sha256"]


def test_time_label_cost_charges_hovering_and_crashes() -> None:
    """A rollout that stops short of the gate pays the distance left; a crash pays the penalty."""
    from models.training.train_switcher import TTG_SPEED_M_S, label_costs

    data = {"costs": np.ones((1, 5)), "arrival_s": np.array([[1.0, 1.0, 2.0, 2.0, 2.0]]),
            "dist_m": np.array([[0.0, 0.0, 0.0, 0.0, 3.0]]), "crash_frac": np.array([[0.0, 0.5, 0.0, 0.0, 0.0]])}
    c = label_costs(data, "time", 30.0)
    assert c[0].tolist() == [1.0, 16.0, 2.0, 2.0, 2.0 + 3.0 / TTG_SPEED_M_S]
    assert np.array_equal(label_costs(data, "paper", 30.0), data["costs"])


def test_missing_planner_data_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "switcher", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "uds data planner" in err[0]


@pytest.mark.slow
def test_labels_restricted_to_two_classes_match_the_full_run(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    # Each class is rolled out from its own copy of the snapshot, so labelling only min-acc and min-jerk
    # gives the very same numbers for them as labelling all five (and 2.5x fewer rollouts).
    common = ["data", "planner", "--flights", "1", "--seed0", "900201", "--flight-limit", "4", "--horizon", "0.6",
              "--jobs", "1", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "all")]) == 0
    assert main([*common, "--classes", "min-acc,min-jerk", "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    with np.load(tmp_path / "all" / "samples.npz") as a, np.load(tmp_path / "two" / "samples.npz") as b:
        assert len(a["seed"]) > 0
        keep = [k for k, s in enumerate(SWITCHER_CLASSES) if s.value in ("min-acc", "min-jerk")]
        drop = [k for k in range(len(SWITCHER_CLASSES)) if k not in keep]
        # A snapshot where the two tie but the others don't would be kept by one run only: none here.
        assert np.array_equal(a["t_s"], b["t_s"]) and np.array_equal(a["features"], b["features"])
        for key in ("costs", "arrival_s", "crash_frac", "dist_m", "outcomes"):
            assert np.array_equal(a[key][:, keep], b[key][:, keep]), key
        assert np.isnan(b["costs"][:, drop]).all()
        assert np.array_equal(b["labels"], np.asarray(keep)[np.argmin(b["costs"][:, keep], axis=1)])
    meta = json.loads((tmp_path / "two" / "meta.json").read_text())
    assert meta["classes_labelled"] == ["min-acc", "min-jerk"] and meta["crash_share_per_class"]["safe"] is None
    # A switcher that may choose an unlabelled class cannot train on it: one line, exit 2.
    assert main(["train", "switcher", "--data", str(tmp_path / "two"), "--out", str(tmp_path / "w"), "--epochs",
                 "1", "--quiet"]) == 2
    assert "no labels for" in capsys.readouterr().err
    assert main(["train", "switcher", "--data", str(tmp_path / "two"), "--out", str(tmp_path / "w"), "--epochs",
                 "1", "--objective", "regress", "--label-cost", "time", "--classes", "min-acc,min-jerk",
                 "--quiet"]) == 0


def _sample_set(path: Path, seed0: int, flights: int, labelled: tuple[str, ...], rng: np.random.Generator) -> None:
    """A synthetic `uds data planner` folder: min-jerk-stop is cheapest where feature 16 (σ²_sum) is high,
    min-acc elsewhere; the classes not in `labelled` have no cost, as with `--classes`."""
    n = flights * 30
    x = rng.normal(size=(n, 17))
    x[:, 16] = np.abs(x[:, 16])  # a variance
    arrival = np.full((n, 5), 3.0)
    arrival[:, 1] = np.where(x[:, 16] > 0.7, 6.0, 1.0)  # min-acc
    arrival[:, 2] = 2.0  # min-jerk
    arrival[:, 3] = np.where(x[:, 16] > 0.7, 1.5, 4.0)  # min-jerk-stop
    arrival += rng.normal(scale=0.05, size=arrival.shape)
    names = [s.value for s in SWITCHER_CLASSES]
    off = np.array([nm not in labelled for nm in names])
    arrival[:, off] = np.nan
    zeros = np.where(off, np.nan, 0.0) + np.zeros((n, 5))
    path.mkdir()
    np.savez(path / "samples.npz", seed=np.repeat(np.arange(seed0, seed0 + flights), 30).astype(np.int32),
             features=x, costs=arrival.copy(), labels=np.nanargmin(arrival, axis=1), arrival_s=arrival,
             dist_m=zeros, crash_frac=zeros)


def test_runs_labelled_with_different_classes_train_one_regression(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Two-class labels joined with three-class ones: each output learns from the samples that have its cost,
    so the third class is learned from the three-class run alone, and scoring skips the samples without it."""
    from models.training.train_switcher import _loss

    rng = np.random.default_rng(0)
    _sample_set(tmp_path / "two", 0, 40, ("min-acc", "min-jerk"), rng)
    _sample_set(tmp_path / "three", 100, 40, ("min-acc", "min-jerk", "min-jerk-stop"), rng)
    data = f"{tmp_path / 'two'},{tmp_path / 'three'}"
    three = ["--classes", "min-acc,min-jerk,min-jerk-stop", "--label-cost", "time", "--seed", "0", "--quiet"]
    assert main(["train", "switcher", "--data", data, "--out", str(tmp_path / "ce"), *three]) == 2
    assert "regression objective" in capsys.readouterr().err
    assert main(["train", "switcher", "--data", data, "--out", str(tmp_path / "w"), "--epochs", "40",
                 "--objective", "regress", *three]) == 0
    w, _ = load_switcher(tmp_path / "w" / "switcher.npz")
    probe = np.abs(np.random.default_rng(1).normal(size=(400, 17)))
    pick = w.probs(probe).argmax(axis=1)
    hi, lo = probe[:, 16] > 1.2, probe[:, 16] < 0.2
    assert np.mean(pick[hi] == 3) > 0.9 and np.mean(pick[lo] == 1) > 0.9
    capsys.readouterr()
    assert main(["eval", "switcher", "--data", data, "--switcher", str(tmp_path / "w" / "switcher.pt"),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0 < res["test"]["size"] <= 8 * 30  # the test flights of the three-class run only
    assert all(np.isfinite(v) for v in res["test_mean_cost"].values())
    assert res["test_mean_cost"]["uds"] < min(res["test_mean_cost"][c] for c in ("min-acc", "min-jerk-stop"))
    # On fully labelled samples the masked loss is the plain one.
    logits, costs = torch.randn(8, 5), torch.rand(8, 5)
    allowed = torch.tensor([False, True, True, True, False])
    plain = _loss(logits, None, costs, "regress", allowed)
    masked = _loss(logits, None, costs, "regress", allowed, allowed.expand(8, 5))
    assert torch.allclose(plain, masked)
