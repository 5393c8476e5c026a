"""How unfamiliar a frame looks to DroNet: a Mahalanobis distance on its first layer's pooled features.

CovNet's variances describe the errors it saw in training: it reads DroNet's last 12 predictions, so a
frame unlike the training world that DroNet answers steadily (and wrongly) keeps σ² low. This signal is
epistemic: how far the frame's features lie from the features of clean training frames.

    f  = the channel means of DroNet's first stage (conv 5×5/32 stride 2, then max-pool): 32 numbers
    z  = (f − μ) / s                               (per-feature standardisation; μ, s from the fit set)
    d² = zᵀ P z,  P = ((1 − λ)·C + λ·I)⁻¹          (C the correlation of z over the fit set; λ shrinkage)
    ν  = d² / d²_ref                               (d²_ref: the fit set's 99th percentile of d²)

ν ≤ 1 on 99 % of clean training frames. The variances the flight uses are CovNet's times max(1, ν), so
in distribution they are CovNet's unchanged, and an unfamiliar frame raises them.

A second statistic, the same formula fitted to *all* training frames, disturbed ones included, decides
the flight's hold on unfamiliar scenes (`unfamiliarity`, ν_all = d²_all / d²_all,ref). Fitted to clean
frames only, ν also rises on the training set's own disturbances (motion blur, noise, dropouts), which
DroNet and CovNet were trained on and fly through; holding on those braked the drone to a hover for most
of a noisy race. ν_all is large only for a look unlike every training frame.

Why the first stage and not the penultimate features: on the validation frames the first stage's 32
channel means separate disturbed from clean frames far better than the penultimate 128 do (the model card,
`models/weights/novelty.md`, gives both, from `uds train novelty`). The disturbances that break DroNet are
photometric and sensor effects, which the first layer sees directly.

The statistics live in `novelty.npz` beside the weights, with the sha256 of the DroNet they belong to.
One d×d product (d = 32) per tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models.runtime.npz import meta_member, read_npz
from models.runtime.version import ModelLoadError, check_weights_file

FEATURE_DIM = 32
SHRINKAGE = 0.05  # chosen on the validation split, not the test split
REF_QUANTILE = 0.99
NOVELTY_FILE = "novelty.npz"
NOVELTY_LAYER = "conv0-pool-mean"


@dataclass(frozen=True)
class NoveltyModel:
    mean: NDArray[np.float64]  # (d,)
    scale: NDArray[np.float64]  # (d,) > 0
    precision: NDArray[np.float64]  # (d, d), symmetric positive definite
    d2_ref: float  # the fit set's REF_QUANTILE of d²
    dronet_sha256: str
    fit_frames: int
    shrinkage: float = SHRINKAGE
    hold: NoveltyModel | None = None  # fitted to all training frames, disturbed ones included: the hold's

    def unfamiliarity(self, features: NDArray[np.floating]) -> float:
        """ν_all, the hold's statistic: ≤ 1 on 99 % of all training frames (ν when `hold` is absent)."""
        return (self if self.hold is None else self.hold).score(features)

    def d2(self, features: NDArray[np.floating]) -> float:
        """d² = zᵀ P z for one feature vector (d,)."""
        z = (np.asarray(features, np.float64) - self.mean) / self.scale
        return float(z @ self.precision @ z)

    def score(self, features: NDArray[np.floating]) -> float:
        """ν = d² / d²_ref: ≤ 1 on 99 % of clean training frames."""
        return self.d2(features) / self.d2_ref

    def d2_batch(self, features: NDArray[np.floating]) -> NDArray[np.float64]:
        z = (np.asarray(features, np.float64) - self.mean) / self.scale
        return np.einsum("ij,jk,ik->i", z, self.precision, z)

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp.npz")
        meta: dict[str, object] = {"layer": NOVELTY_LAYER, "dronet_sha256": self.dronet_sha256,
                                   "fit_frames": self.fit_frames, "shrinkage": self.shrinkage}
        arrays: dict[str, Any] = {"mean": self.mean, "scale": self.scale, "precision": self.precision,
                                  "d2_ref": np.float64(self.d2_ref)}
        if self.hold is not None:
            h = self.hold
            meta["hold_fit_frames"] = h.fit_frames
            arrays.update(hold_mean=h.mean, hold_scale=h.scale, hold_precision=h.precision,
                          hold_d2_ref=np.float64(h.d2_ref))
        np.savez(tmp, **arrays, meta_json=meta_member(meta))
        tmp.replace(p)
        return p


def fit_novelty(features: NDArray[np.floating], dronet_sha256: str, shrinkage: float = SHRINKAGE) -> NoveltyModel:
    """The statistics of (N, d) features of clean training frames (N > d)."""
    f = np.asarray(features, np.float64)
    if f.ndim != 2 or f.shape[0] <= f.shape[1] or not np.all(np.isfinite(f)):
        raise ValueError(f"novelty fit needs finite (N, d) features with N > d, got {f.shape}")
    mean = f.mean(0)
    scale = f.std(0) + 1e-6
    z = (f - mean) / scale
    corr = np.cov(z.T)
    precision = np.linalg.inv((1.0 - shrinkage) * corr + shrinkage * np.eye(f.shape[1]))
    precision = 0.5 * (precision + precision.T)
    d2 = np.einsum("ij,jk,ik->i", z, precision, z)
    return NoveltyModel(mean, scale, precision, float(np.quantile(d2, REF_QUANTILE)), dronet_sha256, len(f),
                        shrinkage)


def load_novelty(path: str | Path, dronet_sha256: str) -> NoveltyModel:
    """`novelty.npz`, checked: the keys, shapes and values, and that it belongs to this DroNet."""
    p = Path(path)
    check_weights_file(p, "novelty statistics (make them with `uds train novelty`)")
    data, meta = read_npz(p, "novelty file")

    def part(prefix: str) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float] | None:
        mean, scale = np.asarray(data[prefix + "mean"], np.float64), np.asarray(data[prefix + "scale"], np.float64)
        precision = np.asarray(data[prefix + "precision"], np.float64)
        d2_ref = float(data[prefix + "d2_ref"])
        d = mean.shape[0]
        ok = (mean.shape == scale.shape == (d,) and precision.shape == (d, d) and d == FEATURE_DIM
              and d2_ref > 0.0 and np.all(scale > 0.0) and np.isfinite(d2_ref)
              and all(np.all(np.isfinite(a)) for a in (mean, scale, precision)) and np.allclose(precision, precision.T))
        return (mean, scale, precision, d2_ref) if ok else None

    try:
        sha = str(meta["dronet_sha256"])
        fit_frames, shrinkage = int(meta["fit_frames"]), float(meta["shrinkage"])
        main = part("")
        hold = part("hold_") if "hold_mean" in data else None
        ok = main is not None and meta.get("layer") == NOVELTY_LAYER and ("hold_mean" not in data or hold is not None)
    except (TypeError, ValueError, IndexError, KeyError, AttributeError):
        ok, main, hold = False, None, None
    if not ok or main is None:
        raise ModelLoadError(f"{p}: novelty statistics malformed (expected {FEATURE_DIM} features of "
                             f"{NOVELTY_LAYER}, finite, positive scale and reference)")
    if sha != dronet_sha256:
        raise ModelLoadError(f"{p}: fitted to another DroNet (sha256 {sha[:12]}… vs {dronet_sha256[:12]}…)")
    hold_model = None if hold is None else NoveltyModel(*hold, sha, int(meta.get("hold_fit_frames", 0)), shrinkage)
    return NoveltyModel(*main, sha, fit_frames, shrinkage, hold_model)
