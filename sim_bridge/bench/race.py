"""`uds bench race`: paired lock-step races, every method on the same (course, initial state, noise schedule)
per flight seed, with the learned perception in the loop. Seeds start at 1,000,000, disjoint
from every training seed; flight k flies course `random:(seed0 + k)` with simulator seed seed0 + k.
Seeds 990,000–999,999 are the validation races: no training data uses them either, and choosing between
switcher variants (or tuning any knob) is done on them, never on the benchmark's.

Per method: success rate with a 95 % Wilson interval, lap time mean / std over successful flights, mean
ground speed, crash reasons and causes, planner share, and how often an agile strategy (min-acc, min-jerk)
flies when CovNet is sure (lowest σ²_sum quartile) against when it is unsure (highest quartile), the
quartiles cut over every method's race ticks pooled so the bins are the same for all.

Writes OUT/result.json (the same bytes wherever and in whatever order the flights ran), OUT/timing.json
(wall time, where it ran), OUT/table.md and the plots of `sim_bridge.bench.plots` (tradeoff.png,
sigma_timeline.png, trajectories.png). The per-tick traces the plots use stay out of result.json.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from app.core.pipeline import MAX_VAR_SUM, UNFAMILIAR_NU
from app.core.results import Result, plain
from sim_bridge.jobs import ExecConfig, JobStore, bundle_files, files_sha256, materialise, run_jobs

_WORKER: dict[str, Any] = {}

AGILE = ("min-acc", "min-jerk")
SWITCHING = ("uds", "uds-dwell", "threshold", "oracle")  # methods whose planner share is a choice

# The paper's race table (its own course, in AirSim): success rate, lap time mean and std (s).
PAPER: dict[str, tuple[float, float, float]] = {
    "uds": (1.00, 20.15, 2.65), "min-vel": (0.925, 22.9, 3.7), "min-acc": (0.60, 16.2, 2.36),
    "min-jerk": (0.10, 19.17, 2.12), "min-jerk-stop": (0.15, 18.98, 2.56)}
PAPER_UDS_SHARE = {"min-vel": 0.478, "min-acc": 0.284, "min-jerk": 0.003, "min-jerk-stop": 0.095, "safe": 0.140}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (the whole [0, 1] when n = 0)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # The clamps only absorb rounding: at k = 0 or k = n the bound meets p up to an ulp.
    return (min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


def _quantile(xs: list[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default), without importing numpy here."""
    s = sorted(xs)
    pos = q * (len(s) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def agile_share_by_sigma(traces: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per method, the share of ticks flying min-acc or min-jerk among ticks with σ²_sum at or below the pooled
    25th percentile (`low`) and at or above the pooled 75th (`high`). `traces` maps a method to its flights'
    traces (`sim_bridge.flights.race.Trace.to_json`); ticks without σ²_sum (CovNet warming up) are left out. A share
    is None when its bin has no tick of that method."""
    pooled = [s for ts in traces.values() for t in ts for s in t["sigma2_sum"] if s is not None]
    if not pooled:
        return {m: {"low": None, "high": None, "cuts": None} for m in traces}
    q25, q75 = _quantile(pooled, 0.25), _quantile(pooled, 0.75)
    out: dict[str, dict[str, Any]] = {}
    for m, ts in traces.items():
        ticks = [(s, strat in AGILE) for t in ts for s, strat in zip(t["sigma2_sum"], t["strategy"], strict=True)
                 if s is not None]
        low = [agile for s, agile in ticks if s <= q25]
        high = [agile for s, agile in ticks if s >= q75]
        out[m] = {"low": round(sum(low) / len(low), 4) if low else None,
                  "high": round(sum(high) / len(high), 4) if high else None,
                  "cuts": [round(q25, 5), round(q75, 5)]}
    return out


def _init(payload: dict[str, Any]) -> None:
    """Once per worker: the networks (and switcher) from the bytes the driver sent."""
    import cv2

    from models.runtime.perception import load_perception

    cv2.setNumThreads(1)
    folder = materialise(payload["files"])
    _WORKER["perception"] = load_perception(payload["backend"], weights_dir=folder, threads=1)
    sw = payload.get("switcher")
    _WORKER["switcher"] = None if sw is None else str(folder / sw)


RACE_JOBS_VERSION = 1  # what a stored race flight holds; a change makes old stores refused, not mixed


def _job(args: tuple[int, str, str, bool, float, float, str]) -> dict[str, Any]:
    from sim_bridge.flights.lockstep_runner import RunConfig, run_lockstep
    from sim_bridge.world.tracks import load_track

    seed, planner, noise, use_filter, unfamiliar_nu, max_var_sum, style = args
    r = run_lockstep(load_track(f"random:{seed}"), planner, _WORKER["perception"],
                     RunConfig(seed=seed, noise=noise, use_filter=use_filter, unfamiliar_nu=unfamiliar_nu,
                               max_var_sum=max_var_sum, style=style),
                     switcher_path=_WORKER["switcher"],
                     stop_at_landing=True)  # PX4's descent adds nothing to the score
    return {**r.to_json(with_trace=True), "seed": seed, "planner": planner}


def race_payload(backend: str = "onnx", switcher: str | None = None,
                 weights_dir: str | Path | None = None) -> dict[str, Any]:
    """What every worker needs, read once here: the networks' files, the novelty statistics, the switcher."""
    from models.runtime.perception import perception_files
    from models.runtime.switcher import default_switcher_path

    switcher = str(switcher or default_switcher_path())  # the shipped one travels too: one switcher everywhere
    sw_name = "switcher" + "".join(Path(switcher).suffixes)
    files = bundle_files({**perception_files(backend, weights_dir), sw_name: switcher})
    return {"backend": backend, "files": files, "switcher": sw_name}


def _mean_std(xs: list[float]) -> tuple[float | None, float | None]:
    if not xs:
        return None, None
    mean = sum(xs) / len(xs)
    std = None if len(xs) < 2 else math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1))
    return mean, std


