"""The switcher's label recipes and objectives side by side: each trained on the same labels (seed 0),
scored on the held-out test flights, and flown on the validation races (seeds 990,000…, never the
benchmark's), beside the fixed planners on the same races.

    python -m models.training.variants --data data/planner_r0 --out models/cards/switcher_variants

Writes OUT/summary.json and OUT/summary.md; each variant's checkpoint goes to runs/variants/NAME and its
scores to OUT/NAME/ (eval.json, the validation race's result.json and table.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

# name → (objective, label cost, crash penalty in s for the time cost, classes it may choose or None for all 5)
VARIANTS: dict[str, tuple[str, str, float, tuple[str, ...] | None]] = {
    "paper-ce": ("ce", "paper", 30.0, None),  # the paper: cross-entropy on the argmin of L (+1000 per crash)
    "paper-regress-l1": ("regress-l1", "paper", 30.0, None),
    "paper-regress": ("regress", "paper", 30.0, None),
    "time-ce": ("ce", "time", 30.0, None),
    "time-regress-l1-10": ("regress-l1", "time", 10.0, None),  # median fits: a rare crash barely moves them
    "time-regress-l1-30": ("regress-l1", "time", 30.0, None),
    "time-regress-l1-100": ("regress-l1", "time", 100.0, None),
    "time-regress-10": ("regress", "time", 10.0, None),  # mean fits (squared error): the risk counts
    "time-regress-30": ("regress", "time", 30.0, None),
    # Only the two planners that fly through gates at speed: hovering and min-vel's steps are not choices.
    "agile-time-ce-30": ("ce", "time", 30.0, ("min-acc", "min-jerk")),
    "agile-time-regress-10": ("regress", "time", 10.0, ("min-acc", "min-jerk")),
    "agile-time-regress-30": ("regress", "time", 30.0, ("min-acc", "min-jerk")),
    "agile-time-regress-60": ("regress", "time", 60.0, ("min-acc", "min-jerk")),
    "agile-time-regress-100": ("regress", "time", 100.0, ("min-acc", "min-jerk")),
    "agile-time-regress-300": ("regress", "time", 300.0, ("min-acc", "min-jerk")),
    "agile-paper-ce": ("ce", "paper", 30.0, ("min-acc", "min-jerk")),
}
BASELINES = ("min-acc", "min-jerk", "min-jerk-stop")


METHODS = ("uds", "uds-dwell", "threshold")


def run_variants(data: str, out: Path, flights: int, seed0: int, noise: str, jobs: int,
                 names: list[str], runs_dir: Path, baselines: tuple[str, ...] = BASELINES,
                 methods: tuple[str, ...] = METHODS) -> dict[str, Any]:
    from models.training.train_switcher import SwitcherTrainConfig, eval_switcher, train_switcher
    from sim_bridge.bench.race import run_bench_race, write_outputs

    summary: dict[str, Any] = {"data": data, "flights": flights, "seed0": seed0, "noise": noise, "variants": {}}
    summary["baselines"] = {}
    if baselines:
        base = run_bench_race(flights, list(baselines), seed0=seed0, noise=noise, jobs=jobs, progress=False)
        write_outputs(base, out / "baselines")
        summary["baselines"] = {p: _race_row(m) for p, m in base.methods.items()}
    for name in names:
        objective, label_cost, penalty, classes = VARIANTS[name]
        w = runs_dir / name
        train_switcher(Path(data), w, SwitcherTrainConfig(objective=objective, label_cost=label_cost,
                                                          crash_penalty_s=penalty, classes=classes),
                       progress=False)
        ev = eval_switcher(data, w / "switcher.pt").to_json()
        (out / name).mkdir(parents=True, exist_ok=True)
        (out / name / "eval.json").write_text(json.dumps(ev, indent=2) + "\n")
        race = run_bench_race(flights, list(methods), seed0=seed0, noise=noise, jobs=jobs,
                              progress=False, switcher=str(w / "switcher.pt"))
        write_outputs(race, out / name)
        summary["variants"][name] = {
            "objective": objective, "label_cost": label_cost, "classes": list(classes) if classes else None,
            "crash_penalty_s": penalty if label_cost == "time" else None,
            "test_accuracy": ev["test"]["accuracy"],
            "test_crash_rate": ev.get("test_crash_rate", {}).get("uds"),
            "test_arrival_s": ev.get("test_arrival_s", {}).get("uds"),
            "oracle_test_crash_rate": ev.get("test_crash_rate", {}).get("oracle"),
            "race": _race_row(race.methods["uds"]),
            "dwell_race": _race_row(race.methods.get("uds-dwell")),
            "threshold_race": _race_row(race.methods.get("threshold"))}
        print(json.dumps({name: summary["variants"][name]}), flush=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(summary_md(summary))
    return summary


def _race_row(m: dict[str, Any] | None) -> dict[str, Any] | None:
    if m is None:  # not flown (see --methods)
        return None
    return {k: m.get(k) for k in ("success_rate", "success_ci95", "lap_time_mean_s", "lap_time_std_s",
                                  "planner_share", "crash_causes", "agile_share_sigma_quartiles")}


def _fmt(r: dict[str, Any] | None) -> str:
    if r is None:
        return "— | —"
    lap = "—" if r["lap_time_mean_s"] is None else f"{r['lap_time_mean_s']:.2f}"
    return f"{100 * r['success_rate']:.0f} % | {lap}"


def summary_md(s: dict[str, Any]) -> str:
    lines = [f"Switcher variants on `{s['data']}`: held-out test flights, and {s['flights']} validation races "
             f"(seeds {s['seed0']}…, noise `{s['noise']}`).", "",
             "| variant | objective | label cost | test accuracy | test crash rate | test time to gate (s) "
             "| uds success | uds lap (s) | uds-dwell success | uds-dwell lap (s) | threshold success "
             "| threshold lap (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, v in s["variants"].items():
        cost = v["label_cost"] + ("" if v["crash_penalty_s"] is None else f" (crash {v['crash_penalty_s']:g} s)")
        lines.append(f"| {name} | {v['objective']} | {cost} | {v['test_accuracy']} | {v['test_crash_rate']} | "
                     f"{v['test_arrival_s']} | {_fmt(v['race'])} | {_fmt(v['dwell_race'])} | "
                     f"{_fmt(v['threshold_race'])} |")
    lines += ["", "Fixed planners on the same races:", "", "| planner | success | lap (s) |", "| --- | --- | --- |"]
    lines += [f"| {p} | {_fmt(r)} |" for p, r in s["baselines"].items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m models.training.variants", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default="models/cards/switcher_variants")
    ap.add_argument("--runs", default="runs/variants", help="where the variants' checkpoints go")
    ap.add_argument("--flights", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=990_000)
    ap.add_argument("--noise", default="paper", choices=("none", "paper", "heavy"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--baselines", default=",".join(BASELINES), help="fixed planners flown on the same races "
                    "('' for none: they do not depend on the labels)")
    ap.add_argument("--methods", default=",".join(METHODS), help="what each variant's file flies on the races")
    a = ap.parse_args(argv)
    names = [n for n in a.variants.split(",") if n]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {', '.join(unknown)}; valid: {', '.join(VARIANTS)}")
    if a.seed0 >= 1_000_000:
        ap.error("variants are chosen on the validation races (seeds 990,000-999,999), not the benchmark's")
    run_variants(a.data, Path(a.out), a.flights, a.seed0, a.noise, a.jobs, names, Path(a.runs),
                 tuple(b for b in a.baselines.split(",") if b), tuple(m for m in a.methods.split(",") if m))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
