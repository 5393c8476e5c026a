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
        # The shipped recipe chooses between two classes; labelling only those rolls out 2 of the 5.
        result["labels_two_classes"] = label_throughput(label_flight_s, ("min-acc", "min-jerk"))
    except Exception as exc:  # noqa: BLE001 - no shipped weights on a fresh checkout is a figure, not a crash
        result["labels"] = {"error": f"{type(exc).__name__}: {exc}"}
    return result


def label_throughput(flight_s: float, classes: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Labels per minute on one core for one behaviour flight, and where its time went: the camera (render +
    disturbances), perception (DroNet + CovNet), physics (vehicle, controller, referee), the snapshot copies,
    the pipeline's own tick (perception excluded), and the rest (planning inside the tick is in `pipeline`).
    `classes`: roll out only these (`uds data planner --classes`)."""
    import app.pipeline as pipeline_mod
    from models.perception import Perception, load_perception
    from models.training.planner_data import PlannerDataConfig, flight_samples
    from sim_bridge.camera_sim import SimCamera
    from sim_bridge.lockstep_loop import LockstepFlight
    from sim_bridge.vehicle import SimVehicle

    p = load_perception("onnx", threads=1)
    spent: dict[str, float] = {"camera": 0.0, "perception": 0.0, "physics": 0.0, "snapshot": 0.0, "tick": 0.0}
    calls: dict[str, int] = dict.fromkeys(spent, 0)
    patches = [(SimCamera, "capture", "camera"), (Perception, "step", "perception"),
               (SimVehicle, "advance_to", "physics"), (LockstepFlight, "branch", "snapshot"),
               (pipeline_mod.Pipeline, "tick", "tick")]
    saved = [(obj, name, getattr(obj, name)) for obj, name, _ in patches]

    def timed(fn: Any, key: str) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - t
                calls[key] += 1
        return wrapper

    for obj, name, key in patches:
        setattr(obj, name, timed(getattr(obj, name), key))
    try:
        t0 = time.perf_counter()
        rows = flight_samples(900_000, p, PlannerDataConfig(flights=1, flight_limit_s=flight_s, classes=classes))
        wall = time.perf_counter() - t0
    finally:
        for obj, name, fn in saved:
            setattr(obj, name, fn)
    n = len(rows["seed"])
    spent["pipeline"] = spent.pop("tick") - spent["perception"]
    share = {k: round(v / wall, 3) for k, v in spent.items()}
    share["other"] = round(1.0 - sum(v / wall for v in spent.values()), 3)
    sim_s = calls["tick"] / 15.0  # every tick, behaviour flight and rollouts, is 1/15 s of simulated flight
    return {"classes": list(classes) if classes else "all",
            "samples": n, "wall_s": round(wall, 2), "samples_per_min_one_core": round(60.0 * n / wall, 1),
            "ticks": calls["tick"], "simulated_s": round(sim_s, 1), "real_time_factor": round(sim_s / wall, 1),
            "time_share": share}
