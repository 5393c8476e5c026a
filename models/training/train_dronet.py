"""`uds train dronet`: DroNet on the generated frames (DATA/dronet_train, validated on DATA/dronet_val).

Loss: the paper's Eq. 6 on normalised targets, L = (1/N) Σ_n ||y_n − ŷ_n||², over frames where the gate is
seen (dronet.MIN_PIXELS), plus BCE on the visibility logit over all frames (the "no gate" output); frames
without the next gate weigh `no_gate_weight` in it (they are few, and a gate called where there is none is
the costly mistake).

Departure from the paper (recorded in every checkpoint): the paper trained SGD, lr 1e-4, batch 16,
weight decay 1e-2, 100 epochs on 175k sequences. On a 2-core CPU that would take days; AdamW (lr 1e-3,
decoupled weight decay 1e-2), batch 64, 300 warm-up steps then a cosine decay, channels_last, 2 threads,
bf16 autocast on the conv trunk converges within ~15 epochs of 60k frames (the speed is in the model card).
Augmentation: horizontal flip of half of every batch with (ψ, φ) → (−ψ, −φ), an exact symmetry of the centred camera.

Files (OUT): dronet.pt (best validation loss: weights, normalisation, metrics), dronet_last.pt (+ optimizer
and schedule, for --resume), dronet_log.jsonl (one line per epoch).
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
from torch import nn

from models.nets.dronet import (
    ARCH_DRONET,
    MIN_PIXELS,
    DroNet,
    DronetConfig,
    ModelLoadError,
    PoseNorm,
    count_params,
    read_checkpoint,
    save_checkpoint,
)
from models.training.dataset import FrameSet, load_frames
from models.training.results import TrainResult

BASELINE_NOISE_MAX = 0.6  # the presets' always-on sensor noise; "clean" = no episode active


@dataclass(frozen=True)
class DronetTrainConfig:
    epochs: int = 15
    seed: int = 0
    batch_size: int | None = 64
    lr: float | None = 1e-3
    weight_decay: float = 1e-2
    warmup_steps: int = 300
    vis_weight: float = 1.0
    no_gate_weight: float = 3.0  # BCE weight of frames without the next gate: few, and the costly miss
    threads: int = 2
    flip: bool = True
    bf16: bool = True  # bf16 autocast for the conv trunk where the CPU has bf16 units (~1.5× faster); head in fp32
    max_steps: int | None = None
    max_train_frames: int | None = None
    eval_batch: int = 200
    # (style family, weight): a family's frames are drawn this many times as often as the others' (with
    # replacement, the epoch's length unchanged); empty = every frame once per epoch
    style_weights: tuple[tuple[str, float], ...] = ()

    @property
    def batch(self) -> int:
        return self.batch_size or 64

    @property
    def peak_lr(self) -> float:
        return self.lr or 1e-3


def masks(labels: dict[str, NDArray[Any]]) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(regression mask: the gate is seen, visibility target: visible or partial)."""
    vis = labels["vis"]
    return (vis != 3) & (labels["pixels"] >= MIN_PIXELS), vis <= 1


def clean_mask(levels: NDArray[np.float32]) -> NDArray[np.bool_]:
    return ~np.any(levels[:, :5] != 0, axis=1) & (levels[:, 5] <= BASELINE_NOISE_MAX)


def pose_norm_from(labels: dict[str, NDArray[Any]]) -> PoseNorm:
    reg, _ = masks(labels)
    pose = labels["pose"][reg].astype(np.float64)
    if len(pose) < 2:
        return PoseNorm.default()
    mean = tuple(float(v) for v in pose.mean(axis=0))
    std = tuple(float(max(v, 1e-3)) for v in pose.std(axis=0))
    return PoseNorm(mean, std)  # type: ignore[arg-type]


