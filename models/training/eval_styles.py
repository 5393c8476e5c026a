"""DroNet per renderer style family, the "no gate" output on empty frames, and the perception goals.

A frame set's flights are each drawn in one style family (`models.training.flights.family_of`, from the
set's `styles`); the held-out family's frames come from another folder (`uds data perception --styles
shapes --split test`). For each family: the pose errors (clean, fully visible, 2–10 m; disturbed) and
the visibility output as the flight uses it (*no gate* on a blank frame, whatever DroNet says:
`models.runtime.perception.block_contrast`) on

- *empty* frames, which show no gate at all (`gate_pixels_any` = 0): the share it calls *no gate*;
- *other gate* frames, where the next gate is out of view but another is in it: the share it calls *gate*;
- *gate* frames (the next gate visible or partial): the share it calls *gate*.

ν (the novelty score, `models.runtime.novelty`) is measured on the same frames when the weights have
their `novelty.npz`: the unfamiliar-scene goal asks that on held-out-style frames whose r error is over
1 m, ν be at least 3× its mean on clean in-distribution frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.runtime.perception import BLANK_CONTRAST, block_contrast
from models.training.dataset import FrameSet
from models.training.train_dronet import clean_mask, mae_dict, masks, pose_errors, predict_features

BATCH = 200
# The goals, with the comparison each is held to (≤ for errors and times, ≥ for shares).
GOALS: dict[str, tuple[str, float]] = {
    "r_mae_clean_2_10m_in_distribution_m": ("<=", 0.15),
    "r_mae_disturbed_in_distribution_m": ("<=", 0.25),
    "r_mae_clean_2_10m_held_out_m": ("<=", 0.4),
    "held_out_r_err_over_1m_flagged_3x": (">=", 1.0),
    "empty_frames_said_no_gate": (">=", 0.95),
    "gate_frames_said_gate": (">=", 0.99),
    "tick_p99_ms_onnx_1_thread": ("<=", 5.0),
}


@dataclass(frozen=True)
class Predictions:
    """DroNet on a frame set: poses (N, 4) physical, its P(gate) (N,), ν (N,) or None, and each frame's block
    contrast (N,) in grey levels."""

    pose: NDArray[np.float64]
    prob_dronet: NDArray[np.float64]
    nu: NDArray[np.float64] | None
    contrast: NDArray[np.float64]

    @property
    def blank(self) -> NDArray[np.bool_]:
        return self.contrast < BLANK_CONTRAST

    @property
    def prob(self) -> NDArray[np.float64]:
        """P(gate) as the flight uses it: 0 on a blank frame (`PerceptionEstimate.gate_visible`)."""
        return np.where(self.blank, 0.0, self.prob_dronet)


def predict_with_novelty(model: Any, norm: Any, fs: FrameSet, novelty: Any | None) -> Predictions:
    """DroNet's poses, P(gate) and ν in one pass per batch, and the frames' block contrasts."""
    pose, prob, feats = predict_features(model, norm, fs, BATCH)
    contrast = np.array([block_contrast(np.asarray(fs.images[i])) for i in range(len(fs))], np.float64)
    return Predictions(pose, prob, None if novelty is None else novelty.d2_batch(feats) / novelty.d2_ref, contrast)


def blank_frames(lab: dict[str, NDArray[Any]], pred: Predictions) -> dict[str, Any]:
    """The blank frames (block contrast under one grey level): how many, how many of them clean or labelled
    *gate*, what DroNet alone says of them, its range error on those where the gate is seen, and the lowest
    contrast of any clean frame (how far the threshold lies from an undisturbed scene)."""
    reg, gate = masks(lab)
    b = pred.blank
    clean = clean_mask(lab["levels"])
    err = pose_errors(pred.pose, lab["pose"].astype(np.float64))[:, 0]
    return {"frames": int(b.sum()), "share": _share(b), "clean": int((b & clean).sum()),
            "clean_contrast_min_grey": round(float(pred.contrast[clean].min()), 2) if clean.any() else None,
            "gate_frames": int((b & gate).sum()), "dronet_said_gate": _share(pred.prob_dronet[b] >= 0.5),
            "r_mae_seen_m": round(float(err[b & reg].mean()), 3) if (b & reg).any() else None,
            "r_mae_seen_not_blank_m": round(float(err[~b & reg].mean()), 3) if (~b & reg).any() else None,
            # the gate frames that show something: the share of them the flight calls *gate*
            "gate_said_gate_not_blank": _share(pred.prob[gate & ~b] >= 0.5),
            "threshold_grey": BLANK_CONTRAST}


def _share(mask: NDArray[np.bool_]) -> float | None:
    return round(float(mask.mean()), 4) if len(mask) else None


def visibility_split(lab: dict[str, NDArray[Any]], prob: NDArray[np.float64]) -> dict[str, Any]:
    """The visibility output on empty, other-gate and gate frames (module docstring)."""
    said_gate = prob >= 0.5
    _, gate = masks(lab)
    empty = np.asarray(lab["gate_pixels_any"]) == 0
    other = ~gate & ~empty
    return {"empty_frames": int(empty.sum()), "empty_said_no_gate": _share(~said_gate[empty]),
            "other_gate_frames": int(other.sum()), "other_gate_said_gate": _share(said_gate[other]),
            "gate_frames": int(gate.sum()), "gate_said_gate": _share(said_gate[gate])}


def style_block(fs: FrameSet, pose: NDArray[np.float64], prob: NDArray[np.float64],
                nu: NDArray[np.float64] | None, nu_clean_ref: float | None,
                style: NDArray[np.str_] | None = None) -> dict[str, Any]:
    """Per style family (or per `style` label given): frames, pose errors, the visibility split and (with ν)
    the unfamiliar flag."""
    lab = fs.labels
    reg, _ = masks(lab)
    true = lab["pose"].astype(np.float64)
    err = pose_errors(pose, true)
    clean = clean_mask(lab["levels"])
    r = true[:, 0]
    goal = reg & clean & (lab["vis"] == 0) & (r >= 2.0) & (r <= 10.0)
    style = fs.styles() if style is None else style
    out: dict[str, Any] = {}
    for name in sorted(set(style.tolist())):
        m = style == name
        big = m & reg & (err[:, 0] > 1.0)
        block: dict[str, Any] = {
            "frames": int(m.sum()), "frames_clean_visible_2_10m": int((m & goal).sum()),
            "mae_clean_visible_2_10m": mae_dict(err[m & goal]), "mae_disturbed": mae_dict(err[m & reg & ~clean]),
            "mae_seen": mae_dict(err[m & reg]),
            "visibility": visibility_split({k: lab[k][m] for k in ("vis", "pixels", "gate_pixels_any")}, prob[m]),
            "r_err_over_1m": int(big.sum()),
        }
        if nu is not None:
            block["nu_mean_clean"] = round(float(nu[m & clean].mean()), 4) if (m & clean).any() else None
            block["r_err_over_1m_flagged"] = _share(nu[big] > 1.0)
            block["r_err_over_1m_flagged_3x"] = None if nu_clean_ref is None else _share(nu[big] >= 3 * nu_clean_ref)
        out[name] = block
    return out


def check_goal(value: float | None, rule: tuple[str, float]) -> dict[str, Any]:
    """A goal row: the value, the rule as text, and whether it is met (None: not measured)."""
    op, limit = rule
    met = None if value is None else {"<=": value <= limit, ">=": value >= limit, "<": value < limit}[op]
    return {"value": value, "goal": f"{op} {limit:g}", "met": met}


def perception_goals(dronet: dict[str, Any], held_out: dict[str, Any] | None,
                     bench: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    """Each goal (GOALS) with its measured value and whether it is met (None: not measured)."""
    ho = (held_out or {}).get("all", {})
    one_thread = (bench or {}).get("backends", {}).get("onnx", {}).get("threads_1", {})
    values = {
        "r_mae_clean_2_10m_in_distribution_m": dronet["mae_clean_visible_2_10m"]["r_m"],
        "r_mae_disturbed_in_distribution_m": dronet["mae_disturbed"]["r_m"],
        "r_mae_clean_2_10m_held_out_m": (ho.get("mae_clean_visible_2_10m") or {}).get("r_m"),
        "held_out_r_err_over_1m_flagged_3x": ho.get("r_err_over_1m_flagged_3x"),
        "empty_frames_said_no_gate": dronet["visibility"].get("empty_said_no_gate"),
        "gate_frames_said_gate": dronet["visibility"].get("gate_said_gate"),
        "tick_p99_ms_onnx_1_thread": (one_thread.get("tick") or {}).get("p99_ms"),
    }
    return {k: check_goal(values[k], GOALS[k]) for k in GOALS}


def goals_by_style(dronet: dict[str, Any], held_out: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    """The perception goals for each style family on its own: the training families against the
    in-distribution targets, the held-out family against its own (range error ≤ 0.4 m, big errors flagged)."""

    def rows(b: dict[str, Any], r_goal: str, middle: dict[str, Any]) -> dict[str, Any]:
        vis = b["visibility"]
        return {"r_mae_clean_2_10m_m": check_goal(b["mae_clean_visible_2_10m"].get("r_m"), GOALS[r_goal]), **middle,
                "empty_frames_said_no_gate": check_goal(vis.get("empty_said_no_gate"),
                                                        GOALS["empty_frames_said_no_gate"]),
                "gate_frames_said_gate": check_goal(vis.get("gate_said_gate"), GOALS["gate_frames_said_gate"])}

    out: dict[str, dict[str, Any]] = {}
    for name, b in (dronet.get("by_style") or {}).items():
        out[name] = rows(b, "r_mae_clean_2_10m_in_distribution_m", {"r_mae_disturbed_m": check_goal(
            b["mae_disturbed"].get("r_m"), GOALS["r_mae_disturbed_in_distribution_m"])})
    for name, b in ((held_out or {}).get("by_style") or {}).items():
        out[name] = {**rows(b, "r_mae_clean_2_10m_held_out_m", {"r_err_over_1m_flagged_3x": check_goal(
            b.get("r_err_over_1m_flagged_3x"), GOALS["held_out_r_err_over_1m_flagged_3x"])}), "held_out": True}
    return out


def held_out_block(model: Any, norm: Any, folder: Path, novelty: Any | None,
                   nu_clean_ref: float | None) -> dict[str, Any]:
    """The held-out family's frames (FOLDER/dronet_test): per family and over all of them."""
    from models.training.dataset import load_frames

    fs = load_frames(folder / "dronet_test")
    p = predict_with_novelty(model, norm, fs, novelty)
    per = style_block(fs, p.pose, p.prob, p.nu, nu_clean_ref)
    whole = style_block(fs, p.pose, p.prob, p.nu, nu_clean_ref, np.full(len(fs), "all"))
    return {"folder": str(folder), "by_style": per, "all": whole["all"], "blank_frames": blank_frames(fs.labels, p)}
