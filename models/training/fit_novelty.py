"""`uds train novelty`: fit the novelty statistics (`models.runtime.novelty`) to a DroNet, and measure them.

The fit set is the clean frames (no disturbance) of DATA/dronet_train, at most `max_frames`, evenly spaced
(deterministic). The figures are measured on each other split present (val, test), over every frame:

- `auroc_disturbed`: how well ν ranks disturbed frames above clean ones (0.5 = chance);
- `flagged_clean` / `flagged_disturbed`: the share with ν > 1 (the variances are raised);
- `flagged_r_err_over_1m`: the share of gate-seen frames whose r error exceeds 1 m that have ν > 1;
- `var_ratio_r_err_over_1m`: on those frames, the mean of max(1, ν) — the factor the variances grow by;
- `auroc_disturbed_by_stage`, `flagged_r_err_over_1m_by_stage`: the same statistics fitted to the channel
  means of each of DroNet's stages, to compare (the flight uses the first stage's);
- on the held-out style (`held_out`), `flag_3x_clean_mean_r_err_over_1m`: the share of frames with an r
  error over 1 m whose ν is at least 3× its mean on the clean in-distribution test frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.pipeline import PipelineConfig
from app.core.results import Result
from models.runtime.novelty import FEATURE_DIM, NOVELTY_FILE, fit_novelty
from models.runtime.version import file_sha256

UNFAMILIAR_NU = PipelineConfig().unfamiliar_nu  # the flight holds at or above this ν_all
HOLD_THRESHOLDS = (1.5, 2.0, 3.0, 4.0)  # the hold's threshold is chosen on the validation split among these

BATCH = 200


@dataclass(frozen=True)
class NoveltyFitResult(Result):
    weights: str
    dronet_sha256: str
    fit_frames: int
    d2_ref: float
    wall_s: float
    splits: dict[str, dict[str, Any]]  # the figures above, per split
    hold_fit_frames: int = 0  # the hold's statistic: every training frame, disturbed ones too
    hold_d2_ref: float = 0.0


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
            out, means = dronet.forward_stages(x, every_stage=True)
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


def _mean(values: NDArray[np.float64]) -> float | None:
    return None if values.size == 0 else round(float(values.mean()), 4)


def _share(mask: NDArray[np.bool_]) -> float | None:
    return None if mask.size == 0 else round(float(mask.mean()), 4)


def fit_and_measure(data_dir: str | Path, dronet_pt: str | Path, out_dir: str | Path, max_frames: int = 20_000,
                    threads: int = 2, held_out: str | Path | None = None) -> NoveltyFitResult:
    """Fit to DATA/dronet_train's clean frames; measure on DATA/dronet_val, DATA/dronet_test and, as
    `held_out`, HELD_OUT/dronet_test (frames of a style family never trained on)."""
    import torch

    from models.nets.dronet import load_dronet
    from models.training.dataset import load_frames
    from models.training.train_dronet import clean_mask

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
    # the hold's statistic: every training frame (disturbed ones too), evenly spaced, as many as above
    every = np.linspace(0, len(train) - 1, min(len(train), max_frames)).round().astype(np.int64)
    every = np.unique(every)
    all_stages, _ = _features(dronet, train.images[every], norm)
    model = replace(fit_novelty(train_stages[0], sha), hold=fit_novelty(all_stages[0], sha))
    # every stage, to compare (stage 0 is `model`); a stage wider than the fit set has frames is left out
    others = [fit_novelty(f, sha) if len(f) > f.shape[1] else None for f in train_stages]
    path = model.save(Path(out_dir) / NOVELTY_FILE)
    splits: dict[str, dict[str, Any]] = {}
    folders = {split: Path(data_dir) / f"dronet_{split}" for split in ("val", "test")}
    if held_out is not None:
        folders["held_out"] = Path(held_out) / "dronet_test"
    for split, folder in folders.items():
        if not (folder / "meta.json").exists():
            if split == "held_out":
                raise ValueError(f"{folder}: no frames (make them with `uds data perception --styles shapes "
                                 f"--split test --out {held_out}`)")
            continue
        fs = load_frames(folder)
        stages, pose = _features(dronet, fs.images, norm)
        nu = model.d2_batch(stages[0]) / model.d2_ref
        assert model.hold is not None
        nu_all = model.hold.d2_batch(stages[0]) / model.hold.d2_ref
        disturbed = np.any(np.asarray(fs.labels["levels"]) != 0, axis=1)
        seen = np.asarray(fs.labels["vis"]) <= 1
        err_r = np.abs(pose[:, 0] - np.asarray(fs.labels["pose"])[:, 0])
        r_true = np.asarray(fs.labels["pose"])[:, 0]
        goal = (np.asarray(fs.labels["vis"]) == 0) & (r_true >= 2.0) & (r_true <= 10.0)
        big = seen & (err_r > 1.0)
        a = auroc(disturbed, nu)
        reference = splits.get("test", {}).get("nu_mean_clean")

        splits[split] = {
            "frames": len(nu), "disturbed": int(disturbed.sum()),
            "auroc_disturbed": None if a is None else round(a, 4),
            "flagged_clean": _share(nu[~disturbed] > 1.0), "flagged_disturbed": _share(nu[disturbed] > 1.0),
            "r_err_over_1m": int(big.sum()), "flagged_r_err_over_1m": _share(nu[big] > 1.0),
            "var_ratio_r_err_over_1m": None if not big.any() else round(float(np.maximum(1.0, nu[big]).mean()), 3),
            "nu_median_clean": round(float(np.median(nu[~disturbed])), 4) if (~disturbed).any() else None,
            "nu_mean_clean": round(float(np.mean(nu[~disturbed])), 4) if (~disturbed).any() else None,
            "r_mae_seen_m": round(float(err_r[seen].mean()), 4) if seen.any() else None,
            # as DroNet's card counts it: no disturbance episode (the presets' sensor noise allowed)
            "r_mae_clean_visible_2_10m": _mean(err_r[goal & clean_mask(np.asarray(fs.labels["levels"]))]),
            # the goal for unfamiliar frames: ν ≥ 3 × its mean on clean in-distribution (test) frames
            "flag_3x_clean_mean_r_err_over_1m": None if reference is None or split != "held_out"
            else _share(nu[big] >= 3.0 * reference),
            "auroc_disturbed_by_stage": {name: None if m is None else _round(auroc(disturbed, m.d2_batch(f)))
                                         for name, m, f in zip(STAGES, others, stages, strict=True)},
            # the flight's hold rule (`app.core.pipeline`, ν_all ≥ unfamiliar_nu): how often it holds, what it
            # catches; and at other thresholds, and for ν (the clean frames' statistic) in its place
            "held_clean": _share(nu_all[~disturbed] >= UNFAMILIAR_NU),
            "held_disturbed": _share(nu_all[disturbed] >= UNFAMILIAR_NU),
            "held_r_err_over_1m": _share(nu_all[big] >= UNFAMILIAR_NU),
            "held_by_threshold": {f"{t:g}": {"clean": _share(nu_all[~disturbed] >= t),
                                             "disturbed": _share(nu_all[disturbed] >= t),
                                             "r_err_over_1m": _share(nu_all[big] >= t)} for t in HOLD_THRESHOLDS},
            "held_by_threshold_clean_statistic": {
                f"{t:g}": {"clean": _share(nu[~disturbed] >= t), "disturbed": _share(nu[disturbed] >= t),
                           "r_err_over_1m": _share(nu[big] >= t)} for t in HOLD_THRESHOLDS},
            "nu_all_mean_clean": round(float(np.mean(nu_all[~disturbed])), 4) if (~disturbed).any() else None,
            "flagged_r_err_over_1m_by_stage": {
                name: None if m is None else _share(m.d2_batch(f)[big] > m.d2_ref)
                for name, m, f in zip(STAGES, others, stages, strict=True)},
        }
    return NoveltyFitResult(str(path), sha, model.fit_frames, round(model.d2_ref, 4),
                            round(time.perf_counter() - t0, 1), splits, model.hold.fit_frames,
                            round(model.hold.d2_ref, 4))


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


BENCH_JSON = Path(__file__).resolve().parents[1] / "cards" / "bench_novelty" / "result.json"


def write_card(result: dict[str, Any], path: str | Path, command: str, bench: Path = BENCH_JSON) -> Path:
    """The model card (markdown) of a fit's result (`NoveltyFitResult.to_json()`), beside `.card.json`;
    the cost from `uds bench perception`'s result when `bench` exists."""
    import json

    sp = result["splits"]
    cost = ""
    if bench.is_file():
        b = json.loads(bench.read_text())
        f = b["fastest"]
        cost = (f"\n\n`uds bench perception --seconds 5 --out models/cards/bench_novelty`: the score alone "
                f"{b.get('novelty_us')} µs a tick; the whole tick ({f['backend']}, {f['config']}) median "
                f"{f['median_ms']} ms, p99 {f['p99_ms']} ms on a 2-vCPU x86-64 machine.")
    names = [n for n in ("val", "test", "held_out") if n in sp]
    head = {"val": "val", "test": "test", "held_out": "held-out style (test seeds)"}

    def row(label: str, key: str, fmt: Any = str) -> str:
        return f"| {label} | " + " | ".join(fmt(sp[n].get(key)) for n in names) + " |"

    stage_rows = "\n".join(
        f"| {stage} | " + " | ".join(str(sp[n]["auroc_disturbed_by_stage"][stage]) for n in names if n != "held_out")
        + " | " + " | ".join(_pct(sp[n]["flagged_r_err_over_1m_by_stage"][stage]) for n in names) + " |"
        for stage in STAGES)
    auroc_cols = [n for n in names if n != "held_out"]
    stage_head = ("| stage | " + " | ".join("AUROC " + head[n] for n in auroc_cols) + " | "
                  + " | ".join("r error > 1 m flagged, " + head[n] for n in names) + " |\n| --- |"
                  + " --- |" * (len(auroc_cols) + len(names)))
    ho = sp.get("held_out")
    held_out_text = "" if ho is None else f"""
## The held-out style

Frames of the `shapes` family (random shapes behind floating gates of any hue; never trained on), on the
test split's seeds. DroNet's r error there: {ho['r_mae_seen_m']} m mean (gate seen), against
{sp['test']['r_mae_seen_m']} m on the test frames of the training styles; {ho['r_err_over_1m']:,} frames err
by more than 1 m. Of those, {_pct(ho['flagged_r_err_over_1m'])} have ν > 1 and
{_pct(ho['flag_3x_clean_mean_r_err_over_1m'])} have ν ≥ 3× its mean on the clean test frames of the training
styles (the goal is all of them). On the held-out style's clean
frames ν > 1 on {_pct(ho['flagged_clean'])} (training styles' test frames: {_pct(sp['test']['flagged_clean'])}).
"""
    hold_rows = []
    for n in names:
        for stat, key in (("ν_all", "held_by_threshold"), ("ν", "held_by_threshold_clean_statistic")):
            by = sp[n].get(key) or {}
            for t, v in by.items():
                hold_rows.append(f"| {head[n]} | {stat} ≥ {t} | {_pct(v['clean'])} | {_pct(v['disturbed'])} "
                                 f"| {_pct(v['r_err_over_1m'])} |")
    hold_table = ("| split | rule | clean frames | disturbed frames | r error > 1 m |\n"
                  "| --- | --- | --- | --- | --- |\n" + "\n".join(hold_rows))
    md = f"""# Novelty statistics — `models/weights/novelty.npz`

How unfamiliar a frame looks to DroNet: a Mahalanobis distance on the channel means of DroNet's first
stage (conv 5×5/32 and max-pool; 32 numbers), against the clean frames of the training set. ν = d²/d²_ref,
with d²_ref the fit set's 99th percentile, so ν ≤ 1 on 99 % of clean training frames. The variances the
flight uses are CovNet's times max(1, ν). `novelty.card.json` holds every figure below.

## Reproduce

```sh
{command}
```

No randomness: the fit set is the training split's clean frames (no disturbance, no sensor noise), evenly
spaced, at most 20,000; the shrinkage λ = 0.05 was chosen on the validation split. Fitted to
{result['fit_frames']:,} frames of DroNet `{result['dronet_sha256'][:12]}…` in {result['wall_s']} s on
2 vCPU; d²_ref = {result['d2_ref']}.

## Figures (every frame of the split; a frame is disturbed when any disturbance level is non-zero)

| figure | {' | '.join(head[n] for n in names)} |
| --- | {' | '.join('---' for _ in names)} |
{row('frames', 'frames')}
{row('AUROC, disturbed against clean frames', 'auroc_disturbed')}
{row('clean frames with ν > 1', 'flagged_clean', _pct)}
{row('disturbed frames with ν > 1', 'flagged_disturbed', _pct)}
{row("DroNet's mean r error, gate seen (m)", 'r_mae_seen_m')}
{row("… no disturbance episode, gate fully visible, 2–10 m (m)", 'r_mae_clean_visible_2_10m')}
{row('gate-seen frames with r error > 1 m', 'r_err_over_1m')}
{row('… of those with ν > 1 (variances raised)', 'flagged_r_err_over_1m', _pct)}
{row('… mean factor max(1, ν) on those', 'var_ratio_r_err_over_1m')}
{row('median ν, clean frames', 'nu_median_clean')}
{row(f'clean frames the flight holds on (ν_all ≥ {UNFAMILIAR_NU:g})', 'held_clean', _pct)}
{row(f'disturbed frames it holds on (ν_all ≥ {UNFAMILIAR_NU:g})', 'held_disturbed', _pct)}
{row(f'r error > 1 m frames it holds on (ν_all ≥ {UNFAMILIAR_NU:g})', 'held_r_err_over_1m', _pct)}
{held_out_text}
## The hold on unfamiliar scenes

The flight holds (flies `safe`, the frame's pose unused) when ν_all ≥ `[planner] unfamiliar_nu`
(default {UNFAMILIAR_NU:g}). ν_all is the same distance fitted to {result.get('hold_fit_frames', 0):,} frames
spread over the whole training split, disturbed ones included (d²_all,ref = {result.get('hold_d2_ref')}), so
the disturbances DroNet and CovNet were trained on do not trigger it. The threshold is the smallest of
{', '.join(f'{t:g}' for t in HOLD_THRESHOLDS)} at which no validation frame, clean or disturbed, is held.
Share of frames held, per threshold: ν_all (the flight's), and ν (fitted to clean frames only) beside it.

{hold_table}

## Which features

The same statistics fitted to the channel means of each of DroNet's stages. The penultimate features,
the usual choice, barely separate disturbed frames; the first stage does, and the flight uses it (chosen
on the validation split).

{stage_head}
{stage_rows}

## Cost

One 32×32 product per tick, beside DroNet's pass (the features are a second part of the ONNX output).{cost}

## Limits

- Fitted to clean frames, ν also rises on the training set's own disturbances, which CovNet already
  knows: on those frames the variances are conservative (larger than the errors), not calibrated.
- ν_all, fitted with the disturbances, rarely rises on the held-out style either: the first stage's
  channel means do not tell that family from the training ones once disturbances are part of the fit. The
  hold guards against a look far outside the training world, not against the held-out family.
- A steady wrong estimate on a clean, familiar-looking frame is not flagged: ν measures the picture, not
  the answer (the hover-8 m clips of `uds bench dry-run`: r off by 3.8 m on clean frames, ν ≤ 1).
"""
    p = Path(path)
    p.write_text(md)
    return p
