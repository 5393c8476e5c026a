"""`uds train switcher` and `uds eval switcher`: the MLP on `uds data planner`'s samples, split by flight.

Split: the flights (seeds) are shuffled with the training seed and cut 80 / 10 / 10 into train / val / test,
so no test sample shares a flight with a training sample. Training: AdamW lr 1e-3, weight decay 1e-4,
batch 256, the checkpoint with the lowest validation loss is kept. Objective `ce` (the paper): cross-entropy
on the cheapest class. Objective `cost` (beyond the paper): the expected realised cost under the predicted
class distribution, so that a strategy that is cheapest in most snapshots but crashes in a few is charged
for the crashes. The threshold baseline is
tuned on the validation split only: the σ²_sum cut points (validation quantiles) and the three strategies
minimising the mean realised cost. Evaluation reports the paper's Table (size, accuracy, loss per split), the
majority-class baseline (the training split's most common label), the mean realised cost per method on test
(each fixed strategy, threshold, the switcher, and the hindsight oracle), and a confusion-matrix PNG.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.planners import SWITCHER_CLASSES
from models.runtime.switcher import ARCH_SWITCHER, HIDDEN, build_mlp, load_switcher
from models.training.dataset import DataError
from models.training.results import SplitScore, SwitcherEval, TrainResult

SPLIT_SHARE = (0.8, 0.1, 0.1)


@dataclass(frozen=True)
class SwitcherTrainConfig:
    epochs: int = 60
    seed: int = 0
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    max_steps: int | None = None
    objective: str = "ce"  # "ce": cross-entropy on the argmin label (paper); "cost": expected realised cost;
    # "regress": the 5 outputs regress −cost (squared error), so the argmax is the class with the lowest expected
    # cost; "regress-l1": the same with a smooth L1 loss (the median cost: rare crashes barely count)
    label_cost: str = "paper"  # "paper": L + the crash penalty; "time": time to the gate + a crash penalty in s
    crash_penalty_s: float = 30.0  # label_cost "time": seconds a crash or miss costs
    classes: tuple[str, ...] | None = None  # the classes it may choose (None: all 5); the others never fly

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"switcher objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if self.label_cost not in LABEL_COSTS:
            raise ValueError(f"label cost must be one of {', '.join(LABEL_COSTS)}, got {self.label_cost!r}")
        if not (math.isfinite(self.crash_penalty_s) and self.crash_penalty_s >= 0.0):
            raise ValueError("crash penalty must be a finite number ≥ 0")
        names = [c.value for c in SWITCHER_CLASSES]
        if self.classes is not None and (not self.classes or any(c not in names for c in self.classes)):
            raise ValueError(f"switcher classes must be some of {', '.join(names)}, got {self.classes!r}")


OBJECTIVES = ("ce", "cost", "regress", "regress-l1")
LABEL_COSTS = ("paper", "time")
TTG_SPEED_M_S = 3.0  # label cost "time": the distance left at the horizon is flown at this speed


def label_costs(data: dict[str, NDArray[Any]], label_cost: str, crash_penalty_s: float) -> NDArray[np.float64]:
    """Per-sample, per-class cost under a label recipe.

    paper: the rollouts' own L·T (+ 1000 on a crash), as recorded.
    time:  T_arrival + d_left / 3 m/s + P·crash_share — the time to reach the gate, so that hovering short of
           it costs the time it still needs (never free), and a crash costs P seconds.
    """
    if label_cost == "paper":
        return np.asarray(data["costs"], np.float64)
    if not {"arrival_s", "dist_m", "crash_frac"} <= set(data):
        raise DataError("label cost 'time' needs arrival_s, dist_m and crash_frac (data made before they were "
                        "recorded has only the paper's cost)")
    return (data["arrival_s"] + data["dist_m"] / TTG_SPEED_M_S + crash_penalty_s * data["crash_frac"]).astype(
        np.float64)


def load_samples(data_dir: str | Path) -> dict[str, NDArray[Any]]:
    """One `uds data planner` folder, or several joined by commas (runs over disjoint seed ranges)."""
    dirs = [d for d in str(data_dir).split(",") if d]
    if len(dirs) > 1:
        sets = [load_samples(d) for d in dirs]
        keys = set.intersection(*(set(x) for x in sets))
        out = {k: np.concatenate([x[k] for x in sets]) for k in keys}
        if len(np.unique(out["seed"])) != sum(len(np.unique(x["seed"])) for x in sets):
            raise DataError(f"{data_dir}: the folders share flight seeds")
        return out
    p = Path(data_dir) / "samples.npz"
    if not p.is_file():
        raise DataError(f"{p}: missing; make it with `uds data planner`")
    try:
        with np.load(p) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{p}: unreadable ({exc})") from None
    if not {"seed", "features", "costs", "labels"} <= set(data) or len(data["labels"]) == 0:
        raise DataError(f"{p}: not a planner sample set (or empty)")
    return data


def split_by_flight(seeds: NDArray[np.int32], seed: int) -> dict[str, NDArray[np.bool_]]:
    flights = np.unique(seeds)
    order = np.random.default_rng(seed).permutation(flights)
    n_train = max(1, int(round(SPLIT_SHARE[0] * len(order))))
    n_val = max(1, int(round(SPLIT_SHARE[1] * len(order)))) if len(order) > 2 else 0
    parts = {"train": order[:n_train], "val": order[n_train:n_train + n_val], "test": order[n_train + n_val:]}
    return {k: np.isin(seeds, v) for k, v in parts.items()}


COST_SCALE = 100.0  # realised costs are ~1–30, a crash adds 1000: scaled for the optimiser only
TIME_SCALE = 10.0  # label cost "time": ~1–5 s, a crash adds tens of seconds


REGRESSION_OBJECTIVES = ("regress", "regress-l1")  # each class's cost regressed: they can join partial labels
MASKED_LOGIT = -1.0e4  # a class left out by `classes`: its output bias gets this, so it never wins the argmax


def _loss(logits: Any, labels: Any, costs_scaled: Any, objective: str, allowed: Any = None,
          labelled: Any = None) -> Any:
    """ce: cross-entropy on the cheapest class (paper); cost: E_p[cost] = Σ_k softmax(z)_k c_k, which weighs
    a class by what choosing it costs (a rare crash counts 1000×, an argmin label counts it once).

    `labelled` (regression only): a per-sample, per-class mask, for data joined from runs labelled with
    different `--classes`; each output learns from the samples that have its cost, and no others."""
    import torch

    if labelled is not None and objective in REGRESSION_OBJECTIVES:
        if objective == "regress":
            err = (logits + costs_scaled) ** 2
        else:
            err = torch.nn.functional.smooth_l1_loss(logits, -costs_scaled, beta=0.1, reduction="none")
        w = labelled.to(err.dtype)
        return (err * w).sum() / w.sum().clamp(min=1.0)
    if allowed is not None and objective in REGRESSION_OBJECTIVES:
        logits, costs_scaled = logits[:, allowed], costs_scaled[:, allowed]
    elif allowed is not None:
        logits = logits.masked_fill(~allowed, MASKED_LOGIT)
    if objective == "ce":
        return torch.nn.functional.cross_entropy(logits, labels)
    if objective == "regress":  # E[−cost | features]: squared error, so the single-draw costs average to the risk
        return torch.nn.functional.mse_loss(logits, -costs_scaled)
    if objective == "regress-l1":  # the same with a robust loss: it fits the median, which ignores rare crashes
        return torch.nn.functional.smooth_l1_loss(logits, -costs_scaled, beta=0.1)
    return (torch.softmax(logits, dim=1) * costs_scaled).sum(dim=1).mean()


def _ce(probs: NDArray[np.float64], labels: NDArray[np.int64]) -> float:
    if not len(labels):
        return math.nan
    return float(-np.mean(np.log(np.clip(probs[np.arange(len(labels)), labels], 1e-12, 1.0))))


def tune_threshold(feats: NDArray[np.float64], costs: NDArray[np.float64]) -> dict[str, Any]:
    """The (t₁, t₂, three strategies) with the lowest mean realised cost on these (validation) samples."""
    v = feats[:, 16]
    qs = np.unique(np.quantile(v, np.linspace(0.0, 1.0, 21))) if len(v) else np.zeros(1)
    best: tuple[float, Any] = (math.inf, None)
    for t1, t2 in itertools.combinations_with_replacement(qs, 2):
        band = np.where(v <= t1, 0, np.where(v <= t2, 1, 2))
        for trip in itertools.product(range(len(SWITCHER_CLASSES)), repeat=3):
            c = float(costs[np.arange(len(v)), np.asarray(trip)[band]].mean())
            if c < best[0]:
                best = (c, (float(t1), float(t2), trip))
    t1, t2, trip = best[1]
    return {"thresholds": [t1, t2], "strategies": [SWITCHER_CLASSES[k].value for k in trip],
            "val_mean_cost": round(best[0], 4)}


def train_switcher(data_dir: Path, out_dir: Path, cfg: SwitcherTrainConfig = SwitcherTrainConfig(),
                   progress: bool = True) -> TrainResult:
    import torch

    from models.nets.dronet import count_params, save_checkpoint

    torch.manual_seed(cfg.seed)
    data = load_samples(data_dir)
    masks = split_by_flight(data["seed"], cfg.seed)
    x = data["features"].astype(np.float64)
    costs = label_costs(data, cfg.label_cost, cfg.crash_penalty_s)
    scale = COST_SCALE if cfg.label_cost == "paper" else TIME_SCALE
    names = [c.value for c in SWITCHER_CLASSES]
    allowed_np = np.array([cfg.classes is None or n in cfg.classes for n in names])
    has = ~np.isnan(costs) & allowed_np  # the (sample, class) costs there are
    regress = cfg.objective in REGRESSION_OBJECTIVES
    unlabelled = [n for k, n in enumerate(names) if allowed_np[k] and not (has[:, k].any() if regress
                                                                           else has[:, k].all())]
    if unlabelled:
        raise DataError(f"{data_dir}: no labels for {', '.join(unlabelled)} (the data was made with --classes); "
                        f"train with --classes restricted to the labelled ones"
                        + ("" if regress else ", or with a regression objective, which can join runs "
                           "labelled with different classes"))
    partial = not has[:, allowed_np].all()  # some samples lack some classes: masked regression
    full = has[:, allowed_np].all(axis=1)  # the samples with every allowed class, for the scores below
    y = np.argmin(np.where(has, costs, np.inf), axis=1).astype(np.int64)
    mean = x[masks["train"]].mean(axis=0)
    std = np.maximum(x[masks["train"]].std(axis=0), 1e-6)
    xn = torch.from_numpy(((x - mean) / std).astype(np.float32))
    yt = torch.from_numpy(y)
    ct = torch.from_numpy((np.where(has, costs, 0.0) / scale).astype(np.float32))  # masked: weight 0
    allowed = None if cfg.classes is None else torch.from_numpy(allowed_np)
    lab = torch.from_numpy(has) if partial else None
    model = build_mlp()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    tr_idx = np.flatnonzero(masks["train"])
    va_idx = np.flatnonzero(masks["val"]) if masks["val"].any() else tr_idx
    if partial and full[va_idx].any():  # scored where every class it may pick has a cost
        va_idx = va_idx[full[va_idx]]
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / "switcher_log.jsonl"
    log.unlink(missing_ok=True)
    best, step, t0 = math.inf, 0, time.perf_counter()
    threshold = tune_threshold(x[va_idx], np.where(has, costs, np.inf))
    epochs_done, last_val = 0, None
    for epoch in range(cfg.epochs):
        model.train()
        perm = np.random.default_rng([cfg.seed, epoch]).permutation(tr_idx)
        for b in range(0, len(perm), cfg.batch_size):
            if cfg.max_steps is not None and step >= cfg.max_steps:
                break
            idx = torch.from_numpy(perm[b:b + cfg.batch_size])
            loss = _loss(model(xn[idx]), yt[idx], ct[idx], cfg.objective, allowed,
                         None if lab is None else lab[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
        model.eval()
        with torch.no_grad():
            logits = model(xn[va_idx])
            vl = float(_loss(logits, yt[va_idx], ct[va_idx], cfg.objective, allowed,
                             None if lab is None else lab[va_idx]))
            if allowed is not None:
                logits = logits.masked_fill(~allowed, MASKED_LOGIT)
            va = float((logits.argmax(1) == yt[va_idx]).float().mean())
            vcost = float(costs[va_idx, logits.argmax(1).numpy()].mean())
        with log.open("a") as fh:
            fh.write(json.dumps({"epoch": epoch + 1, "step": step, "val_loss": vl, "val_accuracy": va,
                                 "val_mean_cost": vcost}) + "\n")
        epochs_done, last_val = epoch + 1, {"loss": vl, "accuracy": va, "mean_cost": vcost}
        if vl < best:
            best = vl
            save_checkpoint(out_dir / "switcher.pt", ARCH_SWITCHER, _Arch(), _masked_state(model, allowed_np),
                            {"feature_mean": mean.tolist(), "feature_std": std.tolist(), "threshold": threshold,
                             "objective": cfg.objective, "label_cost": cfg.label_cost,
                             "crash_penalty_s": cfg.crash_penalty_s if cfg.label_cost == "time" else None,
                             "cost_scale": scale, "classes": list(cfg.classes) if cfg.classes else None,
                             "train_config": asdict(cfg), "epoch": epoch + 1, "params": count_params(model),
                             "split_seed": cfg.seed, "data_meta": _meta(data_dir)})
        if cfg.max_steps is not None and step >= cfg.max_steps:
            break
    from models.runtime.switcher import export_switcher_npz

    export_switcher_npz(out_dir / "switcher.pt", out_dir / "switcher.npz")  # the torch-free copy for the drone
    return TrainResult("switcher", epochs_done, step, best, round(time.perf_counter() - t0, 1),
                       str(out_dir / "switcher.pt"), last_val, threshold=threshold)


def _masked_state(model: Any, allowed: NDArray[np.bool_]) -> dict[str, Any]:
    """The weights to save; a class left out gets MASKED_LOGIT on its output bias (and zero weights)."""
    sd = {k: v.clone() for k, v in model.state_dict().items()}
    if not allowed.all():
        last = max((k.rsplit(".", 1)[0] for k in sd), key=int)
        for k in np.flatnonzero(~allowed).tolist():
            sd[f"{last}.weight"][k] = 0.0
            sd[f"{last}.bias"][k] = MASKED_LOGIT
    return sd


@dataclass(frozen=True)
class _Arch:
    hidden: tuple[int, ...] = HIDDEN


def _meta(data_dir: Path) -> list[dict[str, Any]]:
    metas = []
    for d in str(data_dir).split(","):
        p = Path(d) / "meta.json"
        if p.is_file():
            m = json.loads(p.read_text())
            m.pop("flight_seeds", None)
            metas.append(m)
    return metas


def eval_switcher(data_dir: str | Path, weights: str | Path, figure: str | Path | None = None,
                  held_out: bool = False, crash_penalty_s: float | None = None) -> SwitcherEval:
    """The paper's table on the flight split the switcher was trained with; with `held_out`, every flight of
    DATA is the test split (labels the switcher never trained on: other seeds, another behaviour).
    `crash_penalty_s`: score a `time`-label switcher with this crash penalty instead of its own, to compare
    it with switchers trained on another."""
    data = load_samples(data_dir)
    w, ckpt = load_switcher(weights)
    if held_out:
        every = np.ones(len(data["seed"]), bool)
        masks = {"train": ~every, "val": ~every, "test": every}
    else:
        masks = split_by_flight(data["seed"], int(ckpt.get("split_seed", 0)))
    x = data["features"].astype(np.float64)
    label_cost = str(ckpt.get("label_cost") or "paper")
    if crash_penalty_s is not None and label_cost != "time":
        raise ValueError(f"{weights}: a crash penalty applies to the time label only (this switcher's label cost "
                         f"is {label_cost})")
    penalty = float(ckpt.get("crash_penalty_s") or 30.0) if crash_penalty_s is None else float(crash_penalty_s)
    costs = label_costs(data, label_cost, penalty)
    chosen_from = ckpt.get("classes")
    allowed = np.array([not chosen_from or s.value in chosen_from for s in SWITCHER_CLASSES])
    # Data joined from runs labelled with different classes: scored on the samples with every class it may pick
    full = ~np.isnan(costs[:, allowed]).any(axis=1)
    masks = {k: m & full for k, m in masks.items()}
    y = np.argmin(np.where(allowed & ~np.isnan(costs), costs, np.inf), axis=1).astype(np.int64)
    probs = w.probs(x)
    pred = probs.argmax(axis=1)
    majority = int(np.bincount(y[masks["test" if held_out else "train"]], minlength=len(SWITCHER_CLASSES)).argmax())
    result: dict[str, Any] = {}
    for name, m in masks.items():
        result[name] = SplitScore(int(m.sum()), round(float(np.mean(pred[m] == y[m])), 4) if m.any() else None,
                                  round(_ce(probs[m], y[m]), 4) if m.any() else None)
    test = masks["test"]
    result["majority_class"] = SWITCHER_CLASSES[majority].value
    result["majority_baseline_accuracy"] = round(float(np.mean(y[test] == majority)), 4) if test.any() else None
    th = ckpt["threshold"]
    v = x[:, 16]
    band = np.where(v <= th["thresholds"][0], 0, np.where(v <= th["thresholds"][1], 1, 2))
    th_choice = np.array([[s.value for s in SWITCHER_CLASSES].index(n) for n in th["strategies"]])[band]
    rows = np.arange(len(y))
    labelled = [k for k in range(len(SWITCHER_CLASSES)) if not np.isnan(costs[test, k]).any()]  # all, or --classes
    best = np.argmin(np.where(np.isnan(costs), np.inf, costs), axis=1)
    mean_cost = {SWITCHER_CLASSES[k].value: float(costs[test, k].mean()) for k in labelled} if test.any() else {}
    if test.any():
        mean_cost.update({"threshold": float(costs[rows[test], th_choice[test]].mean()),
                          "uds": float(costs[rows[test], pred[test]].mean()),
                          "oracle": float(costs[rows[test], best[test]].mean())})
    result["test_mean_cost"] = {k: round(c, 3) for k, c in mean_cost.items()}
    result["label_cost"] = label_cost
    result["crash_penalty_s"] = penalty if label_cost == "time" else None
    if test.any() and "crash_frac" in data:
        # Recipe-free figures, comparable across label recipes: how often the chosen class crashed in its
        # rollout, and how long it took to reach the gate (or the horizon).
        choice = {SWITCHER_CLASSES[k].value: np.full(len(y), k) for k in labelled}
        choice.update({"threshold": th_choice, "uds": pred, "oracle": best})
        result["test_crash_rate"] = {k: round(float(data["crash_frac"][rows[test], c[test]].mean()), 4)
                                     for k, c in choice.items()}
        result["test_arrival_s"] = {k: round(float(data["arrival_s"][rows[test], c[test]].mean()), 3)
                                    for k, c in choice.items()}
    result["threshold"] = th
    if test.any():
        result["permutation_importance_test"] = permutation_importance(w, x[test], y[test], costs[test])
        result["prediction_share_by_var_sum_test"] = _share_by_var(x[test, 16], pred[test], y[test])
    conf = np.zeros((len(SWITCHER_CLASSES),) * 2, np.int64)
    np.add.at(conf, (y[test], pred[test]), 1)
    result["confusion_test"] = conf.tolist()
    result["classes"] = tuple(s.value for s in SWITCHER_CLASSES)
    if figure is not None:
        from models.training.switcher_card import confusion_png

        result["figure"] = str(confusion_png(conf, Path(figure)))
    return SwitcherEval(**result)


FEATURE_GROUPS: dict[str, tuple[int, ...]] = {"dpos": (0, 1, 2), "drot": (3, 4, 5), "velocity": (6, 7, 8),
                                              "body_rates": (9, 10, 11), "variances": (12, 13, 14, 15, 16)}


def permutation_importance(w: Any, x: NDArray[np.float64], y: NDArray[np.int64], costs: NDArray[np.float64],
                           seed: int = 0) -> dict[str, dict[str, float]]:
    """Accuracy and mean realised cost with one feature group shuffled across rows (fixed seed): how much the
    switcher's choices depend on that group — for `variances`, whether it uses the uncertainty at all."""
    rows = np.arange(len(y))
    base = w.probs(x).argmax(axis=1)
    out: dict[str, dict[str, float]] = {"none": {"accuracy": round(float(np.mean(base == y)), 4),
                                                 "mean_cost": round(float(costs[rows, base].mean()), 3)}}
    rng = np.random.default_rng(seed)
    for name, cols in FEATURE_GROUPS.items():
        xs = x.copy()
        xs[:, list(cols)] = xs[rng.permutation(len(xs))][:, list(cols)]
        pred = w.probs(xs).argmax(axis=1)
        out[name] = {"accuracy": round(float(np.mean(pred == y)), 4),
                     "mean_cost": round(float(costs[rows, pred].mean()), 3),
                     "choices_changed": round(float(np.mean(pred != base)), 4)}
    return out


def _share_by_var(var_sum: NDArray[np.float64], pred: NDArray[np.int64], y: NDArray[np.int64]) -> dict[str, Any]:
    """The switcher's and the labels' class shares in the lowest and highest σ²_sum quartile (paper Table IV's
    question: does it pick other planners when the covariance is high?)."""
    lo, hi = np.quantile(var_sum, [0.25, 0.75])
    names = [s.value for s in SWITCHER_CLASSES]
    out: dict[str, Any] = {"var_sum_q25": round(float(lo), 4), "var_sum_q75": round(float(hi), 4)}
    for band, m in (("low_quartile", var_sum <= lo), ("high_quartile", var_sum >= hi)):
        out[band] = {"switcher": {n: round(float(np.mean(pred[m] == k)), 4) for k, n in enumerate(names)},
                     "labels": {n: round(float(np.mean(y[m] == k)), 4) for k, n in enumerate(names)}}
    return out
