"""`uds train covnet`: CovNet on DroNet's predictions over the CovNet sequence sets (DATA/covnet_{train,val}).

Windows: every run of 12 consecutive frames inside one flight (stride 1 for training, a cheap 12× on the
20k non-overlapping sequences; the stored sequences are the stride-12 subset), labelled at the newest
frame, kept where that frame shows the gate. With --dronet the sets are (re)labelled first.

Training: AdamW, lr 1e-3, weight decay 1e-2, batch 64, cosine decay, `--loss nll|mse` (models/nets/covnet.py).
The paper used lr 5e-4, batch 2, weight decay 1e-2, ~45 epochs; batch 2 is needlessly slow on a CPU.
Validation per epoch: the loss, and calibration per variable: mean z² (e²/σ̂²; 1 when calibrated), 1σ and
2σ coverage (68.3 % / 95.4 % for a Gaussian) and the Spearman rank correlation of σ̂² with e².
Files: OUT/covnet_{loss}.pt (best validation loss), OUT/covnet_{loss}_log.jsonl.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from models.nets.covnet import ARCH_COVNET, LOSSES, CovNet, CovnetConfig, covnet_loss
from models.nets.dronet import POSE_NAMES, PoseNorm, count_params, read_checkpoint, save_checkpoint
from models.runtime.version import file_sha256
from models.training.covnet_data import label_sequences, load_predictions
from models.training.dataset import SEQ_LEN, DataError, load_sequences
from models.training.results import TrainResult
from models.training.train_dronet import masks


@dataclass(frozen=True)
class CovnetTrainConfig:
    epochs: int = 20
    seed: int = 0
    loss: str = "nll"
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-2
    threads: int = 2
    max_steps: int | None = None
    label_workers: int = 2  # processes that replay flights and run DroNet when (re)labelling

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"covnet loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")


@dataclass(frozen=True)
class Windows:
    inputs: NDArray[np.float32]  # (M, 12, 4) normalised DroNet predictions
    sq_err: NDArray[np.float32]  # (M, 4) normalised squared error of the newest prediction
    end: NDArray[np.int64]  # frame index (into the set) of the newest frame


def build_windows(labels: dict[str, NDArray[Any]], pred: NDArray[np.float32], norm: PoseNorm,
                  stride: int = 1, newest_seen: bool = True) -> Windows:
    """Windows of 12 consecutive frames of one flight; `newest_seen`: keep those whose newest frame shows the
    gate (training and calibration), else those whose newest frame does not (the "no gate" measurement)."""
    seed, idx = labels["seed"], labels["index"]
    n = len(seed)
    ends = np.arange(SEQ_LEN - 1, n, stride, dtype=np.int64)
    starts = ends - (SEQ_LEN - 1)
    same = (seed[starts] == seed[ends]) & (idx[ends] - idx[starts] == SEQ_LEN - 1)  # one flight, contiguous
    reg, _ = masks(labels)
    ends = ends[same & (reg[ends] if newest_seen else (labels["vis"][ends] == 3))]
    mean, std = np.asarray(norm.mean, np.float32), np.asarray(norm.std, np.float32)
    pn = (pred - mean) / std
    e = pred - labels["pose"]
    e[:, 2:] = (e[:, 2:] + np.pi) % (2 * np.pi) - np.pi  # ψ, φ wrapped
    sq = ((e / std) ** 2).astype(np.float32)  # Eq. 7: R = diag(e eᵀ), normalised units
    gather = ends[:, None] - np.arange(SEQ_LEN - 1, -1, -1)[None, :]
    return Windows(pn[gather].astype(np.float32), sq[ends], ends)


def spearman(a: NDArray[np.float64], b: NDArray[np.float64]) -> float | None:
    if len(a) < 3:
        return None
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    c = np.corrcoef(ra, rb)[0, 1]
    return None if not np.isfinite(c) else float(c)


def calibration(var: NDArray[np.float64], sq_err: NDArray[np.float64]) -> dict[str, dict[str, float | None]]:
    """Per variable: mean z², 1σ/2σ coverage, Spearman(σ̂², e²) (scale-free: normalised or physical alike)."""
    z2 = sq_err / var
    out: dict[str, dict[str, float | None]] = {"mean_z2": {}, "coverage_1sigma": {}, "coverage_2sigma": {},
                                               "spearman": {}}
    for k, name in enumerate(POSE_NAMES):
        out["mean_z2"][name] = round(float(z2[:, k].mean()), 4) if len(z2) else None
        out["coverage_1sigma"][name] = round(float(np.mean(z2[:, k] <= 1.0)), 4) if len(z2) else None
        out["coverage_2sigma"][name] = round(float(np.mean(z2[:, k] <= 4.0)), 4) if len(z2) else None
        sp = spearman(var[:, k], sq_err[:, k])
        out["spearman"][name] = None if sp is None else round(sp, 4)
    return out


@torch.no_grad()
def predict_var(model: CovNet, inputs: NDArray[np.float32], batch: int = 1024) -> NDArray[np.float64]:
    model.eval()
    outs = [model(torch.from_numpy(inputs[k:k + batch])).double().numpy() for k in range(0, len(inputs), batch)]
    return np.concatenate(outs) if outs else np.zeros((0, 4))


def _prepare(data_dir: Path, split: str, dronet_path: str | None, sha: str | None, norm: PoseNorm,
             stride: int, progress: bool, workers: int = 2) -> tuple[Windows, dict[str, Any]]:
    seq_dir = data_dir / f"covnet_{split}"
    ss = load_sequences(seq_dir)
    if dronet_path is not None:
        try:
            load_predictions(seq_dir, sha)
        except DataError:
            label_sequences(seq_dir, dronet_path, workers=workers, progress=progress)
    pred, _, _ = load_predictions(seq_dir, sha)
    return build_windows(ss.labels, pred, norm, stride), ss.meta


def _join(a: Windows | None, b: Windows | None) -> Windows:
    parts = [w for w in (a, b) if w is not None]
    return Windows(np.concatenate([w.inputs for w in parts]), np.concatenate([w.sq_err for w in parts]),
                   np.concatenate([w.end for w in parts]))


def recorded_windows(folder: Path, dronet_file: str, norm: PoseNorm) -> Windows:
    """Windows over a labelled recording's frames (`uds label recording`), DroNet run on the stored frames."""
    from models.nets.dronet import load_dronet
    from models.training.dataset import load_frames
    from models.training.train_dronet import predict

    fs = load_frames(folder)
    model, _, _ = load_dronet(dronet_file)
    pose, _ = predict(model, norm, fs)
    return build_windows(fs.labels, pose.astype(np.float32), norm)


