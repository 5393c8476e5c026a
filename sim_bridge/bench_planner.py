"""`uds bench planner`: planning cost per tick for every strategy (µs) and the 17 features.

Planning inputs are fixed-seed random states 2–8 m before a gate at up to 3 m/s. The command adds the
label-generation throughput (`models.training.bench_labels`), which this module leaves to the offline code.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.features import features
from app.frames import euler_to_rot
from app.planners import KinematicState, Strategy, plan


def _states(n: int) -> list[tuple[KinematicState, np.ndarray, float]]:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        gate = np.array([rng.uniform(2, 8), rng.uniform(-2, 2), -rng.uniform(1.5, 3.0)])
        st = KinematicState(np.array([0.0, 0.0, -2.0]), rng.uniform(-1, 1, 3) * [3, 1, 0.5], rng.normal(0, 1, 3))
        out.append((st, gate, float(rng.uniform(-0.5, 0.5))))
    return out


def _time_us(fn: Any, items: list[Any], seconds: float) -> dict[str, float]:
    samples = []
    t_end = time.perf_counter() + seconds
    k = 0
    while time.perf_counter() < t_end or len(samples) < 200:
        it = items[k % len(items)]
        t0 = time.perf_counter()
        fn(it)
        samples.append(time.perf_counter() - t0)
        k += 1
    a = np.asarray(samples) * 1e6
    return {"median_us": round(float(np.median(a)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "n": len(a)}


def run_bench_planner(seconds: float = 1.0) -> dict[str, Any]:
    states = _states(64)
    result: dict[str, Any] = {"plan_per_tick": {}}
    for strategy in Strategy:
        result["plan_per_tick"][strategy.value] = _time_us(lambda it, s=strategy: plan(s, it[0], it[1], it[2]),
                                                           states, seconds)
    rot = euler_to_rot(0.05, -0.1, 0.3)
    result["features_us"] = _time_us(lambda it: features(it[0].pos_ned_m, rot, it[0].vel_ned_m_s, np.zeros(3),
                                                         it[1], it[2], (0.1, 0.01, 0.01, 0.05)), states, seconds)
    return result


def print_bench(result: dict[str, Any]) -> None:
    print("planning cost per 15 Hz tick (plan() from the commanded state through the gate):")
    for name, v in result["plan_per_tick"].items():
        print(f"  {name:14s} median {v['median_us']:8.1f} µs   p99 {v['p99_us']:8.1f} µs")
    f = result["features_us"]
    print(f"17 features: median {f['median_us']} µs")
    lab = result.get("labels")
    if lab is None:
        return
    if "error" in lab:
        print(f"label generation: {lab['error']}")
    else:
        print(f"label generation: {lab['samples']} samples in {lab['wall_s']} s = "
              f"{lab['samples_per_min_one_core']} samples/min on one core")
        if "time_share" in lab:
            print(f"  simulator during labelling: {lab['real_time_factor']}x real time; time spent: "
                  + ", ".join(f"{k} {100 * v:.0f} %" for k, v in lab["time_share"].items()))
    two = result.get("labels_two_classes")
    if two is not None and "error" not in two:
        print(f"label generation, only {' and '.join(two['classes'])} rolled out: {two['samples']} samples in "
              f"{two['wall_s']} s = {two['samples_per_min_one_core']} samples/min on one core")
