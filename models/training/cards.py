"""Model cards (JSON + Markdown) for the shipped perception networks, written from the checkpoints' own
metadata, `uds eval perception` JSON and `uds bench perception` JSON, so every figure on a card comes from a
command (`uds eval perception --cards DIR --bench-json FILE`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from models.nets.dronet import read_checkpoint
from models.runtime.version import file_sha256

GOALS = {"r_m": 0.3, "theta_deg": 3.0, "psi_deg": 3.0, "phi_deg": 8.0}
REPRODUCE_DRONET = [
    "# 1. the classic style alone, from scratch",
    "uds data perception --product dronet --split all --out data/perception_classic",
    "uds train dronet --data data/perception_classic --out models/weights/classic --epochs 15 --seed 0",
    "# 2. continued on every training style family (all but the held-out `shapes`)",
    "uds data perception --product dronet --split all --styles training --out data/perception",
    "uds data perception --product dronet --split test --styles shapes --out data/perception_shapes",
    "uds train dronet --data data/perception --out models/weights/styles --init models/weights/classic/dronet.pt "
    "--epochs 3 --lr 5e-4 --seed 0 --fp32",
    "# 3. five more epochs on them at a lower rate",
    "uds train dronet --data data/perception --out models/weights --init models/weights/styles/dronet.pt "
    "--epochs 5 --lr 3e-4 --seed 0 --fp32",
]
REPRODUCE_COVNET = [
    "uds data perception --product covnet --split train --sequences 8000 --styles training --out data/perception",
    "uds data perception --product covnet --split val --sequences 1000 --styles training --out data/perception",
    "uds data perception --product covnet --split test --sequences 2000 --styles training --out data/perception",
    "uds train covnet --data data/perception --out models/weights --dronet models/weights/dronet.pt --loss {loss}",
    "cp models/weights/covnet_{loss}.pt models/weights/covnet.pt",
    "uds export onnx",
]
EVAL = ["uds bench perception --seconds 5 --out models/cards/bench",
        "python -m models.training.bench_fine_tune --out models/cards/fine_tune",
        "uds eval perception --json --out models/cards/eval --figure models/cards/noise_levels.png "
        "--cards models/weights --bench-json models/cards/bench/result.json "
        "--compare-covnet models/weights/covnet_mse.pt --held-out data/perception_shapes "
        "--compare-dronet models/weights/classic/dronet.pt --goal-cards models/cards"]


def _met(row: dict[str, Any]) -> str:
    """A goal row's verdict for a card: yes, **no**, or — when not measured."""
    return "—" if row["met"] is None else ("yes" if row["met"] else "**no**")


def _mae_row(name: str, m: dict[str, Any], frames: int | None = None) -> str:
    f = "" if frames is None else f" ({frames:,})"
    return (f"| {name}{f} | {m['r_m']} m | {m['theta_deg']}° | {m['psi_deg']}° | {m['phi_deg']}° |"
            if m.get("r_m") is not None else f"| {name}{f} | — | — | — | — |")


def _goal(v: float | None, limit: float, below: bool = True) -> str:
    if v is None:
        return "not measured"
    ok = v <= limit if below else v >= limit
    return "met" if ok else "**missed**"


def _style_lines(dr: dict[str, Any]) -> list[str]:
    """The per-style-family table: training families from the test split, the held-out one from --held-out."""
    rows = [(name, blk, "trained on") for name, blk in (dr.get("by_style") or {}).items()]
    held = dr.get("held_out") or {}
    rows += [(name, blk, "**held out**") for name, blk in (held.get("by_style") or {}).items()]
    if not rows:
        return []

    def r(m: dict[str, Any]) -> str:
        return "—" if m.get("r_m") is None else f"{m['r_m']} m"

    return ["", "## By renderer style family", "",
            "r MAE on clean, fully visible frames at 2–10 m and on disturbed frames; the visibility output on "
            "empty frames (no gate at all) and on frames showing the next gate; ν's flag (> 1, and ≥ 3× its mean "
            "on clean in-distribution frames) on frames whose r error is over 1 m.", "",
            "| family | frames | r clean 2–10 m | r disturbed | empty said *no gate* | gate said *gate* "
            "| r err > 1 m | flagged | flagged 3× |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *[f"| {name} ({kind}) | {b['frames']:,} | {r(b['mae_clean_visible_2_10m'])} | {r(b['mae_disturbed'])} "
              f"| {b['visibility']['empty_said_no_gate']} ({b['visibility']['empty_frames']}) "
              f"| {b['visibility']['gate_said_gate']} | {b['r_err_over_1m']} | {b.get('r_err_over_1m_flagged')} "
              f"| {b.get('r_err_over_1m_flagged_3x')} |" for name, b, kind in rows]]


