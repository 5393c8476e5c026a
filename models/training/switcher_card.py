"""The switcher's model card (`switcher.md` + `switcher.card.json`) and its confusion-matrix figure, from
`uds eval switcher`'s result and the checkpoint's metadata."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.planners import SWITCHER_CLASSES
from models.runtime.switcher import ARCH_SWITCHER, HIDDEN


def confusion_png(conf: NDArray[np.int64], path: Path) -> Path:
    import cv2

    names = [s.value for s in SWITCHER_CLASSES]
    n, cell, left, top = len(names), 90, 130, 60
    img = np.full((top + n * cell + 40, left + n * cell + 20, 3), 255, np.uint8)
    row_sum = np.maximum(conf.sum(axis=1, keepdims=True), 1)
    frac = conf / row_sum
    for i in range(n):
        for j in range(n):
            shade = int(255 - 200 * frac[i, j])
            x0, y0 = left + j * cell, top + i * cell
            cv2.rectangle(img, (x0, y0), (x0 + cell - 2, y0 + cell - 2), (255, shade, shade), -1)
            cv2.putText(img, f"{conf[i, j]}", (x0 + 8, y0 + 40), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1,
                        cv2.LINE_AA)
        cv2.putText(img, names[i], (4, top + i * cell + 45), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, names[i], (left + i * cell + 2, top - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.putText(img, "rows: label (cheapest), columns: switcher's argmax; test split", (4, top + n * cell + 28),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"{path}: could not write the figure")
    return path


def write_switcher_card(result: dict[str, Any], weights: str | Path, data_dir: str | Path, out_dir: Path) -> list[Path]:
    """switcher.card.json + switcher.md from `eval_switcher`'s result and the checkpoint's metadata."""
    from models.nets.dronet import read_checkpoint
    from models.runtime.version import file_sha256

    ckpt = read_checkpoint(weights, ARCH_SWITCHER)
    metas = ckpt.get("data_meta") or []
    npz = Path(weights).with_suffix(".npz")
    card = {"model": "switcher", "file": str(weights), "sha256": file_sha256(weights),
            "npz_file": str(npz) if npz.is_file() else None, "npz_sha256": file_sha256(npz) if npz.is_file() else None,
            "arch": ARCH_SWITCHER,
            "hidden": list(HIDDEN), "params": ckpt.get("params"), "train_config": ckpt.get("train_config"),
            "kept_epoch": ckpt.get("epoch"), "data": metas, "eval": result,
            "reproduce": [_data_command(m, d) for m, d in zip(metas, str(data_dir).split(","), strict=False)]
            + [f"uds train switcher --data {data_dir} --out models/weights --seed {ckpt.get('split_seed', 0)}"
               + _train_flags(ckpt),
               f"uds eval switcher --data {data_dir} --json --figure models/cards/switcher_confusion.png "
               "--card models/weights"]}
    out_dir.mkdir(parents=True, exist_ok=True)
    pj = out_dir / "switcher.card.json"
    pj.write_text(json.dumps(card, indent=2, default=str) + "\n")
    counts: dict[str, int] = {}
    for m in metas:
        for k, v in (m.get("class_counts") or {}).items():
            counts[k] = counts.get(k, 0) + int(v)
    total = sum(counts.values())
    shares = {k: round(v / total, 4) for k, v in counts.items()} if total else None
    lines = ["# UDS switcher (MLP 17 → 64 → 64 → 5) — `models/weights/switcher.pt`", "",
             "Written by `uds eval switcher --card`; `switcher.card.json` holds every figure below. "
             "`switcher.npz` holds the same weights for the torch-free flight path (loaded by default).", "",
             "## Reproduce", "", "```sh", *card["reproduce"], "```", "",
             f"Data: {sum(m.get('samples', 0) for m in metas):,} samples from "
             f"{sum(m.get('flights', 0) for m in metas)} flights; class share {shares}.", "",
             f"Objective: `{ckpt.get('objective', 'ce')}` (`ce` = the paper's cross-entropy on the cheapest class; "
             "`cost` = expected realised cost; `regress` = each class's cost regressed, the lowest flies). "
             f"Label cost: `{ckpt.get('label_cost') or 'paper'}` (`paper` = L·T + 1000 per crash; `time` = time to "
             "the gate + the distance left at 3 m/s + "
             f"{ckpt.get('crash_penalty_s') or 30.0:g} s per crash). Kept epoch "
             f"{ckpt.get('epoch')} (lowest validation loss); {ckpt.get('params')} parameters.", "",
             *(["**Read with care**: one class holds most labels, so an accuracy close to the majority baseline "
                "means the switcher learned little beyond it; the mean realised cost is the figure that matters.", ""]
               if shares and max(shares.values()) > 0.8 else []),
             "## The paper's table (split by flight)", "",
             *(["Some of the data was labelled for fewer classes than the switcher may pick (`--classes`): the "
                "splits below count, and every figure scores, only the samples labelled for all of them.", ""]
               if sum(result[k]["size"] for k in ("train", "val", "test"))
               < sum(m.get("samples", 0) for m in metas) else []),
             "| split | size | accuracy | loss |", "| --- | --- | --- | --- |"]
    for split in ("train", "val", "test"):
        r = result[split]
        lines.append(f"| {split} | {r['size']:,} | {r['accuracy']} | {r['loss']} |")
    lines += ["", f"Majority-class baseline (`{result['majority_class']}` always) on test: "
              f"{result['majority_baseline_accuracy']}.", "",
              "Mean realised cost on test under the label recipe above (lower is better):", "",
              "| method | mean cost |", "| --- | --- |",
              *[f"| {k} | {v} |" for k, v in result["test_mean_cost"].items()], "",
              *_risk_lines(result),
              f"Threshold baseline (tuned on validation): {result['threshold']}.", "",
              *_importance_lines(result),
              "![confusion](../cards/switcher_confusion.png)"]
    pm = out_dir / "switcher.md"
    pm.write_text("\n".join(lines) + "\n")
    return [pj, pm]


def _importance_lines(result: dict[str, Any]) -> list[str]:
    imp = result.get("permutation_importance_test")
    if not imp:
        return []
    lines = ["Permutation importance on test (one feature group shuffled across samples, seed 0):", "",
             "| shuffled | accuracy | mean cost | choices changed |", "| --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['accuracy']} | {v['mean_cost']} | {v.get('choices_changed', 0.0)} |" for k, v in imp.items()]
    share = result.get("prediction_share_by_var_sum_test")
    if share:
        lines += ["", f"Class share of the switcher's choices (and of the labels) on test, lowest σ²_sum quartile "
                  f"(≤ {share['var_sum_q25']}) vs highest (≥ {share['var_sum_q75']}):", "",
                  "| class | low σ²: switcher | low σ²: labels | high σ²: switcher | high σ²: labels |",
                  "| --- | --- | --- | --- | --- |"]
        for n in share["low_quartile"]["switcher"]:
            lines.append(f"| {n} | {share['low_quartile']['switcher'][n]} | {share['low_quartile']['labels'][n]} | "
                         f"{share['high_quartile']['switcher'][n]} | {share['high_quartile']['labels'][n]} |")
    return lines + [""]


def _data_command(meta: dict[str, Any], out: str) -> str:
    c = meta["config"]
    cmd = f"uds data planner --flights {c['flights']} --seed0 {c['seed0']} --jobs 2"
    if c.get("horizon_s", 2.0) != 2.0:
        cmd += f" --horizon {c['horizon_s']:g}"
    if c.get("gates_ahead", 1) != 1:
        cmd += f" --gates-ahead {c['gates_ahead']}"
    if c.get("realizations", 1) != 1:
        cmd += f" --realizations {c['realizations']}"
    if c.get("behaviour"):
        cmd += f" --behaviour {c['behaviour']} --epsilon {c['epsilon']:g}"
    if c.get("classes"):
        cmd += f" --classes {','.join(c['classes'])}"
    return cmd + f" --out {out}"


def _train_flags(ckpt: dict[str, Any]) -> str:
    flags = ""
    if ckpt.get("objective", "ce") != "ce":
        flags += f" --objective {ckpt['objective']}"
    if (ckpt.get("label_cost") or "paper") != "paper":
        flags += f" --label-cost {ckpt['label_cost']} --crash-penalty {ckpt.get('crash_penalty_s') or 30.0:g}"
    if ckpt.get("classes"):
        flags += f" --classes {','.join(ckpt['classes'])}"
    return flags


def _risk_lines(result: dict[str, Any]) -> list[str]:
    crash, arrival = result.get("test_crash_rate"), result.get("test_arrival_s")
    if not crash or not arrival:
        return []
    return ["Per decision on test, whatever the label recipe: the share of the chosen class's rollouts that "
            "crashed or missed, and the rollout's time to the gate (or the horizon):", "",
            "| method | crash rate | time to gate (s) |", "| --- | --- | --- |",
            *[f"| {k} | {crash[k]} | {arrival[k]} |" for k in crash], ""]