def train_covnet(data_dir: Path, out_dir: Path, cfg: CovnetTrainConfig = CovnetTrainConfig(),
                 dronet_path: str | None = None, progress: bool = True,
                 recorded: Path | None = None) -> TrainResult:
    """CovNet on DATA's simulated sequences and, with `recorded`, on the windows of a labelled recording
    (RECORDED/dronet_train for training, RECORDED/dronet_val for validation); a recording alone needs no DATA.
    The recording should be one DroNet was not fine-tuned on: CovNet learns the errors DroNet makes on
    frames it has not seen."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    dronet_file = dronet_path or str(out_dir / "dronet.pt")
    dck = read_checkpoint(dronet_file, "dronet-resnet8")
    norm = PoseNorm(tuple(dck["norm"]["mean"]), tuple(dck["norm"]["std"]))  # type: ignore[arg-type]
    sha = file_sha256(dronet_file)
    sim = recorded is None or (data_dir / "covnet_train" / "meta.json").is_file()
    train_sim, train_meta = _prepare(data_dir, "train", dronet_file, sha, norm, 1, progress, cfg.label_workers) \
        if sim else (None, {"config": None})
    val_sim = _prepare(data_dir, "val", dronet_file, sha, norm, 1, progress, cfg.label_workers)[0] if sim else None
    rec_train = rec_val = None
    if recorded is not None:
        rec_train = recorded_windows(recorded / "dronet_train", dronet_file, norm)
        if (recorded / "dronet_val" / "meta.json").is_file():
            rec_val = recorded_windows(recorded / "dronet_val", dronet_file, norm)
    if rec_val is None or len(rec_val.end) == 0:  # a short recording: validate on its training windows
        rec_val = rec_train
    train, val = _join(train_sim, rec_train), _join(val_sim, rec_val)
    if len(train.end) == 0 or len(val.end) == 0:
        raise DataError(f"{data_dir}: no CovNet windows with a visible gate")
    model = CovNet(CovnetConfig())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(train.end) // cfg.batch_size)
    total = steps_per_epoch * cfg.epochs if cfg.max_steps is None else min(cfg.max_steps, steps_per_epoch * cfg.epochs)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(1.0, s / total))))
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / f"covnet_{cfg.loss}_log.jsonl"
    log_path.unlink(missing_ok=True)
    x_all, y_all = torch.from_numpy(train.inputs), torch.from_numpy(train.sq_err)
    best, step, t0 = math.inf, 0, time.perf_counter()
    last_val: dict[str, Any] | None = None
    epochs_done = 0
    history: list[dict[str, Any]] = []
    for epoch in range(cfg.epochs):
        if cfg.max_steps is not None and step >= cfg.max_steps:
            break
        model.train()
        perm = torch.from_numpy(np.random.default_rng([cfg.seed, epoch]).permutation(len(train.end)))
        losses: list[float] = []
        bar = tqdm(range(steps_per_epoch), desc=f"covnet[{cfg.loss}] epoch {epoch + 1}/{cfg.epochs}",
                   disable=not progress, mininterval=0.1 if sys.stderr.isatty() else 30.0)
        for b in bar:
            if cfg.max_steps is not None and step >= cfg.max_steps:
                break
            idx = perm[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            loss = covnet_loss(model(x_all[idx]), y_all[idx], cfg.loss)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"covnet: non-finite loss at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            losses.append(float(loss.detach()))
        bar.close()
        var = predict_var(model, val.inputs)
        val_loss = float(covnet_loss(torch.from_numpy(var), torch.from_numpy(val.sq_err.astype(np.float64)),
                                     cfg.loss))
        metrics = {"loss": val_loss, "windows": len(val.end), **calibration(var, val.sq_err.astype(np.float64))}
        entry = {"epoch": epoch + 1, "step": step, "train_loss": float(np.mean(losses)) if losses else None,
                 "first_loss": losses[0] if losses else None, "val": metrics}
        history.append(entry)
        with log_path.open("a") as fh:
            fh.write(json.dumps(entry) + "\n")
        print(f"covnet[{cfg.loss}] epoch {epoch + 1}: train loss {entry['train_loss']:.4f}, val loss {val_loss:.4f}, "
              f"mean z² {metrics['mean_z2']}, 1σ {metrics['coverage_1sigma']}", flush=True)
        if val_loss < best:
            best = val_loss
            save_checkpoint(out_dir / f"covnet_{cfg.loss}.pt", ARCH_COVNET, model.config,
                            {k: v.contiguous() for k, v in model.state_dict().items()},
                            {"loss": cfg.loss, "norm": asdict(norm), "dronet_sha256": sha, "train_config": asdict(cfg),
                             "metrics": metrics, "epoch": epoch, "step": step, "params": count_params(model),
                             "train_wall_s": time.perf_counter() - t0, "history": history,
                             "data": {"train_windows": len(train.end), "val_windows": len(val.end),
                                      "train_meta": train_meta["config"],
                                      "recorded": None if recorded is None else str(recorded),
                                      "recorded_train_windows": 0 if rec_train is None else len(rec_train.end)}})
        last_val, epochs_done = metrics, epoch + 1
    return TrainResult("covnet", epochs_done, step, best, round(time.perf_counter() - t0, 1),
                       str(out_dir / f"covnet_{cfg.loss}.pt"), last_val)
