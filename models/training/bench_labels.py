"""`uds bench planner`: the planning figures of `sim_bridge.bench_planner` plus label-generation throughput
(`uds data planner` samples per minute on one core, one short flight with the shipped perception)."""

from __future__ import annotations

import time
from typing import Any

from sim_bridge import bench_planner


def run_bench_planner(seconds: float = 1.0, label_flight_s: float = 8.0) -> dict[str, Any]:
    result = bench_planner.run_bench_planner(seconds)
    try:
        result["labels"] = label_throughput(label_flight_s)
    except Exception as exc:  # noqa: BLE001 - no shipped weights on a fresh checkout is a figure, not a crash
        result["labels"] = {"error": f"{type(exc).__name__}: {exc}"}
    return result


def label_throughput(flight_s: float) -> dict[str, Any]:
    from models.perception import load_perception
    from models.training.planner_data import PlannerDataConfig, flight_samples

    p = load_perception("onnx", threads=1)
    t0 = time.perf_counter()
    rows = flight_samples(900_000, p, PlannerDataConfig(flights=1, flight_limit_s=flight_s))
    wall = time.perf_counter() - t0
    n = len(rows["seed"])
    return {"samples": n, "wall_s": round(wall, 2), "samples_per_min_one_core": round(60.0 * n / wall, 1)}
