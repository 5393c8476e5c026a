"""The UDS switcher (paper §III-B): an MLP from the 17 features to the 5 strategies' class probabilities,
and the threshold baseline on σ²_sum.

Architecture: standardise the features with the training set's mean/std (saved with the model) →
Linear 17→64 → ReLU → Linear 64→64 → ReLU → Linear 64→5; cross-entropy loss. At run time the forward pass
is plain numpy (~10 µs) and the strategy is the argmax, as in the paper.

`ThresholdSelector`: σ²_sum ≤ t₁ → the agile strategy, ≤ t₂ → the middle one, else the careful one
(`uds train switcher` tunes t₁ < t₂ and the three strategies on the validation split only).

A weights file is untrusted: `load_switcher` refuses a FIFO, a device or a file over 64 MiB, reads the
header of every array in a `.npz` before allocating it (a header may claim any shape: the array must fit
in the bytes the member holds, under a fixed size), checks that every array is finite, that the shapes
chain 17 → hidden… → 5, that the feature std is positive, that the threshold rule (when present) is two
finite thresholds 0 ≤ t₁ ≤ t₂ and three known strategies, and runs a self-test (the class probabilities of
two fixed feature vectors are finite and sum to 1). Any failure is one ModelLoadError naming the file.
The checkpoint it returns holds either no "threshold" or a well-formed one ({"thresholds": [t₁, t₂],
"strategies": [three names]}, floats and strings), so a caller may index it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.features import N_FEATURES
from app.core.files import excerpt
from app.core.planners import SWITCHER_CLASSES, Strategy
from models.runtime.npz import meta_member, read_npz
from models.runtime.perception import PerceptionEstimate
from models.runtime.version import CHECKPOINT_FORMAT, MODEL_VERSION, ModelLoadError, check_weights_file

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


SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "weights"  # models/weights, whatever the cwd


def default_switcher_path(weights_dir: str | Path | None = None) -> Path:
    """`switcher.npz` in weights_dir (default: the shipped weights; `switcher.pt` holds the same weights)."""
    return Path(SHIPPED_WEIGHTS if weights_dir is None else weights_dir) / "switcher.npz"


def export_switcher_npz(pt_path: str | Path, npz_path: str | Path) -> Path:
    """The same weights and metadata as plain numpy arrays + JSON: the flight computer loads these without
    torch (the onnxruntime perception path imports no torch either)."""
    from models.runtime.version import file_sha256

    w, ckpt = load_switcher(pt_path)
    meta = {k: v for k, v in ckpt.items() if k not in ("state_dict", "config")}
    meta["source_sha256"] = file_sha256(pt_path)
    arrays: dict[str, NDArray[Any]] = {"feature_mean": w.mean, "feature_std": w.std,
              "meta_json": meta_member(meta)}
    for k, (wk, bk) in enumerate(w.layers):
        arrays[f"w{k}"], arrays[f"b{k}"] = wk.astype(np.float32), bk.astype(np.float32)  # trained in float32: exact
    out = Path(npz_path)
    with out.open("wb") as fh:  # a file handle: np.savez would append ".npz" to another suffix
        np.savez(fh, **arrays)  # type: ignore[arg-type]  # numpy's type hints read every keyword as allow_pickle
    return out


def _load_npz(path: Path) -> tuple[SwitcherWeights, dict[str, Any]]:
    arrays, meta = read_npz(path, "switcher .npz")
    try:
        if meta is None:
            raise KeyError("meta_json")
        n = sum(1 for k in arrays if k.startswith("w"))
        layers = tuple((arrays[f"w{k}"].astype(np.float64), arrays[f"b{k}"].astype(np.float64)) for k in range(n))
        w = SwitcherWeights(arrays["feature_mean"].astype(np.float64), arrays["feature_std"].astype(np.float64),
                            layers)
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelLoadError(f"{path}: corrupt or not a switcher .npz ({type(exc).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT or meta.get("arch") != ARCH_SWITCHER:
        raise ModelLoadError(f"{path}: not a UDS switcher file")
    if meta.get("version") != MODEL_VERSION:
        raise ModelLoadError(f"{path}: model version {excerpt(meta.get('version'))}, expected {MODEL_VERSION}")
    check_switcher(path, w, meta)
    return w, _with_threshold_rule(path, meta)


def _check_shapes(path: str | Path, w: SwitcherWeights) -> None:
    layers = w.layers
    if not layers:
        raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} (no layers)")
    for name, arr in (("feature_mean", w.mean), ("feature_std", w.std)):
        if arr.shape != (N_FEATURES,):
            raise ModelLoadError(f"{path}: {name} has shape {arr.shape}, expected ({N_FEATURES},)")
    width = N_FEATURES
    for k, (wk, bk) in enumerate(layers):
        if wk.ndim != 2 or bk.ndim != 1 or wk.shape[1] != width or bk.shape[0] != wk.shape[0] or wk.shape[0] < 1:
            raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} (layer {k}: weight {wk.shape}, "
                                 f"bias {bk.shape} after {width} inputs)")
        width = wk.shape[0]
    if width != len(SWITCHER_CLASSES):
        raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} ({width} outputs, "
                             f"expected {len(SWITCHER_CLASSES)})")


def _threshold_rule(path: str | Path, rule: Any) -> dict[str, Any]:
    """The threshold rule saved beside the weights, whole and usable: two finite thresholds 0 <= t1 <= t2 (the
    tuning may pick t1 = t2) and three known strategies; the rule with floats and strings, ModelLoadError
    otherwise. The keys that are there are checked first, so the message names the first bad one."""
    if not isinstance(rule, dict):
        raise ModelLoadError(f"{path}: threshold rule is not an object")
    out = dict(rule)
    if "thresholds" in rule:
        ts = rule["thresholds"]
        if not isinstance(ts, (list, tuple)) or len(ts) != 2 or \
                any(isinstance(t, bool) or not isinstance(t, (int, float)) for t in ts):
            raise ModelLoadError(f"{path}: threshold.thresholds must be two numbers [t1, t2]")
        try:
            t1, t2 = float(ts[0]), float(ts[1])
        except OverflowError:  # an integer too large for a float
            raise ModelLoadError(f"{path}: threshold.thresholds must be finite numbers") from None
        if not (math.isfinite(t1) and math.isfinite(t2) and 0.0 <= t1 <= t2):
            raise ModelLoadError(f"{path}: threshold.thresholds must be finite with 0 <= t1 <= t2, "
                                 f"got {excerpt(t1)}, {excerpt(t2)}")
        out["thresholds"] = [t1, t2]
    if "strategies" in rule:
        names = {s.value for s in SWITCHER_CLASSES}
        strategies = rule["strategies"]
        if not isinstance(strategies, (list, tuple)) or len(strategies) != 3 or \
                not all(isinstance(n, str) and n in names for n in strategies):
            raise ModelLoadError(f"{path}: threshold.strategies must be three of {', '.join(sorted(names))}")
        out["strategies"] = [str(n) for n in strategies]
    for key in ("thresholds", "strategies"):
        if key not in rule:
            raise ModelLoadError(f"{path}: threshold rule without {key} (it needs thresholds [t1, t2] and "
                                 "three strategies)")
    return out


def _with_threshold_rule(path: str | Path, ckpt: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint with its threshold rule (if any) in the checked form `_threshold_rule` returns."""
    if "threshold" not in ckpt:
        return ckpt
    return {**ckpt, "threshold": _threshold_rule(path, ckpt["threshold"])}