def summarize(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """One method's figures from its runs (the agile shares are added by the caller: they need every method)."""
    n, n_ok = len(rs), sum(bool(r["success"]) for r in rs)
    mean, std = _mean_std([r["lap_time_s"] for r in rs if r["success"] and r["lap_time_s"] is not None])
    speeds = [r["mean_speed_m_s"] for r in rs if r.get("mean_speed_m_s") is not None]
    share: Counter[str] = Counter()
    for r in rs:
        share.update({k: v / n for k, v in r["planner_share"].items()})
    return {"flights": n, "success_rate": round(n_ok / n, 4) if n else None,
            "success_ci95": [round(v, 4) for v in wilson(n_ok, n)],
            "lap_time_mean_s": None if mean is None else round(mean, 3),
            "lap_time_std_s": None if std is None else round(std, 3),
            "mean_speed_m_s": round(sum(speeds) / len(speeds), 3) if speeds else None,
            "crashes": dict(Counter(r["crash"] for r in rs if r["crash"])),
            "crash_causes": dict(Counter(r["anatomy"]["cause"] for r in rs if r.get("anatomy"))),
            "planner_share": {k: round(v, 4) for k, v in sorted(share.items())},
            "gates_passed_mean": round(sum(r["gates_passed"] for r in rs) / max(1, n), 2)}


@dataclass(frozen=True)
class RaceBench(Result):
    """The race benchmark: per method its summary (`summarize`), per flight its figures, and for the plots
    the per-tick traces (left out of the JSON)."""

    flights: int  # per method
    noise: str
    seed0: int
    filter: bool
    switcher: str | None
    wall_time_s: float
    methods: dict[str, dict[str, Any]]
    runs: list[dict[str, Any]]  # planner, seed, success, lap_time_s, gates_passed, crash, mean_speed_m_s, anatomy
    traces: list[dict[str, Any]] = field(default_factory=list, repr=False)
    unfamiliar_nu: float = UNFAMILIAR_NU  # the hold on unfamiliar frames the flights flew with
    max_var_sum: float = MAX_VAR_SUM  # measurements with a larger σ²_sum went unused
    executor: str = ""  # where the flights ran (`sim_bridge.jobs.ExecConfig.describe`)
    weights: str | None = None  # the networks' folder (None: the shipped models/weights)
    files_sha256: dict[str, str] = field(default_factory=dict)  # the networks and switcher flown, by their bytes
    style: str = "classic"  # the renderer's style family the courses were drawn in

    # Where and how fast it ran: OUT/timing.json, not result.json, which is the same bytes wherever it ran.
    TIMING = ("wall_time_s", "executor")

    def to_json(self) -> dict[str, Any]:
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)
                if f.name != "traces" and f.name not in self.TIMING}

    def timing(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.TIMING}


