"""`uds train novelty`: fit the novelty statistics (`models.runtime.novelty`) to a DroNet, and measure them.

The fit set is the clean frames (no disturbance) of DATA/dronet_train, at most `max_frames`, evenly spaced
(deterministic). The figures are measured on each other split present (val, test), over every frame:

- `auroc_disturbed`: how well ν ranks disturbed frames above clean ones (0.5 = chance);
- `flagged_clean` / `flagged_disturbed`: the share with ν > 1 (the variances are raised);
- `flagged_r_err_over_1m`: the share of gate-seen frames whose r error exceeds 1 m that have ν > 1;
- `var_ratio_r_err_over_1m`: on those frames, the mean of max(1, ν) — the factor the variances grow by;
- `auroc_disturbed_by_stage`, `flagged_r_err_over_1m_by_stage`: the same statistics fitted to the channel
  means of each of DroNet's stages, to compare (the flight uses the first stage's).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.results import Result
from models.runtime.novelty import FEATURE_DIM, NOVELTY_FILE, fit_novelty
from models.runtime.version import file_sha256

BATCH = 200


@dataclass(frozen=True)
class NoveltyFitResult(Result):
    weights: str
    dronet_sha256: str
    fit_frames: int
    d2_ref: float
    wall_s: float
    splits: dict[str, dict[str, Any]]  # the figures above, per split


STAGES = ("first stage (conv + pool)", "block 1", "block 2", "block 3", "penultimate (BN-ReLU)")


def _features(dronet: Any, images: Any, norm: Any) -> tuple[list[NDArray[np.float64]], NDArray[np.float64]]:
    """(the channel means of each of DroNet's STAGES, each (N, channels); poses (N, 4) in physical units).
    Stage 0 is what the flight measures (`DroNet.forward_features`)."""
    import torch

    stages: list[list[NDArray[np.float32]]] = [[] for _ in STAGES]
    poses = []
    for i in range(0, len(images), BATCH):
        x = torch.from_numpy(np.array(images[i:i + BATCH])).permute(0, 3, 1, 2).float()
        with torch.inference_mode():
            out, first = dronet.forward_features(x)
            h = dronet.pool(dronet.conv0(x * (2.0 / 255.0) - 1.0))
            means = [first]
            for block in dronet.blocks:
                h = block(h)
                means.append(h.mean((2, 3)))
            means.append(torch.relu(dronet.bn(h)).mean((2, 3)))
        for k, m in enumerate(means):
            stages[k].append(m.numpy())
        poses.append(norm.denormalise(out[:, :4]).numpy())
    return ([np.concatenate(s).astype(np.float64) for s in stages], np.concatenate(poses).astype(np.float64))


def auroc(positive: NDArray[np.bool_], score: NDArray[np.float64]) -> float | None:
    """P(score of a positive > score of a negative), ties counted half (Mann–Whitney U / n₁n₀)."""
    n1 = int(positive.sum())
    n0 = len(positive) - n1
    if n1 == 0 or n0 == 0:
        return None
    order = np.argsort(score, kind="stable")
    ranks = np.empty(len(score))
    s = score[order]
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, 4)


def _share(mask: NDArray[np.bool_]) -> float | None:
    return None if mask.size == 0 else round(float(mask.mean()), 4)


def fit_and_measure(data_dir: str | Path, dronet_pt: str | Path, out_dir: str | Path, max_frames: int = 20_000,
                    threads: int = 2) -> NoveltyFitResult:
    import torch

    from models.nets.dronet import load_dronet
    from models.training.dataset import load_frames

    t0 = time.perf_counter()
    torch.set_num_threads(threads)
    dronet, norm, _ = load_dronet(dronet_pt)
    sha = file_sha256(dronet_pt)
    train = load_frames(Path(data_dir) / "dronet_train")
    clean = np.flatnonzero(np.all(np.asarray(train.labels["levels"]) == 0, axis=1))
    if len(clean) > max_frames:
        clean = clean[np.linspace(0, len(clean) - 1, max_frames).round().astype(np.int64)]
    if len(clean) <= FEATURE_DIM:
        raise ValueError(f"{data_dir}/dronet_train: {len(clean)} clean frames; the novelty fit needs more than "
                         f"{FEATURE_DIM}")
    train_stages, _ = _features(dronet, train.images[np.sort(clean)], norm)
    model = fit_novelty(train_stages[0], sha)
    others = [fit_novelty(f, sha) for f in train_stages]  # every stage, to compare (stage 0 is `model`)
    path = model.save(Path(out_dir) / NOVELTY_FILE)
    splits: dict[str, dict[str, Any]] = {}
    for split in ("val", "test"):
        folder = Path(data_dir) / f"dronet_{split}"
        if not (folder / "meta.json").exists():
            continue
        fs = load_frames(folder)
        stages, pose = _features(dronet, fs.images, norm)
        nu = model.d2_batch(stages[0]) / model.d2_ref
        disturbed = np.any(np.asarray(fs.labels["levels"]) != 0, axis=1)
        seen = np.asarray(fs.labels["vis"]) <= 1
        big = seen & (np.abs(pose[:, 0] - np.asarray(fs.labels["pose"])[:, 0]) > 1.0)
        a = auroc(disturbed, nu)

        splits[split] = {
            "frames": len(nu), "disturbed": int(disturbed.sum()),
            "auroc_disturbed": None if a is None else round(a, 4),
            "flagged_clean": _share(nu[~disturbed] > 1.0), "flagged_disturbed": _share(nu[disturbed] > 1.0),
            "r_err_over_1m": int(big.sum()), "flagged_r_err_over_1m": _share(nu[big] > 1.0),
            "var_ratio_r_err_over_1m": None if not big.any() else round(float(np.maximum(1.0, nu[big]).mean()), 3),
            "nu_median_clean": round(float(np.median(nu[~disturbed])), 4) if (~disturbed).any() else None,
            "auroc_disturbed_by_stage": {name: _round(auroc(disturbed, m.d2_batch(f)))
                                         for name, m, f in zip(STAGES, others, stages, strict=True)},
            "flagged_r_err_over_1m_by_stage": {
                name: _share(m.d2_batch(f)[big] > m.d2_ref) for name, m, f in zip(STAGES, others, stages, strict=True)},
        }
    return NoveltyFitResult(str(path), sha, model.fit_frames, round(model.d2_ref, 4),
                            round(time.perf_counter() - t0, 1), splits)
