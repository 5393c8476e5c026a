"""`uds bench race`: paired lock-step races, every method on the same (course, initial state, noise schedule)
per flight seed, with the learned perception in the loop. Seeds start at 1,000,000, disjoint
from every training seed; flight k flies course `random:(seed0 + k)` with simulator seed seed0 + k.

Per method: success rate with a 95 % Wilson interval, lap time mean / std over successful flights, crash
reasons, planner share. Writes OUT/result.json, OUT/table.md and OUT/success.png.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

_WORKER: dict[str, Any] = {}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def _init(backend: str) -> None:
    import cv2

    from models.perception import load_perception

    cv2.setNumThreads(1)
    _WORKER["perception"] = load_perception(backend, threads=1)


def _job(args: tuple[int, str, str, bool, str | None]) -> dict[str, Any]:
    from sim_bridge.lockstep_runner import RunConfig, run_lockstep
    from sim_bridge.tracks import load_track

    seed, planner, noise, use_filter, switcher = args
    r = run_lockstep(load_track(f"random:{seed}"), planner, _WORKER["perception"],
                     RunConfig(seed=seed, noise=noise, use_filter=use_filter), switcher_path=switcher,
                     stop_at_landing=True)  # PX4's descent adds nothing to the score
    return {**r, "seed": seed, "planner": planner}


def run_bench_race(flights: int, planners: list[str], seed0: int = 1_000_000, noise: str = "paper",
                   jobs: int = 2, use_filter: bool = True, backend: str = "onnx",
                   progress: bool = True, switcher: str | None = None) -> dict[str, Any]:
    from tqdm import tqdm

    if seed0 < 1_000_000:
        raise ValueError("benchmark seeds start at 1,000,000 (training data uses the seeds below)")
    t0 = time.perf_counter()
    work = [(seed0 + k, p, noise, use_filter, switcher) for k in range(flights) for p in planners]
    runs: list[dict[str, Any]] = []
    ctx = mp.get_context("spawn")
    with ctx.Pool(jobs, initializer=_init, initargs=(backend,)) as pool:
        bar = tqdm(total=len(work), unit="flight", desc="race", disable=not progress,
                   mininterval=0.1 if sys.stderr.isatty() else 30.0)
        for r in pool.imap_unordered(_job, work, chunksize=1):
            runs.append(r)
            bar.update(1)
        bar.close()
    by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in sorted(runs, key=lambda r: (r["planner"], r["seed"])):
        by[r["planner"]].append(r)
    methods: dict[str, Any] = {}
    for p in planners:
        rs = by[p]
        ok = [r["lap_time_s"] for r in rs if r["success"] and r["lap_time_s"] is not None]
        share: Counter[str] = Counter()
        for r in rs:
            share.update({k: v / len(rs) for k, v in r["planner_share"].items()})
        n_ok = sum(r["success"] for r in rs)
        mean = sum(ok) / len(ok) if ok else None
        methods[p] = {"flights": len(rs), "success_rate": round(n_ok / len(rs), 4) if rs else None,
                      "success_ci95": [round(v, 4) for v in wilson(n_ok, len(rs))],
                      "lap_time_mean_s": None if mean is None else round(mean, 3),
                      "lap_time_std_s": None if len(ok) < 2 else round(math.sqrt(
                          sum((x - mean) ** 2 for x in ok) / (len(ok) - 1)), 3),  # type: ignore[operator]
                      "crashes": dict(Counter(r["crash"] for r in rs if r["crash"])),
                      "crash_causes": dict(Counter(r["anatomy"]["cause"] for r in rs if r.get("anatomy"))),
                      "planner_share": {k: round(v, 4) for k, v in sorted(share.items())},
                      "gates_passed_mean": round(sum(r["gates_passed"] for r in rs) / max(1, len(rs)), 2)}
    return {"flights": flights, "noise": noise, "seed0": seed0, "filter": use_filter, "switcher": switcher,
            "wall_time_s": round(time.perf_counter() - t0, 1), "methods": methods,
            "runs": [{k: r.get(k) for k in ("planner", "seed", "success", "lap_time_s", "gates_passed", "crash",
                                            "anatomy")} for r in runs]}


def table_md(result: dict[str, Any]) -> str:
    lines = [f"Race benchmark: {result['flights']} paired flights per method, noise `{result['noise']}`, seeds "
             f"{result['seed0']}…, filter {'on' if result['filter'] else 'off'}", "",
             "| method | success | 95 % CI | lap time (s) | crashes | crash causes | planner share |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, m in result["methods"].items():
        lap = "—" if m["lap_time_mean_s"] is None else (
            f"{m['lap_time_mean_s']:.2f}" + ("" if m["lap_time_std_s"] is None else f" ± {m['lap_time_std_s']:.2f}"))
        lines.append(f"| {name} | {m['success_rate']:.2f} | {m['success_ci95'][0]:.2f}–{m['success_ci95'][1]:.2f} "
                     f"| {lap} | {m['crashes'] or '—'} | {m.get('crash_causes') or '—'} | {m['planner_share']} |")
    return "\n".join(lines) + "\n"


def success_png(result: dict[str, Any], path: Path) -> Path:
    import cv2
    import numpy as np

    names = list(result["methods"])
    w, h, left = 120 * len(names) + 80, 360, 60
    img = np.full((h, w, 3), 255, np.uint8)
    for k, n in enumerate(names):
        m = result["methods"][n]
        x0 = left + 120 * k
        top = int(300 - 260 * (m["success_rate"] or 0.0))
        cv2.rectangle(img, (x0, top), (x0 + 80, 300), (180, 120, 60), -1)
        lo, hi = m["success_ci95"]
        cv2.line(img, (x0 + 40, int(300 - 260 * lo)), (x0 + 40, int(300 - 260 * hi)), (0, 0, 0), 2)
        cv2.putText(img, n, (x0, 320), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        lap = m["lap_time_mean_s"]
        cv2.putText(img, "-" if lap is None else f"{lap:.1f} s", (x0, 340), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "success rate (95% CI); mean lap time below", (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def write_outputs(result: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "table.md").write_text(table_md(result))
    success_png(result, out / "success.png")
