"""`uds bench planner`: planning cost per tick for every strategy (µs) and the 17 features, and the
label-generation throughput (`uds data planner` samples per minute on one core, one short flight with the
shipped perception).

Planning inputs are fixed-seed random states 2–8 m before a gate at up to 3 m/s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from app.core.features import features
from app.core.frames import euler_to_rot
from app.core.planners import KinematicState, Strategy, plan
from app.core.results import Result


@dataclass(frozen=True)
class Timing(Result):
    median_us: float
    p99_us: float
    n: int


@dataclass(frozen=True)
class LabelThroughput(Result):
    """One behaviour flight labelled on one core, and where its time went (shares of `wall_s`)."""

    classes: tuple[str, ...] | str  # the classes rolled out, or "all"
    samples: int
    wall_s: float
    samples_per_min_one_core: float
    ticks: int
    simulated_s: float
    real_time_factor: float
    time_share: dict[str, float]


@dataclass(frozen=True)
class PlannerBench(Result):
    plan_per_tick: dict[str, Timing]  # by strategy
    features_us: Timing
    labels: LabelThroughput | None = None
    labels_two_classes: LabelThroughput | None = None
    labels_error: str | None = None  # why the label figures are missing (no shipped weights)


def _states(n: int) -> list[tuple[KinematicState, np.ndarray, float]]:
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        gate = np.array([rng.uniform(2, 8), rng.uniform(-2, 2), -rng.uniform(1.5, 3.0)])
        st = KinematicState(np.array([0.0, 0.0, -2.0]), rng.uniform(-1, 1, 3) * [3, 1, 0.5], rng.normal(0, 1, 3))
        out.append((st, gate, float(rng.uniform(-0.5, 0.5))))
    return out


def _time_us(fn: Any, items: list[Any], seconds: float) -> Timing:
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
    return Timing(round(float(np.median(a)), 1), round(float(np.percentile(a, 99)), 1), len(a))


def planning_figures(seconds: float = 1.0) -> PlannerBench:
    states = _states(64)
    per_tick = {strategy.value: _time_us(lambda it, s=strategy: plan(s, it[0], it[1], it[2]), states, seconds)
                for strategy in Strategy}
    rot = euler_to_rot(0.05, -0.1, 0.3)
    feats = _time_us(lambda it: features(it[0].pos_ned_m, rot, it[0].vel_ned_m_s, np.zeros(3), it[1], it[2],
                                         (0.1, 0.01, 0.01, 0.05)), states, seconds)
    return PlannerBench(per_tick, feats)


def print_bench(result: PlannerBench) -> None:
    print("planning cost per 15 Hz tick (plan() from the commanded state through the gate):")
    for name, v in result.plan_per_tick.items():
        print(f"  {name:14s} median {v.median_us:8.1f} µs   p99 {v.p99_us:8.1f} µs")
    print(f"17 features: median {result.features_us.median_us} µs")
    if result.labels_error is not None:
        print(f"label generation: {result.labels_error}")
    lab = result.labels
    if lab is not None:
        print(f"label generation: {lab.samples} samples in {lab.wall_s} s = "
              f"{lab.samples_per_min_one_core} samples/min on one core")
        print(f"  simulator during labelling: {lab.real_time_factor}x real time; time spent: "
              + ", ".join(f"{k} {100 * v:.0f} %" for k, v in lab.time_share.items()))
    two = result.labels_two_classes
    if two is not None:
        print(f"label generation, only {' and '.join(two.classes)} rolled out: {two.samples} samples in "
              f"{two.wall_s} s = {two.samples_per_min_one_core} samples/min on one core")


def run_bench_planner(seconds: float = 1.0, label_flight_s: float = 8.0) -> PlannerBench:
    result = planning_figures(seconds)
    try:
        # The shipped recipe chooses between two classes; labelling only those rolls out 2 of the 5.
        return replace(result, labels=label_throughput(label_flight_s),
                       labels_two_classes=label_throughput(label_flight_s, ("min-acc", "min-jerk")))
    except Exception as exc:  # noqa: BLE001 - no shipped weights on a fresh checkout is a figure, not a crash
        return replace(result, labels_error=f"{type(exc).__name__}: {exc}")


def label_throughput(flight_s: float, classes: tuple[str, ...] | None = None) -> LabelThroughput:
    """Labels per minute on one core for one behaviour flight, and where its time went: the camera (render +
    disturbances), perception (DroNet + CovNet), physics (vehicle, controller, referee), the snapshot copies,
    the pipeline's own tick (perception excluded), and the rest (planning inside the tick is in `pipeline`).
    `classes`: roll out only these (`uds data planner --classes`)."""
    import app.core.pipeline as pipeline_mod
    from models.runtime.perception import Perception, load_perception
    from models.training.planner_data import PlannerDataConfig, flight_samples
    from sim_bridge.world.camera_sim import SimCamera
    from sim_bridge.world.lockstep_loop import LockstepFlight
    from sim_bridge.world.vehicle import SimVehicle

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
    return LabelThroughput(classes=tuple(classes) if classes else "all", samples=n, wall_s=round(wall, 2),
                           samples_per_min_one_core=round(60.0 * n / wall, 1), ticks=calls["tick"],
                           simulated_s=round(sim_s, 1), real_time_factor=round(sim_s / wall, 1), time_share=share)
