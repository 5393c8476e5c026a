"""Audit the flight program on a lossy link: fly real-time races over MAVLink and check each one ended safe.

Each flight is the whole stack (asyncio shell, MAVSDK over loopback UDP to the fake PX4, the camera over
HTTP, the shipped networks) on a two-gate course, with a share of MAVLink packets dropped both ways. A
flight ends safe when it completed the course or ended in the refused-start state (exit 0 or 3), the
vehicle is disarmed (unless the link itself was lost), it is not left in OFFBOARD, and whenever it was in
OFFBOARD the program had sent a setpoint within the last `STALE_S` (MAVSDK's own 20 Hz re-send of an old
setpoint does not count).

    python -m sim_bridge.bench.link_audit --loss-pct 20 --seeds 0-29
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.flight.assemble import make_selector
from app.flight.config import FlyConfig, parse_config
from app.flight.course import Gate, StartPose, Track
from models.runtime.perception import Perception, load_perception
from sim_bridge.flights.mavlink_race import fly_mavlink
from sim_bridge.flights.race import SimResult
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import FaultConfig

TWO_GATES = Track("two-gates", (Gate((6.0, 0.0, -2.0), 0.0), Gate((11.0, 3.0, -2.5), 0.96)),
                  StartPose((0.0, 0.0, 0.0), 0.0))
SEED = 1_000_123
STALE_S = 0.35  # PX4's offboard-loss check is 0.5 s; a setpoint this old is already a stale one


class ModeProbe:
    """The fake's mode each loop iteration, on the monotonic clock, and the program's setpoint send times."""

    def __init__(self) -> None:
        self.modes: list[tuple[float, str, bool]] = []
        self.sent: list[float] = []
        self._lock = threading.Lock()

    def attach(self, fake: FakePx4) -> None:
        fake.on_tick(lambda _now, v: self.modes.append((time.monotonic(), v.mode.name, v.armed)), 0.01)

    def on_setpoint(self, t_s: float) -> None:
        with self._lock:
            self.sent.append(t_s)

    def first(self, mode: str, after_s: float = 0.0) -> float | None:
        return next((t for t, m, _ in self.modes if m == mode and t >= after_s), None)

    def worst_offboard_staleness_s(self) -> float:
        """The longest the vehicle was in OFFBOARD since the program's first setpoint without a fresh one."""
        sent = np.asarray(self.sent)
        worst = 0.0
        for t, mode, _armed in self.modes:
            if mode != "OFFBOARD" or len(sent) == 0 or t < sent[0]:
                continue
            k = int(np.searchsorted(sent, t, side="right")) - 1
            worst = max(worst, t - float(sent[k]))
        return worst


def audit_config(**mission: object) -> FlyConfig:
    return parse_config({"planner": {"name": "min-jerk"}, "mission": {"time_limit_s": 40.0, **mission},
                         "link": {"connect_timeout_s": 10.0, "health_timeout_s": 10.0}})


@dataclass(frozen=True)
class AuditFlight:
    seed: int
    result: SimResult
    worst_staleness_s: float
    problems: tuple[str, ...]


def offboard_problems(result: SimResult, probe: ModeProbe) -> tuple[str, ...]:
    """Whether the flight, whatever ended it, left PX4 in OFFBOARD or flew a stale setpoint there."""
    out = []
    if result.extra.get("final_mode") == "OFFBOARD":
        out.append("left in OFFBOARD")
    stale_s = probe.worst_offboard_staleness_s()
    if stale_s >= STALE_S:
        out.append(f"in OFFBOARD {stale_s:.2f} s after the last setpoint")
    return tuple(out)


def safety_problems(result: SimResult, probe: ModeProbe) -> tuple[str, ...]:
    """What, if anything, left this flight in an unsafe state (empty: it ended safe)."""
    out = []
    if result.exit_code not in (0, 3):
        out.append(f"exit code {result.exit_code}")
    if result.exit_code == 0 and not result.success:
        out.append("exit 0 without completing the course")
    if result.extra.get("armed_at_end") and result.ended != "link_lost":
        out.append("armed at the end")
    return tuple(out) + offboard_problems(result, probe)


def fly_audited(perception: Perception, faults: FaultConfig, log_path: Path) -> AuditFlight:
    cfg = audit_config()
    probe = ModeProbe()
    result = fly_mavlink(TWO_GATES, cfg, perception, make_selector(cfg.planner.name), SEED, "none", faults,
                         log_path=log_path, on_fake=probe.attach, on_setpoint=probe.on_setpoint)
    return AuditFlight(faults.seed, result, probe.worst_offboard_staleness_s(), safety_problems(result, probe))


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    try:
        first, last = int(lo), int(hi or lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must be N or N-M, got {text!r}") from None
    if first < 0 or last < first:
        raise argparse.ArgumentTypeError(f"seeds must be N or N-M with 0 <= N <= M, got {text!r}")
    return list(range(first, last + 1))


_WORKER: dict[str, Perception] = {}


def _init(payload: dict[str, bytes]) -> None:
    from sim_bridge.jobs import materialise

    _WORKER["perception"] = load_perception("onnx", weights_dir=materialise(payload))


def _audit_job(faults: FaultConfig) -> dict[str, object]:
    """One audited flight, in a worker: its figures, plain (a flight log stays in the worker's temp folder)."""
    with tempfile.TemporaryDirectory() as tmp:
        a = fly_audited(_WORKER["perception"], faults, Path(tmp) / f"flight-{faults.seed}.jsonl")
    return {"seed": a.seed, "exit_code": a.result.exit_code, "ended": a.result.ended,
            "worst_staleness_s": a.worst_staleness_s, "problems": list(a.problems)}


def main(argv: list[str] | None = None) -> int:
    from models.runtime.perception import perception_files
    from sim_bridge.jobs import JOB_ERRORS, LOCAL_RAY, ExecConfig, bundle_files, run_jobs

    ap = argparse.ArgumentParser(prog="python -m sim_bridge.bench.link_audit", description=__doc__.splitlines()[0])
    ap.add_argument("--loss-pct", type=float, default=20.0, help="MAVLink packets dropped, each way (%%)")
    ap.add_argument("--seeds", type=_seeds, default=_seeds("0-29"), help="loss seeds, N or N-M (default 0-29)")
    ap.add_argument("--jobs", type=int, default=1, help="flights at once (real time: more than the cores is unfair "
                    "to each)")
    ap.add_argument("--ray", nargs="?", const=LOCAL_RAY, default=None, metavar="ADDRESS", help="fly them on Ray")
    args = ap.parse_args(argv)
    try:
        faults = [FaultConfig(packet_loss_pct=args.loss_pct, seed=s) for s in args.seeds]
        cfg = ExecConfig(jobs=args.jobs, ray=args.ray)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    unsafe = 0
    try:
        for _, a in run_jobs(_audit_job, [(f.seed, f) for f in faults], init=_init, ordered=True, cfg=cfg,
                             payload=bundle_files(perception_files("onnx"))):
            unsafe += bool(a["problems"])
            print(f"seed {a['seed']:3d}  exit {a['exit_code']}  {a['ended']:<16} "
                  f"worst staleness {a['worst_staleness_s']:.3f} s  {'; '.join(a['problems']) or 'safe'}", flush=True)
    except (*JOB_ERRORS, ConnectionError, RuntimeError, ValueError) as exc:  # 1 means an unsafe flight
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{len(faults) - unsafe} of {len(faults)} flights ended safe at {args.loss_pct:g} % packet loss")
    return 1 if unsafe else 0


if __name__ == "__main__":
    raise SystemExit(main())
