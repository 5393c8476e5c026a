"""What a strategy change does to the setpoint stream: the jump in commanded velocity and acceleration
between consecutive perception ticks, for ticks that keep the strategy and ticks that change it.

    python -m sim_bridge.bench.switch_steps --flights 8 --seed0 990000 --planners uds,min-acc,min-vel

Flies lock-step races through the flight program's core (learned perception, `paper` noise) on the
validation courses `random:SEED` and prints one row per (method, transition) with the mean and 95th
percentile of |Δv_sp| (m/s) and |Δa_sp| (m/s²); `--json` prints the rows as JSON too.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from typing import Any

import numpy as np


def switch_steps(planners: list[str], seeds: list[int], noise: str = "paper") -> list[dict[str, Any]]:
    import cv2

    from app.flight.flight_log import FlightLog
    from models.runtime.perception import load_perception
    from sim_bridge.flights.lockstep_runner import RunConfig, flight_config, make_selector
    from sim_bridge.flights.race import fly_lockstep
    from sim_bridge.world.tracks import load_track

    cv2.setNumThreads(1)
    perception = load_perception("onnx", threads=1)
    steps: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for seed in seeds:
        for planner in planners:
            log = FlightLog(None, keep=True)
            fly_lockstep(load_track(f"random:{seed}"), flight_config(planner, RunConfig(seed=seed, noise=noise)),
                         perception, make_selector(planner), seed, noise, log=log, stop_at_landing=True)
            ticks = [t for t in log.records if t["kind"] == "tick" and t.get("phase") == "race"]
            for a, b in zip(ticks[:-1], ticks[1:], strict=True):
                dv = float(np.linalg.norm(np.subtract(b["setpoint"]["vel"], a["setpoint"]["vel"])))
                da = float(np.linalg.norm(np.subtract(b["setpoint"]["acc"], a["setpoint"]["acc"])))
                key = b["strategy"] if a["strategy"] == b["strategy"] else f"{a['strategy']} -> {b['strategy']}"
                steps[(planner, key)].append((dv, da))
    rows = []
    for (planner, key), v in sorted(steps.items()):
        arr = np.asarray(v)
        rows.append({"method": planner, "transition": key, "ticks": len(arr),
                     "dv_mean_m_s": round(float(arr[:, 0].mean()), 2),
                     "dv_p95_m_s": round(float(np.percentile(arr[:, 0], 95)), 2),
                     "da_mean_m_s2": round(float(arr[:, 1].mean()), 2),
                     "da_p95_m_s2": round(float(np.percentile(arr[:, 1], 95)), 2)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.bench.switch_steps", description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=8)
    ap.add_argument("--seed0", type=int, default=990_000)
    ap.add_argument("--planners", default="uds,min-acc,min-vel")
    ap.add_argument("--noise", default="paper", choices=("none", "paper", "heavy"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = switch_steps([p for p in a.planners.split(",") if p], list(range(a.seed0, a.seed0 + a.flights)), a.noise)
    print("| method | transition | ticks | Δv mean | Δv p95 | Δa mean | Δa p95 |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['method']} | {r['transition']} | {r['ticks']} | {r['dv_mean_m_s']} | {r['dv_p95_m_s']} "
              f"| {r['da_mean_m_s2']} | {r['da_p95_m_s2']} |")
    if a.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
