"""The UDS switcher (paper §III-B): an MLP from the 17 features to the 5 strategies' class probabilities,
and the threshold baseline on σ²_sum.

Architecture: standardise the features with the training set's mean/std (saved with the model) →
Linear 17→64 → ReLU → Linear 64→64 → ReLU → Linear 64→5; cross-entropy loss. At run time the forward pass
is plain numpy (~10 µs, DESIGN §9) and the strategy is the argmax, as in the paper.

`ThresholdSelector`: σ²_sum ≤ t₁ → the agile strategy, ≤ t₂ → the middle one, else the careful one
(`uds train switcher` tunes t₁ < t₂ and the three strategies on the validation split only).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.features import N_FEATURES
from app.planners import SWITCHER_CLASSES, Strategy
from models.perception import PerceptionEstimate
from models.version import CHECKPOINT_FORMAT, MODEL_VERSION, ModelLoadError

ARCH_SWITCHER = "switcher-mlp"
HIDDEN = (64, 64)


def build_mlp(hidden: tuple[int, ...] = HIDDEN) -> Any:
    from torch import nn

    layers: list[Any] = []
    width = N_FEATURES
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, len(SWITCHER_CLASSES)))
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class SwitcherWeights:
    mean: NDArray[np.float64]
    std: NDArray[np.float64]
    layers: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]  # (W (out, in), b) per Linear

    def logits(self, feats: NDArray[np.float64]) -> NDArray[np.float64]:
        x = (np.asarray(feats, np.float64) - self.mean) / self.std
        for k, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if k < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return x

    def probs(self, feats: NDArray[np.float64]) -> NDArray[np.float64]:
        z = self.logits(feats)
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)


def default_switcher_path() -> Path:
    """The shipped switcher, torch-free copy (`switcher.pt` holds the same weights)."""
    return Path(__file__).parent / "weights" / "switcher.npz"


def export_switcher_npz(pt_path: str | Path, npz_path: str | Path) -> Path:
    """The same weights and metadata as plain numpy arrays + JSON: the flight computer loads these without
    torch (the onnxruntime perception path imports no torch either)."""
    from models.covnet_data import file_sha256

    w, ckpt = load_switcher(pt_path)
    meta = {k: v for k, v in ckpt.items() if k not in ("state_dict", "config")}
    meta["source_sha256"] = file_sha256(pt_path)
    arrays = {"feature_mean": w.mean, "feature_std": w.std,
              "meta_json": np.frombuffer(json.dumps(meta, default=str).encode(), np.uint8)}
    for k, (wk, bk) in enumerate(w.layers):
        arrays[f"w{k}"], arrays[f"b{k}"] = wk.astype(np.float32), bk.astype(np.float32)  # trained in float32: exact
    out = Path(npz_path)
    with out.open("wb") as fh:  # a file handle: np.savez would append ".npz" to another suffix
        np.savez(fh, **arrays)
    return out


def _load_npz(path: Path) -> tuple[SwitcherWeights, dict[str, Any]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta_json"]).decode())
            n = sum(1 for k in z.files if k.startswith("w"))
            layers = tuple((z[f"w{k}"].astype(np.float64), z[f"b{k}"].astype(np.float64)) for k in range(n))
            w = SwitcherWeights(z["feature_mean"].astype(np.float64), z["feature_std"].astype(np.float64), layers)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelLoadError(f"{path}: corrupt or not a switcher .npz ({type(exc).__name__})") from None
    if meta.get("format") != CHECKPOINT_FORMAT or meta.get("arch") != ARCH_SWITCHER:
        raise ModelLoadError(f"{path}: not a UDS switcher file")
    if meta.get("version") != MODEL_VERSION:
        raise ModelLoadError(f"{path}: model version {meta.get('version')!r}, expected {MODEL_VERSION}")
    _check_shapes(path, layers)
    return w, meta


def _check_shapes(path: str | Path, layers: tuple[tuple[NDArray[np.float64], NDArray[np.float64]], ...]) -> None:
    if not layers or layers[0][0].shape[1] != N_FEATURES or layers[-1][0].shape[0] != len(SWITCHER_CLASSES):
        raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} (layer shapes)")


def load_switcher(path: str | Path) -> tuple[SwitcherWeights, dict[str, Any]]:
    """`switcher.pt` (torch checkpoint) or `switcher.npz` (the same, torch-free); ModelLoadError otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ModelLoadError(f"{p}: no such weights file")
    if p.suffix == ".npz":
        return _load_npz(p)
    from models.dronet import read_checkpoint

    ckpt = read_checkpoint(path, ARCH_SWITCHER)
    try:
        sd = ckpt["state_dict"]
        names = sorted({k.rsplit(".", 1)[0] for k in sd}, key=lambda n: int(n))
        layers = tuple((sd[f"{n}.weight"].double().numpy(), sd[f"{n}.bias"].double().numpy()) for n in names)
        w = SwitcherWeights(np.asarray(ckpt["feature_mean"], np.float64), np.asarray(ckpt["feature_std"], np.float64),
                            layers)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} ({exc})") from None
    _check_shapes(path, layers)
    return w, ckpt


@dataclass(frozen=True)
class SwitcherSelector:
    weights: SwitcherWeights
    name: str = "uds"

    def select(self, feats: NDArray[np.float64], est: PerceptionEstimate | None) -> tuple[Strategy, Any]:
        p = self.weights.probs(feats)
        return SWITCHER_CLASSES[int(np.argmax(p))], p


@dataclass(frozen=True)
class ThresholdSelector:
    thresholds: tuple[float, float]  # on σ²_sum (feature 16), t₁ < t₂
    strategies: tuple[Strategy, Strategy, Strategy]
    name: str = "threshold"

    def select(self, feats: NDArray[np.float64], est: PerceptionEstimate | None) -> tuple[Strategy, Any]:
        v = float(feats[16])
        k = 0 if v <= self.thresholds[0] else 1 if v <= self.thresholds[1] else 2
        return self.strategies[k], None
