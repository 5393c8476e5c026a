"""Model pipeline smoke test: a tiny generated set, a few training steps, checkpoints and their errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from models.nets.covnet import CovNet, covnet_loss, load_covnet
from models.nets.dronet import DroNet, ModelLoadError, load_dronet, save_checkpoint
from models.training.dataset import DataError, gen_config, generate, load_frames, load_sequences
from models.training.flights import fly
from models.training.train_covnet import CovnetTrainConfig, train_covnet
from models.training.train_dronet import DronetTrainConfig, train_dronet
from sim_bridge.jobs import ExecConfig

ONE = ExecConfig(jobs=1)  # the data in this process


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("perception")
    for split in ("train", "val"):
        generate(gen_config("dronet", split, 32), root / f"dronet_{split}", progress=False, jobs=ONE)
        generate(gen_config("covnet", split, 8 if split == "train" else 4), root / f"covnet_{split}",
                 progress=False, jobs=ONE)
    return root


@pytest.fixture(scope="module")
def weights(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("weights")
    cfg = DronetTrainConfig(epochs=2, batch_size=8, max_steps=6, warmup_steps=1, bf16=False, eval_batch=16)
    result = train_dronet(data_dir, out, cfg, progress=False)
    assert result.steps == 6 and math.isfinite(result.best_val_loss)
    return out


@pytest.mark.slow
def test_generated_sets_are_complete_and_replayable(data_dir: Path) -> None:
    fs = load_frames(data_dir / "dronet_train")
    assert fs.images.shape == (32, 200, 200, 3) and fs.images.dtype == np.uint8
    assert fs.labels["pose"].shape == (32, 4) and set(np.unique(fs.labels["vis"])) <= {0, 1, 2, 3}
    assert fs.meta["frames"] == 32 and fs.labels["seed"].max() < 500_000  # train seeds below val's
    ss = load_sequences(data_dir / "covnet_train")
    assert len(ss.windows) == 8 and ss.labels["seed"].min() >= 100_000
    # Frame k of a flight is reproducible from (seed, k): the CovNet sets rely on it.
    first = next(fly(int(fs.labels["seed"][0]), every=3))
    assert np.array_equal(first.image_rgb, fs.images[0])
    assert np.allclose(first.pose, fs.labels["pose"][0])


@pytest.mark.slow
def test_dronet_overfits_one_batch(data_dir: Path) -> None:
    torch.manual_seed(0)
    fs = load_frames(data_dir / "dronet_train")
    x = torch.from_numpy(np.array(fs.images[:8])).permute(0, 3, 1, 2).float()
    y = torch.randn(8, 5)
    model = DroNet()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(8):
        loss = ((model(x) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < losses[0]


@pytest.mark.slow
def test_dronet_checkpoint_loads_and_predicts(weights: Path) -> None:
    model, norm, ckpt = load_dronet(weights / "dronet.pt")
    out = model(torch.full((2, 3, 200, 200), 128.0))
    assert out.shape == (2, 5) and torch.isfinite(out).all()
    assert ckpt["train_config"]["batch_size"] == 8 and len(norm.std) == 4
    with pytest.raises(ValueError, match="expects"):
        model(torch.zeros(1, 3, 100, 100))


@pytest.mark.slow
def test_covnet_labels_and_trains(data_dir: Path, weights: Path) -> None:
    cfg = CovnetTrainConfig(epochs=2, batch_size=16, max_steps=4, label_workers=1)
    result = train_covnet(data_dir, weights, cfg, dronet_path=str(weights / "dronet.pt"), progress=False)
    assert result.steps == 4 and math.isfinite(result.best_val_loss)
    model, ckpt = load_covnet(weights / "covnet_nll.pt")
    var = model(torch.zeros(3, 12, 4))
    assert var.shape == (3, 4) and (var > 0).all() and ckpt["loss"] == "nll"
    sq = torch.rand(3, 4)
    assert torch.isfinite(covnet_loss(var, sq, "mse")) and torch.isfinite(covnet_loss(var, sq, "nll"))


@pytest.mark.slow
def test_bad_weights_give_one_line_errors(weights: Path, tmp_path: Path, data_dir: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ModelLoadError, match="no such weights file"):
        load_dronet(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes((weights / "dronet.pt").read_bytes()[:5000])
    with pytest.raises(ModelLoadError, match="corrupt"):
        load_dronet(corrupt)
    other = tmp_path / "covnet.pt"
    save_checkpoint(other, "covnet-lstm", CovNet().config, CovNet().state_dict(), {})
    with pytest.raises(ModelLoadError, match="architecture"):
        load_dronet(other)
    ckpt = torch.load(weights / "dronet.pt", weights_only=True)
    ckpt["version"] = 99
    old = tmp_path / "old.pt"
    torch.save(ckpt, old)
    with pytest.raises(ModelLoadError, match="version"):
        load_dronet(old)
    with pytest.raises(DataError, match="no meta.json"):
        load_frames(tmp_path)
    assert main(["train", "covnet", "--data", str(data_dir), "--out", str(tmp_path), "--dronet", str(corrupt)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt" in err[0]
