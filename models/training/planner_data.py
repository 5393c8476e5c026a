"""`uds data planner`: switcher labels by branching the lock-step simulator (paper §III-B).

One flight per seed (planner seeds 900,000–989,999: disjoint from every perception seed, from the validation
races and from the benchmark's): course `random_track(seed)`, disturbance preset none / paper / heavy with
probability 1/3 each, the organisers' approximate gates as the prior. The flight is the lock-step race
(`sim_bridge.flights.race.fly_lockstep`: the flight program on the simulator's clock, reading telemetry as PX4 reports
it), flown by a behaviour policy with the learned perception in the loop: by default it draws one of the 5
switcher classes at random and keeps it for 1–6 decision windows (so the snapshots cover the states every
strategy leads to, sustained fast flight included); with `behaviour` set, a trained switcher flies (on-policy
data, as in DAgger) and a random class takes over for 1–2 windows with probability `epsilon`, so its mistakes
are visited and labelled too.

Every `DECISION_TICKS` ticks while the pipeline is tracking a gate, the flight is paused and branched
(`sim_bridge.flights.branching`): each of the 5 strategies is rolled forward from the same snapshot, with the same
noise and the same perception, to the target gate (or through `gates_ahead` gates) (+ `EXIT_S`) or the
horizon, and costed by the paper's
L (+ CRASH_PENALTY on a crash or miss). The label is the cheapest strategy; the 17 features are the
pipeline's at the snapshot (what the switcher sees at run time). Rows keep the flight seed, so splits can be
made by flight. A snapshot whose 5 costs tie exactly is dropped: one tick before the commit distance every
class flies the committed trajectory, and argmin would label it `min-vel` (the first class) for no reason.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.features import CRASH_PENALTY, N_FEATURES
from app.core.pipeline import FixedSelector, Selector, TickReason
from app.core.planners import SWITCHER_CLASSES, Strategy
from app.flight.flight_log import FlightLog
from models.runtime.perception import Perception
from models.training.results import PlannerData
from sim_bridge.flights.branching import DECISION_TICKS, HORIZON_S, RolloutOutcome, rollout_costs
from sim_bridge.flights.lockstep_runner import RunConfig, flight_config
from sim_bridge.flights.race import fly_lockstep
from sim_bridge.jobs import JOBS_DIR, ExecConfig, JobStore, bundle_files, files_sha256, materialise, run_jobs, save_npz
from sim_bridge.world.disturbances import PRESETS
from sim_bridge.world.lockstep_loop import LockstepFlight
from sim_bridge.world.tracks import random_track

PLANNER_SEED0 = 900_000
PLANNER_SEED_END = 990_000  # 990,000–999,999: validation races; from 1,000,000: the benchmark
FLIGHT_LIMIT_S = 60.0
DATA_VERSION = 1


@dataclass(frozen=True)
class PlannerDataConfig:
    flights: int
    seed0: int = PLANNER_SEED0
    decision_ticks: int = DECISION_TICKS
    horizon_s: float = HORIZON_S
    use_filter: bool = True
    flight_limit_s: float = FLIGHT_LIMIT_S
    realizations: int = 1  # sensor-noise draws per strategy; > 1 labels by the mean cost (risk-aware)
    behaviour: str | None = None  # a switcher file: fly it (on-policy data, DAgger); None: random strategies
    epsilon: float = 0.25  # with a behaviour switcher: the share of decision windows flown by a random strategy
    classes: tuple[str, ...] | None = None  # roll out (label) only these classes; the others are NaN
    gates_ahead: int = 1  # a rollout ends after this many gate passes: 2 charges the next approach too

    def __post_init__(self) -> None:
        if self.flights < 1:
            raise ValueError("flights must be ≥ 1")
        if not (PLANNER_SEED0 <= self.seed0 and self.seed0 + self.flights <= PLANNER_SEED_END):
            raise ValueError(f"planner seeds must lie in [{PLANNER_SEED0}, {PLANNER_SEED_END})")
        if self.gates_ahead < 1:
            raise ValueError("gates_ahead must be ≥ 1")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError("epsilon must lie in [0, 1]")
        names = [c.value for c in SWITCHER_CLASSES]
        if self.classes is not None and (not self.classes or any(c not in names for c in self.classes)):
            raise ValueError(f"label classes must be some of {', '.join(names)}, got {self.classes!r}")

    @property
    def strategies(self) -> tuple[Strategy, ...] | None:
        return None if self.classes is None else tuple(s for s in SWITCHER_CLASSES if s.value in self.classes)


_WORKER: dict[str, Any] = {}


def _init(weights_dir: str | Path | None) -> None:
    import cv2

    from models.runtime.perception import load_perception

    cv2.setNumThreads(1)
    _WORKER["perception"] = load_perception("onnx", weights_dir=weights_dir, threads=1)


def _behaviour_name(cfg: PlannerDataConfig) -> str:
    """The behaviour switcher's name in the bundle: its suffix kept (the loader goes by it)."""
    return "behaviour" + "".join(Path(cfg.behaviour or "x.npz").suffixes)


