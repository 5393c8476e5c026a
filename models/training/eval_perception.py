"""`uds eval perception`: DroNet and CovNet on the held-out test splits (seeds 700,000… and 800,000…).

DroNet is scored on DATA/dronet_test (stored frames): mean absolute error per variable (r in m, angles in
degrees) on frames where the gate is seen, clean vs disturbed, per distance band, per disturbance severity
and per kind; the visibility ("no gate") output's accuracy per visibility class and on empty frames; the
same per renderer style family, and on a held-out family's frames (`--held-out`); a constant prediction
(the training mean) as the baseline every learned figure must beat; and each perception goal, met or not
(`models.training.eval_styles`).

CovNet is scored on every 12-frame window of DATA/covnet_test whose newest frame shows the gate; DroNet's
predictions on it come from replaying the flights (models/training/covnet_data.py, done once, cached beside the set):
per variable mean z² = e²/σ̂² (1 when calibrated), 1σ and 2σ coverage (68.3 / 95.4 % for a Gaussian), the
Spearman rank correlation of σ̂² with e², and the ratio of mean predicted σ²_sum (m² + rad², as the paper's
noise table) on disturbed frames to clean ones.

Severity of a frame's disturbance and its dominant kind: `models.training.severity`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.nets.covnet import load_covnet
from models.nets.dronet import POSE_NAMES, PoseNorm, load_dronet
from models.runtime.novelty import NOVELTY_FILE, NoveltyModel, load_novelty
from models.runtime.version import file_sha256
from models.training.covnet_data import label_sequences, load_predictions
from models.training.dataset import DISTANCE_BANDS_M, DataError, load_frames, load_sequences
from models.training.eval_styles import (
    blank_frames,
    goals_by_style,
    held_out_block,
    perception_goals,
    predict_with_novelty,
    style_block,
    visibility_split,
)
from models.training.flights import VIS_CODES
from models.training.results import PerceptionEval
from models.training.severity import LEVEL_NAMES, SEVERITY_BINS, dominant_kind, severity, severity_bin
from models.training.system_goals import system_goals
from models.training.train_covnet import build_windows, calibration, predict_var, spearman
from models.training.train_dronet import clean_mask, mae_dict, masks, pose_errors
from sim_bridge.jobs import ExecConfig


def _band_names() -> list[str]:
    e = DISTANCE_BANDS_M
    return [f"{e[k]:g}-{e[k + 1]:g} m" if math.isfinite(e[k + 1]) else f">= {e[k]:g} m" for k in range(len(e) - 1)]


def _novelty_beside(dronet_path: str | Path) -> NoveltyModel | None:
    """The novelty statistics fitted to this DroNet, if they lie beside it."""
    path = Path(dronet_path).with_name(NOVELTY_FILE)
    return load_novelty(path, file_sha256(dronet_path)) if path.is_file() else None


def eval_dronet(dronet_path: str | Path, data_dir: Path, held_out: str | Path | None = None
                ) -> tuple[dict[str, Any], PoseNorm]:
    model, norm, _ = load_dronet(dronet_path)
    fs = load_frames(data_dir / "dronet_test")
    novelty = _novelty_beside(dronet_path)
    pred = predict_with_novelty(model, norm, fs, novelty)
    pose, prob, nu = pred.pose, pred.prob, pred.nu  # P(gate) as the flight uses it: 0 on a blank frame
    lab = fs.labels
    reg, vis_t = masks(lab)
    true = lab["pose"].astype(np.float64)
    err = pose_errors(pose, true)
    const = pose_errors(np.broadcast_to(np.asarray(norm.mean), true.shape).copy(), true)
    clean = clean_mask(lab["levels"])
    r = true[:, 0]
    goal = reg & clean & (lab["vis"] == 0) & (r >= 2.0) & (r <= 10.0)
    bands = np.searchsorted(np.asarray(DISTANCE_BANDS_M[1:-1]), r, side="right")
    sev_bin = severity_bin(severity(lab["levels"]))
    kind = dominant_kind(lab["levels"])
    vis_pred = prob >= 0.5
    nu_ref = None if nu is None or not clean.any() else float(nu[clean].mean())
    return {
        "frames": len(fs),
        "frames_seen": int(reg.sum()),
        "mae_clean": mae_dict(err[reg & clean]),
        "mae_disturbed": mae_dict(err[reg & ~clean]),
        "mae_clean_visible_2_10m": mae_dict(err[goal]),
        "frames_clean_visible_2_10m": int(goal.sum()),
        "mae_seen": mae_dict(err[reg]),
        "constant_baseline_mae_seen": mae_dict(const[reg]),
        "by_distance": {name: {"frames": int((reg & (bands == k)).sum()), **mae_dict(err[reg & (bands == k)])}
                        for k, name in enumerate(_band_names())},
        "by_severity": {name: {"frames": int((reg & (sev_bin == k)).sum()), **mae_dict(err[reg & (sev_bin == k)])}
                        for k, (name, _, _) in enumerate(SEVERITY_BINS)},
        "by_kind_disturbed": {name: {"frames": int((reg & ~clean & (kind == k)).sum()),
                                     **mae_dict(err[reg & ~clean & (kind == k)])}
                              for k, name in enumerate(LEVEL_NAMES)},
        "visibility": {
            "accuracy": round(float(np.mean(vis_pred == vis_t)), 4),
            "recall_gate": round(float(np.mean(vis_pred[vis_t])), 4) if vis_t.any() else None,
            "no_gate_recall": round(float(np.mean(~vis_pred[~vis_t])), 4) if (~vis_t).any() else None,
            "by_class": {name: {"frames": int((lab["vis"] == k).sum()),
                                "said_gate": round(float(np.mean(vis_pred[lab["vis"] == k])), 4)
                                if (lab["vis"] == k).any() else None}
                         for k, name in enumerate(VIS_CODES)},
            **visibility_split(lab, prob),
        },
        "blank_frames": blank_frames(lab, pred),
        "nu_mean_clean": _round(nu_ref),
        "by_style": style_block(fs, pose, prob, nu, nu_ref),
        "held_out": None if held_out is None else held_out_block(model, norm, Path(held_out), novelty, nu_ref),
    }, norm


def _sum_phys(v_norm: NDArray[np.float64], std: NDArray[np.float64]) -> NDArray[np.float64]:
    return (v_norm * std**2).sum(axis=1)


def eval_covnet(covnet_path: str | Path, dronet_path: str | Path, data_dir: Path, norm: PoseNorm,
                workers: int | ExecConfig = 2, progress: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    model, cck = load_covnet(covnet_path)
    sha = file_sha256(dronet_path)
    if cck.get("dronet_sha256") != sha:
        raise DataError(f"{covnet_path}: trained on another DroNet than {dronet_path}")
    seq_dir = data_dir / "covnet_test"
    ss = load_sequences(seq_dir)
    try:
        load_predictions(seq_dir, sha)
    except DataError:
        label_sequences(seq_dir, dronet_path, workers=workers, progress=progress)
    pred, vis_prob, _ = load_predictions(seq_dir, sha)
    win = build_windows(ss.labels, pred, norm, stride=1)
    var = predict_var(model, win.inputs)
    sq = win.sq_err.astype(np.float64)
    std = np.asarray(norm.std, np.float64)
    levels = ss.labels["levels"][win.end]
    clean = clean_mask(levels)
    var_sum = _sum_phys(var, std)
    err_sum = _sum_phys(sq, std)
    sev_bin = severity_bin(severity(levels))
    cal = calibration(var, sq)
    ratio = float(var_sum[~clean].mean() / var_sum[clean].mean()) if clean.any() and (~clean).any() else None
    out = {
        "windows": len(win.end),
        "loss": str(cck.get("loss")),
        **cal,
        "disturbed_to_clean_var_ratio": None if ratio is None else round(ratio, 3),
        "mean_var_sum_clean": round(float(var_sum[clean].mean()), 4) if clean.any() else None,
        "mean_var_sum_disturbed": round(float(var_sum[~clean].mean()), 4) if (~clean).any() else None,
        "mean_sq_err_sum_clean": round(float(err_sum[clean].mean()), 4) if clean.any() else None,
        "mean_sq_err_sum_disturbed": round(float(err_sum[~clean].mean()), 4) if (~clean).any() else None,
        "spearman_var_sum_vs_err_sum": _round(spearman(var_sum, err_sum)),
        "calibration_clean": calibration(var[clean], sq[clean]),
        "calibration_disturbed": calibration(var[~clean], sq[~clean]),
        "by_severity": {name: {"windows": int((sev_bin == k).sum()),
                               "mean_var_sum": _round(float(var_sum[sev_bin == k].mean()))
                               if (sev_bin == k).any() else None,
                               "mean_sq_err_sum": _round(float(err_sum[sev_bin == k].mean()))
                               if (sev_bin == k).any() else None}
                        for k, (name, _, _) in enumerate(SEVERITY_BINS)},
    }
    # "No gate": CovNet's σ²_sum on windows whose newest frame shows no gate, against the visible windows.
    nog = build_windows(ss.labels, pred, norm, stride=1, newest_seen=False)
    if len(nog.end) and len(var_sum):
        nog_sum = _sum_phys(predict_var(model, nog.inputs), std)
        p95 = float(np.quantile(var_sum, 0.95))
        out["no_gate"] = {"windows": len(nog.end), "mean_var_sum": _round(float(nog_sum.mean())),
                          "median_var_sum": _round(float(np.median(nog_sum))),
                          "share_above_visible_p95": _round(float(np.mean(nog_sum > p95))),
                          "visible_p95_var_sum": _round(p95),
                          "share_dronet_says_gate": _round(float(np.mean(vis_prob[nog.end] >= 0.5))),
                          "share_caught_by_either": _round(float(np.mean((vis_prob[nog.end] < 0.5)
                                                                         | (nog_sum > p95))))}
    extra = {"win": win, "var": var, "pred": pred, "labels": ss.labels, "std": std}
    return out, extra


def _round(v: float | None, nd: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(v, nd)


def eval_perception(data_dir: str | Path, dronet_path: str | Path, covnet_path: str | Path,
                    figure: str | Path | None = None, workers: int | ExecConfig = 2, progress: bool = True,
                    compare_covnet: str | Path | None = None, held_out: str | Path | None = None,
                    bench: dict[str, Any] | None = None, compare_dronet: str | Path | None = None,
                    goal_cards: str | Path | None = None) -> PerceptionEval:
    """`goal_cards`: also report the race, switcher and fine-tuning goals from the tables committed there."""
    import torch

    system = system_goals(goal_cards) if goal_cards is not None else {}  # a bad folder fails before the work

    torch.set_num_threads(2)
    data = Path(data_dir)
    dronet, norm = eval_dronet(dronet_path, data, held_out)
    covnet, extra = eval_covnet(covnet_path, dronet_path, data, norm, workers, progress)
    other_part = None
    dronet_other = None
    if compare_dronet is not None:
        other_d, _ = eval_dronet(compare_dronet, data, held_out)
        dronet_other = {"weights": str(compare_dronet), "dronet": other_d}
    if compare_covnet is not None:
        other, _ = eval_covnet(compare_covnet, dronet_path, data, norm, workers, progress)
        other_part = {"weights": str(compare_covnet), "covnet": other}
    fig_path = None
    if figure is not None:
        from models.training.perception_figure import noise_figure

        fig = noise_figure(extra, Path(figure))
        fig_path = None if fig is None else str(fig)
    return PerceptionEval(frames=dronet["frames"], dronet=dronet, covnet=covnet,
                          weights={"dronet": str(dronet_path), "covnet": str(covnet_path)},
                          variables=tuple(POSE_NAMES), covnet_other=other_part, figure=fig_path,
                          goals={**perception_goals(dronet, dronet["held_out"], bench), **system},
                          dronet_other=dronet_other, goals_by_style=goals_by_style(dronet, dronet["held_out"]))