VALIDATION_SEED0 = 990_000  # [990,000, 1,000,000): validation races; from 1,000,000: the benchmark


def run_bench_race(flights: int, planners: list[str], seed0: int = 1_000_000, noise: str = "paper",
                   jobs: int | ExecConfig = 2, use_filter: bool = True, backend: str = "onnx",
                   progress: bool = True, switcher: str | None = None, unfamiliar_nu: float = UNFAMILIAR_NU,
                   store: str | Path | None = None, max_var_sum: float = MAX_VAR_SUM,
                   weights_dir: str | Path | None = None, style: str = "classic") -> RaceBench:
    """Fly `flights` seeds × `planners` and summarize. The result's `traces` (per flight: planner, seed,
    success, crash and the per-tick trace) is for the plots only. `jobs`: local processes, or where to run
    (`sim_bridge.jobs`); `store`: a folder that keeps each finished flight, so a stopped run resumes;
    `weights_dir`: the folder of the networks to fly (default: the shipped ones); `style`: the renderer's style
    family every course is drawn in."""
    from tqdm import tqdm

    from sim_bridge.world.scene import STYLE_FAMILIES

    if style not in STYLE_FAMILIES:
        raise ValueError(f"style {style!r}: choose one of {', '.join(STYLE_FAMILIES)}")
    if seed0 < VALIDATION_SEED0 or (seed0 < 1_000_000 and seed0 + flights > 1_000_000):
        raise ValueError("race seeds are the validation races 990,000–999,999 or the benchmark's from 1,000,000 "
                         "(training data uses the seeds below)")
    cfg = jobs if isinstance(jobs, ExecConfig) else ExecConfig(jobs=jobs)
    t0 = time.perf_counter()
    work = [(f"{p}-{seed0 + k}", (seed0 + k, p, noise, use_filter, unfamiliar_nu, max_var_sum, style))
            for k in range(flights) for p in planners]
    payload = race_payload(backend, switcher, weights_dir)
    sha = files_sha256(payload["files"])
    js = None if store is None else JobStore(store, {
        "what": "race", "version": RACE_JOBS_VERSION, "noise": noise, "filter": use_filter,
        "unfamiliar_nu": unfamiliar_nu, "max_var_sum": max_var_sum, "backend": backend,
        "files_sha256": sha, "style": style})
    bar = tqdm(total=len(work), unit="flight", desc="race", disable=not progress,
               mininterval=0.1 if sys.stderr.isatty() else 30.0)
    runs: list[dict[str, Any]] = []
    for _, r in run_jobs(_job, work, init=_init, payload=payload, cfg=cfg, store=js,
                         on_done=lambda done, _total: bar.update(done - bar.n)):
        runs.append(r)
    bar.close()
    runs.sort(key=lambda r: (r["planner"], r["seed"]))
    by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by[r["planner"]].append(r)
    agile = agile_share_by_sigma({p: [r["trace"] for r in by[p] if r.get("trace")] for p in planners})
    methods = {p: {**summarize(by[p]), "agile_share_sigma_quartiles": agile[p]} for p in planners}
    return RaceBench(
        flights=flights, noise=noise, seed0=seed0, filter=use_filter, switcher=switcher, unfamiliar_nu=unfamiliar_nu,
        max_var_sum=max_var_sum, wall_time_s=round(time.perf_counter() - t0, 1), methods=methods,
        runs=[{k: r.get(k) for k in ("planner", "seed", "success", "lap_time_s", "gates_passed", "crash",
                                     "mean_speed_m_s", "anatomy")} for r in runs],
        traces=[{k: r.get(k) for k in ("planner", "seed", "success", "crash", "trace")} for r in runs],
        executor=cfg.describe(), weights=None if weights_dir is None else str(weights_dir), files_sha256=sha,
        style=style)


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def _lap(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "—"
    return f"{mean:.2f}" + ("" if std is None else f" ± {std:.2f}")


def table_md(result: dict[str, Any]) -> str:
    """The benchmark (its JSON, as result.json holds it) as Markdown: every method beside the paper's race
    table, then the switching methods' planner share beside the paper's UDS."""
    lines = [f"Race benchmark: {result['flights']} paired flights per method, noise `{result['noise']}`, seeds "
             f"{result['seed0']}…, "
             + ("" if result.get("style", "classic") == "classic" else f"drawn in the `{result['style']}` style, ")
             + f"filter {'on' if result['filter'] else 'off'}, "
             + ("no hold on unfamiliar frames" if result.get("unfamiliar_nu", 4.0) >= 1e9
                else f"hold at unfamiliarity ≥ {result.get('unfamiliar_nu', 4.0):g}")
             + ("" if result.get("max_var_sum", 1e9) >= 1e9
                else f", measurements with σ²_sum > {result['max_var_sum']:g} unused") + ", wall time "
             f"{result.get('wall_time_s', '—')} s", "",
             "| method | success | 95 % CI | paper success | lap time (s) | paper lap time (s) | mean speed (m/s) "
             "| agile share, low σ²_sum | agile share, high σ²_sum | crashes | crash causes |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    cuts = None
    for name, m in result["methods"].items():
        paper = PAPER.get(name)
        agile = m.get("agile_share_sigma_quartiles") or {}
        cuts = cuts or agile.get("cuts")
        speed = m.get("mean_speed_m_s")
        lo, hi = m["success_ci95"]
        lines.append(
            f"| {name} | {_pct(m['success_rate'])} | {100 * lo:.0f}–{100 * hi:.0f} % "
            f"| {_pct(paper[0]) if paper else '—'} | {_lap(m['lap_time_mean_s'], m['lap_time_std_s'])} "
            f"| {_lap(paper[1], paper[2]) if paper else '—'} | {'—' if speed is None else f'{speed:.2f}'} "
            f"| {_pct(agile.get('low'))} | {_pct(agile.get('high'))} "
            f"| {m['crashes'] or '—'} | {m.get('crash_causes') or '—'} |")
    lines += ["", "Paper: Table of the race (UDS and the fixed planners, on its own course in AirSim); its lap times "
              "are on another course and simulator, so only the ordering compares, not the seconds. Agile share: "
              "the share of race ticks flying min-acc or min-jerk among ticks in the lowest / highest quartile of "
              "σ²_sum (CovNet's four variances summed), the quartiles cut over every method's ticks pooled"
              + ("" if not cuts else f" (σ²_sum ≤ {cuts[0]:.4g} / ≥ {cuts[1]:.4g})") + "."]
    switching = [n for n in result["methods"] if n in SWITCHING]
    strategies = list(PAPER_UDS_SHARE) + sorted({s for n in switching for s in result["methods"][n]["planner_share"]}
                                                - set(PAPER_UDS_SHARE))
    lines += ["", "Planner share (share of race ticks flying each strategy)", "",
              "| strategy | " + " | ".join(switching) + (" | " if switching else "") + "paper UDS |",
              "|" + " --- |" * (len(switching) + 2)]
    for s in strategies:
        ours = [_pct(result["methods"][n]["planner_share"].get(s, 0.0)) for n in switching]
        lines.append(f"| {s} | " + "".join(f"{o} | " for o in ours) + f"{_pct(PAPER_UDS_SHARE.get(s))} |")
    return "\n".join(lines) + "\n"


def write_outputs(result: RaceBench, out: Path) -> None:
    """OUT/result.json, OUT/table.md, OUT/tradeoff.png, OUT/sigma_timeline.png and OUT/trajectories.png."""
    from sim_bridge.bench import plots as bench_plots

    out.mkdir(parents=True, exist_ok=True)
    slim = result.to_json()
    (out / "result.json").write_text(json.dumps(slim, indent=2) + "\n")
    (out / "timing.json").write_text(json.dumps(result.timing(), indent=2) + "\n")
    (out / "table.md").write_text(table_md({**slim, **result.timing()}))
    bench_plots.tradeoff_png([slim], out / "tradeoff.png")
    bench_plots.sigma_timeline_png(result.traces, out / "sigma_timeline.png")
    bench_plots.trajectories_png(result.traces, out / "trajectories.png")