def write_cards(result: dict[str, Any], out_dir: Path, bench: dict[str, Any] | None = None) -> list[Path]:
    d_path, c_path = Path(result["weights"]["dronet"]), Path(result["weights"]["covnet"])
    dck = read_checkpoint(d_path, "dronet-resnet8")
    cck = read_checkpoint(c_path, "covnet-lstm")
    dr, cv = result["dronet"], result["covnet"]
    loss = str(cck.get("loss"))
    fastest = (bench or {}).get("fastest")
    mem = {b: e.get("memory") for b, e in (bench or {}).get("backends", {}).items()}
    dcard = {"model": "dronet", "file": str(d_path), "sha256": file_sha256(d_path), "arch": dck["arch"],
             "version": dck["version"], "params": dck.get("params"), "config": dck["config"], "norm": dck["norm"],
             "train_config": dck.get("train_config"), "train_wall_s": round(float(dck.get("train_wall_s", 0)), 1),
             "kept_epoch": int(dck.get("epoch", -1)) + 1, "data": dck.get("data"), "reproduce": REPRODUCE_DRONET,
             "evaluate": EVAL, "test": dr, "latency": fastest, "memory": mem}
    ccard = {"model": "covnet", "file": str(c_path), "sha256": file_sha256(c_path), "arch": cck["arch"],
             "version": cck["version"], "params": cck.get("params"), "config": cck["config"], "loss": loss,
             "dronet_sha256": cck.get("dronet_sha256"), "train_config": cck.get("train_config"),
             "train_wall_s": round(float(cck.get("train_wall_s", 0)), 1), "kept_epoch": int(cck.get("epoch", -1)) + 1,
             "data": cck.get("data"), "reproduce": [c.format(loss=loss) for c in REPRODUCE_COVNET],
             "evaluate": EVAL, "test": cv, "comparison": result.get("covnet_other")}
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, card in (("dronet", dcard), ("covnet", ccard)):
        p = out_dir / f"{name}.card.json"
        p.write_text(json.dumps(card, indent=2, default=str) + "\n")
        paths.append(p)
    g = dr["mae_clean_visible_2_10m"]
    lines = [
        "# DroNet (ResNet-8) gate-pose model — `models/weights/dronet.pt` (+ `dronet.onnx`)",
        "",
        "Written by `uds eval perception --cards` from the checkpoint and the held-out test evaluation;",
        "the JSON beside this file (`dronet.card.json`) holds every figure below and more.",
        "",
        "## Reproduce",
        "",
        "```sh", *REPRODUCE_DRONET, "# evaluate (test split, seeds 700,000…):", *EVAL, "```",
        "",
        f"Training: {dck.get('train_config')}; {dcard['train_wall_s']:,} s on 2 vCPU; kept epoch "
        f"{dcard['kept_epoch']} (lowest validation loss); {dcard['params']:,} parameters. Departures from the "
        "paper: `models/README.md`.",
        "",
        f"## Test figures (DATA/dronet_test, {dr['frames']:,} frames, seeds from 700,000)",
        "",
        "| frames | r MAE | θ MAE | ψ MAE | φ MAE |",
        "| --- | --- | --- | --- | --- |",
        _mae_row("clean, gate fully visible, 2–10 m", g, dr["frames_clean_visible_2_10m"]),
        _mae_row("clean, gate seen", dr["mae_clean"]),
        _mae_row("disturbed, gate seen", dr["mae_disturbed"]),
        _mae_row("all, gate seen", dr["mae_seen"], dr["frames_seen"]),
        _mae_row("baseline: constant prediction (training mean)", dr["constant_baseline_mae_seen"]),
        "",
        "Goals (clean, visible, 2–10 m): r ≤ 0.3 m " + _goal(g["r_m"], 0.3) + ", θ ≤ 3° "
        + _goal(g["theta_deg"], 3.0) + ", ψ ≤ 3° " + _goal(g["psi_deg"], 3.0) + ", φ ≤ 8° "
        + _goal(g["phi_deg"], 8.0) + ".",
        "",
        "By distance (gate seen):", "", "| band | r MAE | θ MAE | ψ MAE | φ MAE |", "| --- | --- | --- | --- | --- |",
        *[_mae_row(k, v, v["frames"]) for k, v in dr["by_distance"].items()],
        "", "By disturbance severity (gate seen; severity = largest level / the `paper` preset's maximum):", "",
        "| severity | r MAE | θ MAE | ψ MAE | φ MAE |", "| --- | --- | --- | --- | --- |",
        *[_mae_row(k, v, v["frames"]) for k, v in dr["by_severity"].items()],
        "", "By dominant disturbance kind (disturbed frames, gate seen):", "",
        "| kind | r MAE | θ MAE | ψ MAE | φ MAE |", "| --- | --- | --- | --- | --- |",
        *[_mae_row(k, v, v["frames"]) for k, v in dr["by_kind_disturbed"].items()],
        "",
        "## \"No gate\" (the fifth output, P(gate in view))",
        "",
        "As the flight uses it: *no gate* on a blank frame (block contrast under one grey level), whatever "
        "the output says.",
        "",
        f"Accuracy {dr['visibility']['accuracy']}; says *gate* on {dr['visibility']['recall_gate']} of frames "
        f"with a visible or partial gate and *no gate* on {dr['visibility']['no_gate_recall']} of frames without.",
        "", "| visibility label | frames | share said 'gate' |", "| --- | --- | --- |",
        *[f"| {k} | {v['frames']} | {v['said_gate']} |" for k, v in dr["visibility"]["by_class"].items()],
    ]
    vis = dr["visibility"]
    if vis.get("empty_frames") is not None:
        lines += ["", f"Of the frames without the next gate, {vis['empty_frames']} show no gate at all (*empty*): "
                  f"it says *no gate* on {vis['empty_said_no_gate']} of them (goal ≥ 0.95). "
                  f"{vis['other_gate_frames']} show only another gate: it says *gate* on "
                  f"{vis['other_gate_said_gate']} of those. It says *gate* on {vis['gate_said_gate']} "
                  "of the frames showing the next gate (goal ≥ 0.99)."]
    blank = dr.get("blank_frames")
    if blank:
        lines += ["", f"**Blank frames.** {blank['frames']} frames ({blank['share']}) are blank, washed out by a "
                  f"disturbance ({blank['clean']} of them clean); {blank['gate_frames']} of them are labelled with the "
                  f"next gate in view, for the labels come from the scene before the disturbance. DroNet alone "
                  f"says *gate* on {blank['dronet_said_gate']} of them, with a range error of "
                  f"{blank['r_mae_seen_m']} m where the label has the gate (against "
                  f"{blank['r_mae_seen_not_blank_m']} m on the other frames). Of the gate frames that are not "
                  f"blank the flight says *gate* on {blank['gate_said_gate_not_blank']}."]
    lines += _style_lines(dr)
    other = result.get("dronet_other")
    if other:
        lines += ["", f"The same figures for `{other['weights']}` (the DroNet this one continued from):",
                  *_style_lines(other["dronet"])[3:]]
    goals = result.get("goals") or {}
    if goals:
        lines += ["", "## Goals", "", "| goal | measured | target | met | from |", "| --- | --- | --- | --- | --- |",
                  *[f"| {k} | {v['value']} | {v['goal']} | {_met(v)} | "
                    f"{'`' + v['source'] + '`' if v.get('source') else 'this evaluation'} |"
                    for k, v in goals.items()]]
    per = result.get("goals_by_style") or {}
    if per:
        styles = sorted(per, key=lambda n: (bool(per[n].get("held_out")), n))
        rows = list(dict.fromkeys(k for n in styles for k in per[n] if k != "held_out"))
        heads = [f"{n} (held out)" if per[n].get("held_out") else n for n in styles]

        def cell(row: dict[str, Any] | None) -> str:
            return "" if row is None else f"{row['value']} ({row['goal']}: {_met(row)})"

        lines += ["", "Per style family (each family's own frames; the held-out family against its own targets):",
                  "", "| goal | " + " | ".join(heads) + " |", "| --- |" + " --- |" * len(styles),
                  *[f"| {k} | " + " | ".join(cell(per[n].get(k)) for n in styles) + " |" for k in rows]]
    if fastest:
        lines += ["", "## Speed and memory (`uds bench perception`, a 2-vCPU x86-64 machine, no GPU)", "",
                  f"Per tick (DroNet + CovNet), fastest backend {fastest['backend']} {fastest['config']}: median "
                  f"{fastest['median_ms']} ms, p99 {fastest['p99_ms']} ms (goal ≤ 2 / ≤ 5 ms: "
                  f"{_goal(fastest['median_ms'], 2.0)} / {_goal(fastest['p99_ms'], 5.0)}). Memory: "
                  + "; ".join(f"{b} RSS {m.get('rss_mb')} MB" for b, m in mem.items() if m) + " (goal ≤ 300 MB)."]
    (out_dir / "dronet.md").write_text("\n".join(lines) + "\n")
    paths.append(out_dir / "dronet.md")
    names = ("r", "theta", "psi", "phi")

    def row(k: str, key: str) -> str:
        return f"| {key} | " + " | ".join(str(cv[k][n]) for n in names) + " |"

    lines = [
        f"# CovNet (LSTM) covariance model — `models/weights/covnet.pt` (+ `covnet.onnx`), loss `{loss}`",
        "",
        "Written by `uds eval perception --cards`; `covnet.card.json` holds every figure below.",
        "",
        "## Reproduce", "", "```sh", *ccard["reproduce"], "# evaluate (test split, seeds 800,000…):", *EVAL, "```",
        "",
        f"Training: {cck.get('train_config')}; {ccard['train_wall_s']:,} s; kept epoch {ccard['kept_epoch']}; "
        f"{ccard['params']:,} parameters; data {cck.get('data')}.",
        "",
        f"## Test calibration ({cv['windows']:,} windows of 12 frames whose newest frame shows the gate)",
        "",
        "| figure | r | θ | ψ | φ |", "| --- | --- | --- | --- | --- |",
        row("mean_z2", "mean z² (1 = calibrated; goal 0.7–1.4)"),
        row("coverage_1sigma", "1σ coverage (Gaussian 0.683; goal 0.60–0.76)"),
        row("coverage_2sigma", "2σ coverage (Gaussian 0.954)"),
        row("spearman", "Spearman(σ̂², e²) (goal for r ≥ 0.5)"),
        "",
        f"Mean predicted σ²_sum: clean {cv['mean_var_sum_clean']}, disturbed {cv['mean_var_sum_disturbed']}: "
        f"ratio **{cv['disturbed_to_clean_var_ratio']}** (goal ≥ 3; the paper's noise table: 0.11–0.14 clean, "
        f"0.48–1.15 disturbed). Mean squared error sum (the truth it tracks): clean {cv['mean_sq_err_sum_clean']}, "
        f"disturbed {cv['mean_sq_err_sum_disturbed']}. Spearman(σ̂²_sum, e²_sum) {cv['spearman_var_sum_vs_err_sum']}.",
        "",
        "| severity | windows | mean σ̂²_sum | mean e²_sum |", "| --- | --- | --- | --- |",
        *[f"| {k} | {v['windows']} | {v['mean_var_sum']} | {v['mean_sq_err_sum']} |"
          for k, v in cv["by_severity"].items()],
        "",
        "![noise levels](../cards/noise_levels.png)",
    ]
    ng = cv.get("no_gate")
    if ng:
        lines += [
            "",
            f"## \"No gate\" ({ng['windows']:,} windows whose newest frame shows no gate)",
            "",
            f"DroNet's visibility output still says *gate* on {ng['share_dronet_says_gate']} of them. CovNet's "
            f"σ²_sum there: mean {ng['mean_var_sum']}, median {ng['median_var_sum']}; "
            f"{ng['share_above_visible_p95']} of them lie above the 95th percentile of the visible windows "
            f"({ng['visible_p95_var_sum']}). Either signal (P(gate) < 0.5 or σ²_sum above that percentile) "
            f"catches {ng['share_caught_by_either']}.",
    ]
    other = result.get("covnet_other")
    if other:
        ol = other["covnet"]
        lines += ["", f"## The other loss (`{ol['loss']}`, reproducible with `--loss {ol['loss']}`; not shipped)", "",
                  "| figure | r | θ | ψ | φ |", "| --- | --- | --- | --- | --- |",
                  *[f"| {key} | " + " | ".join(str(ol[k][n]) for n in names) + " |"
                    for k, key in (("mean_z2", "mean z²"), ("coverage_1sigma", "1σ coverage"),
                                   ("coverage_2sigma", "2σ coverage"), ("spearman", "Spearman"))],
                  "", f"Disturbed/clean σ²_sum ratio {ol['disturbed_to_clean_var_ratio']}."]
    (out_dir / "covnet.md").write_text("\n".join(lines) + "\n")
    paths.append(out_dir / "covnet.md")
    return paths
