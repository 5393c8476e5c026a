"""The hysteresis margin of `uds-hyst`, chosen on the validation races (seeds 990,000…, never the
benchmark's): the shipped switcher flown with each margin on the same paired races.

    python -m models.training.hysteresis --margins 0,0.005,0.01,0.02,0.05 --flights 20

Prints one row per margin (success, mean lap of the successful flights, strategy changes per second) and
`--out FILE` keeps them as JSON. A margin is in log class probability; for the shipped cost-regression
switcher that is predicted cost over its 10 s scale (0.01 = 0.1 s).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
from pathlib import Path
from typing import Any

_W: dict[str, Any] = {}


def _init() -> None:
    import cv2

    from models.runtime.perception import load_perception

    cv2.setNumThreads(1)
    _W["perception"] = load_perception("onnx", threads=1)


def _job(args: tuple[int, float, str | None, str]) -> dict[str, Any]:
    from app.core.switching import HysteresisSelector
    from app.flight.assemble import make_selector
    from sim_bridge.flights.lockstep_runner import RunConfig, run_lockstep
    from sim_bridge.world.tracks import load_track

    seed, margin, switcher, noise = args
    sel = HysteresisSelector(make_selector("uds", switcher), margin=margin, name="uds-hyst")
    r = run_lockstep(load_track(f"random:{seed}"), "uds", _W["perception"], RunConfig(seed=seed, noise=noise),
                     selector=sel, stop_at_landing=True)
    trace = r.trace or {"t_s": [], "strategy": []}
    strat, ts = trace["strategy"], trace["t_s"]
    changes = sum(1 for a, b in zip(strat[:-1], strat[1:], strict=True) if a != b)
    race_s = ts[-1] - ts[0] if len(ts) > 1 else 0.0
    return {"seed": seed, "margin": margin, "success": r.success, "lap_time_s": r.lap_time_s,
            "changes_per_s": changes / race_s if race_s > 0 else 0.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m models.training.hysteresis", description=__doc__.splitlines()[0])
    ap.add_argument("--margins", default="0,0.005,0.01,0.02,0.05")
    ap.add_argument("--flights", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=990_000)
    ap.add_argument("--noise", default="paper", choices=("none", "paper", "heavy"))
    ap.add_argument("--switcher", default=None, help="default: the shipped switcher")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if not (990_000 <= a.seed0 and a.seed0 + a.flights <= 1_000_000):
        ap.error("the margin is chosen on the validation races (seeds 990,000-999,999)")
    margins = [float(m) for m in a.margins.split(",") if m]
    work = [(a.seed0 + k, m, a.switcher, a.noise) for m in margins for k in range(a.flights)]
    with mp.get_context("spawn").Pool(a.jobs, initializer=_init) as pool:
        runs = pool.map(_job, work, chunksize=1)
    rows = []
    print("| margin | success | lap (s) | strategy changes per s |")
    print("| --- | --- | --- | --- |")
    for m in margins:
        rs = [r for r in runs if r["margin"] == m]
        laps = [r["lap_time_s"] for r in rs if r["success"] and r["lap_time_s"] is not None]
        row = {"margin": m, "success_rate": sum(r["success"] for r in rs) / len(rs),
               "lap_time_mean_s": sum(laps) / len(laps) if laps else None,
               "changes_per_s": sum(r["changes_per_s"] for r in rs) / len(rs)}
        rows.append(row)
        lap = "—" if row["lap_time_mean_s"] is None else f"{row['lap_time_mean_s']:.2f}"
        print(f"| {m:g} | {100 * row['success_rate']:.0f} % | {lap} | {row['changes_per_s']:.2f} |", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"flights": a.flights, "seed0": a.seed0, "noise": a.noise,
                                           "rows": rows, "runs": runs}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