# Fixed self-test inputs: the training mean and a point three standard deviations away on every feature.
_SELF_TEST_OFFSETS = (0.0, 3.0)


def check_switcher(path: str | Path, w: SwitcherWeights, meta: dict[str, Any]) -> None:
    """Shapes, finite values and a self-test of loaded switcher weights; ModelLoadError naming path."""
    _check_shapes(path, w)
    arrays = [("feature_mean", w.mean), ("feature_std", w.std)]
    arrays += [(f"layer {k} {kind}", a) for k, (wk, bk) in enumerate(w.layers) for kind, a in (("weight", wk),
                                                                                              ("bias", bk))]
    for name, arr in arrays:
        if not np.all(np.isfinite(arr)):
            raise ModelLoadError(f"{path}: {name} holds non-finite values (NaN or inf)")
    if not np.all(w.std > 0.0):
        raise ModelLoadError(f"{path}: feature_std must be positive")
    if "threshold" in meta:
        _threshold_rule(path, meta["threshold"])
    feats = np.stack([w.mean + k * w.std for k in _SELF_TEST_OFFSETS])
    with np.errstate(all="ignore"):
        logits = w.logits(feats)
        probs = w.probs(feats) if np.all(np.isfinite(logits)) else logits
    if (probs.shape != (len(_SELF_TEST_OFFSETS), len(SWITCHER_CLASSES)) or not np.all(np.isfinite(probs))
            or not np.allclose(probs.sum(axis=-1), 1.0, atol=1e-6)):
        raise ModelLoadError(f"{path}: self-test failed (class probabilities of a fixed input are not finite "
                             "or do not sum to 1)")


def load_switcher(path: str | Path) -> tuple[SwitcherWeights, dict[str, Any]]:
    """`switcher.pt` (torch checkpoint) or `switcher.npz` (the same, torch-free); ModelLoadError otherwise."""
    p = Path(path)
    check_weights_file(p)  # missing, a directory, a FIFO or a device, over 64 MiB: one line
    if p.suffix == ".npz":
        return _load_npz(p)
    from models.nets.dronet import read_checkpoint

    ckpt = read_checkpoint(path, ARCH_SWITCHER)
    try:
        sd = ckpt["state_dict"]
        names = sorted({k.rsplit(".", 1)[0] for k in sd}, key=lambda n: int(n))
        layers = tuple((sd[f"{n}.weight"].double().numpy(), sd[f"{n}.bias"].double().numpy()) for n in names)
        w = SwitcherWeights(np.asarray(ckpt["feature_mean"], np.float64), np.asarray(ckpt["feature_std"], np.float64),
                            layers)
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
        raise ModelLoadError(f"{path}: weights do not match {ARCH_SWITCHER} ({str(exc).splitlines()[0]})") \
            from None
    check_switcher(path, w, ckpt)
    return w, _with_threshold_rule(path, ckpt)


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