def job_payload(cfg: PlannerDataConfig, weights_dir: str | None = None) -> dict[str, Any]:
    """What every worker needs, read once here: the networks, their novelty statistics, the behaviour switcher."""
    from models.runtime.perception import perception_files

    files = bundle_files({**perception_files("onnx", weights_dir), _behaviour_name(cfg): cfg.behaviour})
    return {"files": files, "cfg": cfg}


def _behaviour_selector(cfg: PlannerDataConfig) -> Selector | None:
    if cfg.behaviour is None:
        return None
    from models.runtime.switcher import SwitcherSelector, load_switcher

    return SwitcherSelector(load_switcher(cfg.behaviour)[0])


def flight_samples(seed: int, perception: Perception, cfg: PlannerDataConfig) -> dict[str, NDArray[Any]]:
    learned = _behaviour_selector(cfg)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
    preset = PRESETS[int(rng.integers(len(PRESETS)))]
    track = random_track(seed)
    feats, costs, outcomes, ts, arrival, crash, dist = [], [], [], [], [], [], []
    behaviour_p = np.array([0.22, 0.22, 0.22, 0.22, 0.12])
    hold = [0]

    def window(flight: LockstepFlight) -> None:
        """At each decision: label the state (branch every class), then choose the next window's strategy."""
        out, sim = flight.core.last_output, flight.sim
        if out is not None and out.reason is TickReason.TRACK and sim.vehicle.gates_passed < len(track.gates):
            b = rollout_costs(flight, cfg.horizon_s, realizations=cfg.realizations, classes=cfg.strategies,
                              gates_ahead=cfg.gates_ahead)
            c = b.costs
            # A snapshot one tick before the commit distance flies the committed trajectory whatever the
            # class: all the costs tie and the label says nothing, so it is dropped.
            rolled = c[np.isfinite(c)]
            if rolled.size and float(np.ptp(rolled)) > 1e-9 * max(1.0, float(np.max(np.abs(rolled)))):
                feats.append(out.features.astype(np.float32))
                costs.append(c)
                outcomes.append([x.code for x in b.outcomes])
                ts.append(sim.t_s)
                arrival.append(b.arrival_s)
                crash.append(b.crash_frac)
                dist.append(b.dist_m)
        if hold[0] <= 0:
            # Random: a strategy kept 1–6 windows, so sustained fast flight is sampled too. On-policy: the
            # switcher flies, and a random strategy takes 1–2 windows with probability epsilon, so the states
            # its mistakes lead to are labelled too.
            if learned is None or rng.random() < cfg.epsilon:
                flight.core.pipeline.selector = FixedSelector(
                    SWITCHER_CLASSES[int(rng.choice(len(SWITCHER_CLASSES), p=behaviour_p))])
                hold[0] = int(rng.integers(1, 7 if learned is None else 3))
            else:
                flight.core.pipeline.selector, hold[0] = learned, 1
        hold[0] -= 1

    run = RunConfig(seed=seed, noise=preset, use_filter=cfg.use_filter, time_limit_s=cfg.flight_limit_s)
    fly_lockstep(track, flight_config("min-vel", run), perception, FixedSelector(Strategy.MIN_VEL), seed, preset,
                 log=FlightLog(None, discard=True), stop_at_landing=True, window_ticks=cfg.decision_ticks,
                 on_window=window)
    n = len(feats)
    return {"seed": np.full(n, seed, np.int32), "t_s": np.asarray(ts, np.float32).reshape(n),
            "features": np.asarray(feats, np.float32).reshape(n, N_FEATURES),
            "costs": np.asarray(costs, np.float64).reshape(n, len(SWITCHER_CLASSES)),
            "outcomes": np.asarray(outcomes, np.int8).reshape(n, len(SWITCHER_CLASSES)),
            "preset": np.full(n, PRESETS.index(preset), np.int8),
            "arrival_s": np.asarray(arrival, np.float64).reshape(n, len(SWITCHER_CLASSES)),
            "crash_frac": np.asarray(crash, np.float64).reshape(n, len(SWITCHER_CLASSES)),
            "dist_m": np.asarray(dist, np.float64).reshape(n, len(SWITCHER_CLASSES))}


def _job(seed: int) -> dict[str, NDArray[Any]]:
    return flight_samples(seed, _WORKER["perception"], _WORKER["cfg"])


