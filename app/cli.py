"""The `uds` command line (DESIGN §8). Argument parsing lives here only; each command calls a `run(...)`.

Every command that produces a result writes it as JSON: `--out DIR` writes
DIR/result.json and `--json` prints it as the last line of stdout. User
mistakes give one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from app.cli_util import UserError, emit

PLANNERS = ("uds", "min-vel", "min-acc", "min-jerk", "min-jerk-stop", "threshold", "ruckig", "oracle")
# Until the planners and the switcher exist (issue 4), `scripted` — a pilot that knows the true gates —
# is the only pilot that flies; it is a simulator demo, not UDS.
PILOTS = ("scripted",) + PLANNERS
NOISE = ("none", "paper", "heavy")


def not_yet(what: str, issue: str) -> Callable[[argparse.Namespace], int]:
    def run(_args: argparse.Namespace) -> int:
        print(f"uds {what}: not yet implemented ({issue})", file=sys.stderr)
        return 2

    return run


def _cmd_sim(args: argparse.Namespace) -> int:
    if args.planner != "scripted":
        if args.transport != "lockstep":
            print(f"uds sim --planner {args.planner} --transport {args.transport}: not yet implemented "
                  "(issue 4: the switcher; the MAVLink flight runtime is a later issue)", file=sys.stderr)
            return 2
        from models.perception import load_perception
        from sim_bridge.lockstep_runner import RunConfig, run_lockstep
        from sim_bridge.tracks import load_track

        course = load_track(args.track)
        perception = load_perception(args.perception_backend)
        result = run_lockstep(course, args.planner, perception,
                              RunConfig(seed=args.seed, noise=args.noise, use_filter=not args.no_filter),
                              verbose=not args.quiet, switcher_path=args.switcher)
        emit(result, args)
        return 0 if result["success"] else 1
    from sim_bridge.demo import run_demo

    result = run_demo(track=args.track, seed=args.seed, noise=args.noise, transport=args.transport,
                      verbose=not args.quiet)
    emit(result, args)
    return 0 if result["success"] else 1


def _cmd_sitl(args: argparse.Namespace) -> int:
    from sim_bridge.camera_sim import start_streamed_camera
    from sim_bridge.fake_px4 import FaultConfig, run_sitl

    faults = FaultConfig(
        packet_loss_pct=args.packet_loss,
        latency_ms=args.latency_ms,
        link_drop_at_s=args.link_drop_at,
        link_drop_s=args.link_drop_s,
        reject_commands=args.reject_commands,
        freeze_telemetry_at_s=args.freeze_telemetry_at,
        seed=args.seed,
    )
    return run_sitl(track=args.track, seed=args.seed, mavlink_url=args.mavlink, noise=args.noise,
                    faults=faults, camera_port=args.camera_port, camera_factory=start_streamed_camera)


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "race":
        from sim_bridge.bench_race import run_bench_race, table_md, write_outputs

        planners = [p for p in args.planners.split(",") if p]
        for p in planners:
            if p not in PLANNERS:
                raise UserError(f"unknown planner {p!r}; valid: {', '.join(PLANNERS)}")
        rresult = run_bench_race(args.flights, planners, seed0=args.seed0, noise=args.noise, jobs=args.jobs,
                                 use_filter=not args.no_filter, progress=not args.quiet,
                                 switcher=args.switcher)
        print(table_md(rresult), end="", flush=True)
        if args.out:
            write_outputs(rresult, Path(args.out))
        if args.json:
            print(json.dumps({k: v for k, v in rresult.items() if k != "runs"}))
        return 0
    if args.what == "planner":
        from models.training.bench_labels import run_bench_planner
        from sim_bridge.bench_planner import print_bench as print_planner

        presult = run_bench_planner(seconds=args.seconds)
        print_planner(presult)
        emit(presult, args)
        return 0
    if args.what == "perception":
        from models.training.bench_perception import print_bench, run_bench_perception

        result = run_bench_perception(seconds=args.seconds)
        print_bench(result)
        emit(result, args)
        return 0
    from sim_bridge.bench import run_bench_sim

    result = run_bench_sim(seconds=args.seconds)
    emit(result, args)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uds", description="Uncertainty-driven planner switching for drone racing")
    sub = p.add_subparsers(dest="command", required=True)

    def outputs(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--out", metavar="DIR", help="write DIR/result.json")
        sp.add_argument("--json", action="store_true", help="print the result JSON as the last line")

    s = sub.add_parser("sim", help="one race in the simulator")
    s.add_argument("--planner", choices=PILOTS, default="scripted")
    s.add_argument("--track", default="paper", help="built-in name (paper, random:SEED) or a .json/.toml file")
    s.add_argument("--seed", type=int, default=1_000_000)
    s.add_argument("--noise", choices=NOISE, default="paper")
    s.add_argument("--transport", choices=("lockstep", "mavlink"), default="lockstep")
    s.add_argument("--perception-backend", choices=("onnx", "torch"), default="onnx")
    s.add_argument("--no-filter", action="store_true", help="plan on DroNet's raw gate estimate (no Kalman filter)")
    s.add_argument("--switcher", default=None, help="uds/threshold: switcher checkpoint (default: the shipped one)")
    s.add_argument("--quiet", action="store_true")
    outputs(s)
    s.set_defaults(func=_cmd_sim)

    t = sub.add_parser("sitl", help="the fake PX4 standalone, for any MAVLink client; runs until SIGINT/SIGTERM")
    t.add_argument("--mavlink", default="udpout://127.0.0.1:14540",
                   help="udpout://HOST:PORT (send to a listening client) or udpin://IP:PORT (listen)")
    t.add_argument("--track", default="paper")
    t.add_argument("--seed", type=int, default=1_000_000)
    t.add_argument("--noise", default="paper", help="disturbance preset: none, paper, heavy")
    t.add_argument("--camera-port", type=int, default=8554, help="MJPEG camera stream port (0: ephemeral, -1: off)")
    t.add_argument("--packet-loss", type=float, default=0.0, metavar="PCT")
    t.add_argument("--latency-ms", type=float, default=0.0)
    t.add_argument("--link-drop-at", type=float, default=None, metavar="S", help="drop the link at S seconds")
    t.add_argument("--link-drop-s", type=float, default=0.0, metavar="N", help="for N seconds")
    t.add_argument("--reject-commands", action="store_true", help="deny every COMMAND_LONG")
    t.add_argument("--freeze-telemetry-at", type=float, default=None, metavar="S")
    t.set_defaults(func=_cmd_sitl)

    b = sub.add_parser("bench", help="benchmarks that print figures")
    b.add_argument("what", choices=("sim", "perception", "planner", "race"))
    b.add_argument("--seconds", type=float, default=3.0, help="duration of each timed section")
    b.add_argument("--flights", type=int, default=40)
    b.add_argument("--planners", default=",".join(PLANNERS))
    b.add_argument("--seed0", type=int, default=1_000_000)
    b.add_argument("--jobs", type=int, default=2)
    b.add_argument("--noise", choices=NOISE, default="paper", help="race: disturbance preset")
    b.add_argument("--no-filter", action="store_true", help="race: plan on raw DroNet measurements")
    b.add_argument("--switcher", default=None, help="race: switcher checkpoint for uds/threshold (default: shipped)")
    b.add_argument("--quiet", action="store_true")
    outputs(b)
    b.set_defaults(func=_cmd_bench)

    d = sub.add_parser("dry-run", help="perception + switcher on a recorded video, no vehicle")
    d.add_argument("video")
    d.add_argument("--telemetry", metavar="CSV")
    outputs(d)
    d.set_defaults(func=not_yet("dry-run", "a later issue: needs perception and the switcher"))

    f = sub.add_parser("fly", help="the real flight (what systemd runs)")
    f.add_argument("--config", required=True)
    f.set_defaults(func=not_yet("fly", "a later issue: the flight runtime"))

    from models.training.cli import add_model_commands

    add_model_commands(sub, outputs)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sim_bridge.tracks import TrackError

    try:
        return int(args.func(args))
    except (UserError, TrackError, ValueError, OSError) as exc:
        print(f"uds {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