def batch_tensors(fs: FrameSet, idx: NDArray[np.int64],
                  flip: NDArray[np.bool_] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(images (B, 3, 200, 200) float 0–255 in channels_last memory, poses (B, 4) float32) for sorted idx.

    `flip` mirrors the chosen rows left-right, with (ψ, φ) → (−ψ, −φ) (done on uint8: cheap).
    """
    imgs = np.ascontiguousarray(fs.images[idx])
    pose = fs.labels["pose"][idx].copy()
    if flip is not None and flip.any():
        imgs[flip] = imgs[flip][:, :, ::-1]
        pose[flip, 2:] *= -1.0
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float()  # NHWC memory = channels_last strides
    return x.contiguous(memory_format=torch.channels_last), torch.from_numpy(pose)


def _angle_err(d: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.abs((d + np.pi) % (2 * np.pi) - np.pi)


def pose_errors(pred: NDArray[np.float64], true: NDArray[np.float64]) -> NDArray[np.float64]:
    """|error| per variable: r in m, angles in rad (ψ, φ wrapped)."""
    e = np.abs(pred - true)
    e[:, 2] = _angle_err(pred[:, 2] - true[:, 2])
    e[:, 3] = _angle_err(pred[:, 3] - true[:, 3])
    return e


def mae_dict(err: NDArray[np.float64]) -> dict[str, float | None]:
    if len(err) == 0:
        return {"r_m": None, "theta_deg": None, "psi_deg": None, "phi_deg": None}
    m = err.mean(axis=0)
    return {"r_m": round(float(m[0]), 4), "theta_deg": round(math.degrees(m[1]), 3),
            "psi_deg": round(math.degrees(m[2]), 3), "phi_deg": round(math.degrees(m[3]), 3)}


@torch.no_grad()
def predict_features(model: DroNet, norm: PoseNorm, fs: FrameSet, batch: int = 200,
                     indices: NDArray[np.int64] | None = None
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(poses (N, 4) in physical units, visibility probabilities (N,), first-stage features (N, 32) — what
    the novelty score reads) for the frames of fs, in one DroNet pass per batch."""
    model.eval()
    idx_all = np.arange(len(fs)) if indices is None else indices
    poses, probs, feats = [], [], []
    for k in range(0, len(idx_all), batch):
        idx = idx_all[k:k + batch]
        x = torch.from_numpy(np.array(fs.images[idx])).permute(0, 3, 1, 2).float()
        out, means = model.forward_stages(x.contiguous(memory_format=torch.channels_last))
        poses.append(norm.denormalise(out[:, :4]).double().numpy())
        probs.append(torch.sigmoid(out[:, 4]).double().numpy())
        feats.append(means[0].double().numpy())
    return np.concatenate(poses), np.concatenate(probs), np.concatenate(feats)


def predict(model: DroNet, norm: PoseNorm, fs: FrameSet, batch: int = 200,
            indices: NDArray[np.int64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(poses (N, 4) in physical units, visibility probabilities (N,)) for the frames of fs."""
    pose, prob, _ = predict_features(model, norm, fs, batch, indices)
    return pose, prob


def sampling_weights(styles: NDArray[np.str_], style_weights: tuple[tuple[str, float], ...]) -> NDArray[np.float64]:
    """Per-frame draw probabilities: each frame weighs its family's weight (1 when not named)."""
    w = np.ones(len(styles))
    for family, weight in style_weights:
        if not weight > 0:
            raise ValueError(f"--style-weight {family}={weight}: the weight must be > 0")
        if not np.any(styles == family):
            raise ValueError(f"--style-weight {family}: no training frame is in that style family "
                             f"(the set has {', '.join(sorted(set(styles.tolist())))})")
        w[styles == family] = weight
    return w / w.sum()


def evaluate(model: DroNet, norm: PoseNorm, fs: FrameSet, batch: int = 200) -> dict[str, Any]:
    pose, prob = predict(model, norm, fs, batch)
    lab = fs.labels
    reg, vis_t = masks(lab)
    true = lab["pose"].astype(np.float64)
    err = pose_errors(pose, true)
    std = np.asarray(norm.std)
    sq_n = ((pose - true) / std) ** 2
    sq_n[:, 2:] = (err[:, 2:] / std[2:]) ** 2
    bce = -np.mean(np.where(vis_t, np.log(np.clip(prob, 1e-7, 1)), np.log(np.clip(1 - prob, 1e-7, 1))))
    clean = clean_mask(lab["levels"])
    r = true[:, 0]
    goal = reg & clean & (lab["vis"] == 0) & (r >= 2.0) & (r <= 10.0)
    return {
        "loss": float(sq_n[reg].sum(axis=1).mean() + bce) if reg.any() else float(bce),
        "mse_norm": float(sq_n[reg].sum(axis=1).mean()) if reg.any() else None,
        "vis_bce": float(bce),
        "vis_accuracy": float(np.mean((prob > 0.5) == vis_t)),
        "frames": int(len(fs)), "frames_seen": int(reg.sum()), "frames_goal_subset": int(goal.sum()),
        "mae_seen": mae_dict(err[reg]),
        "mae_clean_visible_2_10m": mae_dict(err[goal]),
        "mae_disturbed_seen": mae_dict(err[reg & ~clean]),
        **_by_style(fs, err, goal, reg & ~clean),
    }


def _by_style(fs: FrameSet, err: NDArray[np.float64], goal: NDArray[np.bool_],
              disturbed: NDArray[np.bool_]) -> dict[str, Any]:
    """r MAE per style family (clean visible 2–10 m; disturbed), for sets drawn in more than one."""
    styles = fs.styles()
    families = sorted(set(styles.tolist()))
    if len(families) < 2:
        return {}
    return {"mae_clean_visible_2_10m_by_style": {f: mae_dict(err[goal & (styles == f)])["r_m"] for f in families},
            "mae_disturbed_seen_by_style": {f: mae_dict(err[disturbed & (styles == f)])["r_m"] for f in families}}


def bf16_fast() -> bool:
    """Whether this CPU has bf16 units (AVX-512 BF16 or AMX): without them bf16 autocast is emulated, several
    times slower than float32, so training runs in float32 there."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def _schedule(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))


def train_dronet(data_dir: Path, out_dir: Path, cfg: DronetTrainConfig = DronetTrainConfig(),
                 resume: bool = False, progress: bool = True, init: Path | None = None) -> TrainResult:
    """Train DroNet on DATA/dronet_train (validated on DATA/dronet_val); `init`: fine-tune that checkpoint
    (its weights and its pose normalisation, so its outputs keep their meaning)."""
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    train = load_frames(data_dir / "dronet_train")
    val = load_frames(data_dir / "dronet_val")
    n_train = len(train) if cfg.max_train_frames is None else min(len(train), cfg.max_train_frames)
    norm = pose_norm_from({k: v[:n_train] for k, v in train.labels.items()})
    reg_all, vis_all = masks(train.labels)
    draw_p = sampling_weights(train.styles()[:n_train], cfg.style_weights) if cfg.style_weights else None

    model = DroNet(DronetConfig())
    if init is not None:
        if (out_dir / "dronet.pt").resolve() == Path(init).resolve():
            raise ValueError(f"--init {init} is the file this run writes; choose another --out")
        from models.nets.dronet import load_dronet

        model, norm, _ = load_dronet(init)
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    use_bf16 = cfg.bf16 and bf16_fast()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.peak_lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, n_train // cfg.batch)
    total = steps_per_epoch * cfg.epochs if cfg.max_steps is None else min(cfg.max_steps, steps_per_epoch * cfg.epochs)
    warmup = min(cfg.warmup_steps, total // 10 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _schedule(s, total, warmup))
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "dronet_log.jsonl"
    start_epoch, step, best, wall_before = 0, 0, math.inf, 0.0
    history: list[dict[str, Any]] = []
    if resume:
        ck = read_checkpoint(out_dir / "dronet_last.pt", ARCH_DRONET)
        try:
            model.load_state_dict(ck["state_dict"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ModelLoadError(f"{out_dir / 'dronet_last.pt'}: cannot resume ({exc})") from None
        start_epoch, step, best = int(ck["epoch"]) + 1, int(ck["step"]), float(ck["best_val_loss"])
        wall_before = float(ck["train_wall_s"])
        history = list(ck.get("history", []))
    elif log_path.exists():
        log_path.unlink()
    mean_t, std_t = torch.tensor(norm.mean), torch.tensor(norm.std)
    t_start = time.perf_counter()
    images_seen = 0
    last_val: dict[str, Any] | None = None
    epochs_done, train_wall = start_epoch, wall_before
    for epoch in range(start_epoch, cfg.epochs):
        if cfg.max_steps is not None and step >= cfg.max_steps:
            break
        model.train()
        rng = np.random.default_rng([cfg.seed, epoch])
        perm = rng.permutation(n_train) if draw_p is None else rng.choice(n_train, size=n_train, p=draw_p)
        losses: list[float] = []
        t_ep = time.perf_counter()
        n_ep = 0
        bar = tqdm(range(steps_per_epoch), desc=f"dronet epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
                   unit="batch", smoothing=0.05, mininterval=0.1 if sys.stderr.isatty() else 30.0)
        for b in bar:
            if cfg.max_steps is not None and step >= cfg.max_steps:
                break
            idx = np.sort(perm[b * cfg.batch:(b + 1) * cfg.batch])
            x, pose = batch_tensors(train, idx, rng.uniform(size=len(idx)) < 0.5 if cfg.flip else None)
            y = (pose - mean_t) / std_t
            reg = torch.from_numpy(reg_all[idx]).float()
            vis_t = torch.from_numpy(vis_all[idx]).float()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
                out = model(x)
            # Eq. 6 on the frames that show the gate: (1/N) Σ ||y − ŷ||²
            mse = (((out[:, :4] - y) ** 2).sum(dim=1) * reg).sum() / reg.sum().clamp(min=1.0)
            w_vis = 1.0 + (cfg.no_gate_weight - 1.0) * (1.0 - vis_t)
            bce = nn.functional.binary_cross_entropy_with_logits(out[:, 4].float(), vis_t, weight=w_vis)
            loss = mse + cfg.vis_weight * bce
            if not torch.isfinite(loss):
                raise FloatingPointError(f"dronet: non-finite loss at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            n_ep += len(idx)
            losses.append(float(loss.detach()))
            if progress and step % 20 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}", img_s=f"{n_ep / (time.perf_counter() - t_ep):.0f}")
        bar.close()
        images_seen += n_ep
        ep_wall = time.perf_counter() - t_ep
        metrics = evaluate(model, norm, val, cfg.eval_batch)
        entry = {"epoch": epoch + 1, "step": step, "train_loss": float(np.mean(losses)) if losses else None,
                 "first_loss": losses[0] if losses else None, "lr": float(sched.get_last_lr()[0]),
                 "images_per_s": round(n_ep / max(ep_wall, 1e-9), 1), "epoch_wall_s": round(ep_wall, 1),
                 "val": metrics}
        history.append(entry)
        with log_path.open("a") as fh:
            fh.write(json.dumps(entry) + "\n")
        m = metrics["mae_seen"]
        print(f"dronet epoch {epoch + 1}: train loss {entry['train_loss']:.4f}, val loss {metrics['loss']:.4f}, "
              f"val MAE r {m['r_m']} m, θ {m['theta_deg']}°, ψ {m['psi_deg']}°, φ {m['phi_deg']}°, "
              f"vis acc {metrics['vis_accuracy']:.3f}, {entry['images_per_s']} img/s", flush=True)
        train_wall = wall_before + time.perf_counter() - t_start
        extra = {"norm": asdict(norm), "train_config": {**asdict(cfg), "init": None if init is None else str(init),
                                                        "bf16_used": use_bf16},
                 "metrics": metrics, "epoch": epoch,
                 "step": step, "train_wall_s": train_wall, "data": {"train_frames": n_train, "val_frames": len(val),
                                                                    "train_meta": train.meta["config"]},
                 "params": count_params(model), "history": history}
        state = {k: v.contiguous() for k, v in model.state_dict().items()}
        if metrics["loss"] < best:
            best = metrics["loss"]
            save_checkpoint(out_dir / "dronet.pt", ARCH_DRONET, model.config, state, {**extra, "best_val_loss": best})
        save_checkpoint(out_dir / "dronet_last.pt", ARCH_DRONET, model.config, state,
                        {**extra, "best_val_loss": best, "optimizer": opt.state_dict(),
                         "scheduler": sched.state_dict()})
        last_val, epochs_done = metrics, epoch + 1
    wall = time.perf_counter() - t_start
    return TrainResult("dronet", epochs_done, step, best, round(train_wall, 1), str(out_dir / "dronet.pt"),
                       last_val, images_per_s=round(images_seen / max(wall, 1e-9), 1))