def _init_job(payload: dict[str, Any]) -> None:
    """Once per worker: the networks from the bytes the driver sent (they travel once, not per flight)."""

    folder = materialise(payload["files"])
    _init(folder)
    cfg: PlannerDataConfig = payload["cfg"]
    _WORKER["cfg"] = cfg if cfg.behaviour is None else replace(cfg, behaviour=str(folder / _behaviour_name(cfg)))


def _write(out_dir: Path, cfg: PlannerDataConfig, parts: dict[int, dict[str, NDArray[Any]]], wall: float,
           complete: bool, files_sha: dict[str, str]) -> PlannerData:
    seeds = sorted(parts)
    keys = ("seed", "t_s", "features", "costs", "outcomes", "preset", "arrival_s", "crash_frac", "dist_m")
    data = {k: np.concatenate([parts[s][k] for s in seeds]) for k in keys}
    labels = np.argmin(np.where(np.isnan(data["costs"]), np.inf, data["costs"]), axis=1).astype(np.int8)
    rolled = [cfg.classes is None or s.value in cfg.classes for s in SWITCHER_CLASSES]
    counts = np.bincount(labels, minlength=len(SWITCHER_CLASSES))
    names = [s.value for s in SWITCHER_CLASSES]
    meta = PlannerData(
        version=DATA_VERSION, config=asdict(cfg), complete=complete, samples=int(len(labels)), flights=len(seeds),
        flight_seeds=tuple(int(s) for s in seeds), classes=tuple(names),
        class_counts={n: int(c) for n, c in zip(names, counts, strict=True)},
        class_share={n: round(float(c) / max(1, len(labels)), 4) for n, c in zip(names, counts, strict=True)},
        classes_labelled=tuple(n for n, r in zip(names, rolled, strict=True) if r),
        crash_share_per_class={n: round(float(np.mean(data["outcomes"][:, k] == RolloutOutcome.CRASH.code)), 4)
                               if len(labels) and rolled[k] else None for k, n in enumerate(names)},
        class_share_per_preset={PRESETS[p]: {n: round(float(np.mean(labels[data["preset"] == p] == k)), 4)
                                             for k, n in enumerate(names)}
                                for p in range(len(PRESETS)) if np.any(data["preset"] == p)},
        wall_time_s=round(wall, 1), samples_per_min=round(60.0 * len(labels) / max(wall, 1e-9), 1),
        crash_penalty=CRASH_PENALTY, horizon_s=cfg.horizon_s, files_sha256=files_sha)
    save_npz(out_dir / "samples.npz", labels=labels, **data)  # the same bytes wherever the flights ran
    (out_dir / "meta.json").write_text(json.dumps(meta.to_json(), indent=2) + "\n")
    return meta


def generate_planner_data(cfg: PlannerDataConfig, out_dir: Path, weights_dir: str | None = None,
                          progress: bool = True, flush_every: int = 20, jobs: ExecConfig | None = None,
                          fresh: bool = False) -> PlannerData:
    """Write out_dir/samples.npz and meta.json (class distribution, throughput). Each finished flight is kept
    in out_dir/.jobs, so a run stopped and started again (same settings) skips the flights it made;
    samples.npz is also flushed every few flights (meta `complete: false`, `flight_seeds` lists them)."""
    from tqdm import tqdm


    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    seeds = list(range(cfg.seed0, cfg.seed0 + cfg.flights))
    payload = job_payload(cfg, weights_dir)
    if fresh:
        shutil.rmtree(out_dir / JOBS_DIR, ignore_errors=True)
    settings = {k: v for k, v in asdict(cfg).items() if k not in ("flights", "seed0", "behaviour")}
    file_hashes = files_sha256(payload["files"])
    store = JobStore(out_dir / JOBS_DIR, {"what": "planner labels", "version": DATA_VERSION, **settings,
                                           "files_sha256": file_hashes})
    parts: dict[int, dict[str, NDArray[Any]]] = {}
    bar = tqdm(total=len(seeds), unit="flight", desc="planner labels", disable=not progress,
               mininterval=0.1 if sys.stderr.isatty() else 30.0)
    n = 0
    for key, rows in run_jobs(_job, [(f"seed-{s}", s) for s in seeds], init=_init_job, payload=payload,
                              cfg=jobs or ExecConfig(), store=store,
                              on_done=lambda done, _total: bar.update(done - bar.n)):
        parts[int(str(key).removeprefix("seed-"))] = rows
        n += len(rows["seed"])
        bar.set_postfix(samples=n)
        if len(parts) % flush_every == 0 and len(parts) < len(seeds):
            _write(out_dir, cfg, parts, time.perf_counter() - t0, complete=False, files_sha=file_hashes)
    bar.close()
    return _write(out_dir, cfg, parts, time.perf_counter() - t0, complete=True, files_sha=file_hashes)
