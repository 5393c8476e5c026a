"""The `uds` command line. Argument parsing lives here only; each command calls a `run(...)`.

Every command that produces a result writes it as JSON: `--out DIR` writes
DIR/result.json and `--json` prints it as the last line of stdout. User
mistakes give one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from app.cli_util import UserError, emit
from app.planners import SELECTORS

PLANNERS = SELECTORS + ("oracle",)  # the oracle branches the simulator: benchmarks only
# `scripted` is the simulator's demo pilot (it knows the true gates), not UDS.
PILOTS = ("scripted",) + PLANNERS
NOISE = ("none", "paper", "heavy")


def not_yet(what: str, why: str) -> Callable[[argparse.Namespace], int]:
    def run(_args: argparse.Namespace) -> int:
        print(f"uds {what}: not yet implemented ({why})", file=sys.stderr)
        return 2

    return run


def _cmd_sim(args: argparse.Namespace) -> int:
    if args.planner != "scripted" and args.transport == "mavlink":
        return _sim_mavlink(args)
    if args.planner != "scripted":
        from models.perception import load_perception
        from sim_bridge.lockstep_runner import RunConfig, run_lockstep
        from sim_bridge.tracks import load_track

        course = load_track(args.track)
        perception = load_perception(args.perception_backend, weights_dir=args.weights)
        result = run_lockstep(course, args.planner, perception,
                              RunConfig(seed=args.seed, noise=args.noise, use_filter=not args.no_filter),
                              verbose=not args.quiet, switcher_path=args.switcher or _weights_switcher(args))
        result.pop("trace", None)  # per-tick, for the benchmark's plots; the flight log has it all
        emit(result, args)
        return 0 if result["success"] else 1
    from sim_bridge.demo import run_demo

    result = run_demo(track=args.track, seed=args.seed, noise=args.noise, transport=args.transport,
                      verbose=not args.quiet)
    emit(result, args)
    return 0 if result["success"] else 1


def _cmd_fly(args: argparse.Namespace) -> int:
    from app.config import load_config, with_overrides
    from app.fly import run_fly

    cfg = with_overrides(load_config(args.config), link=args.link, camera=args.camera, weights=args.weights,
                         log_dir=args.log_dir, record=args.record)
    result, log_path = run_fly(cfg)
    line = f"uds fly: {result.phase}, {result.reason or 'no reason'}"
    print(line + (f": {result.detail}" if result.detail else "") + f" (log {log_path})", file=sys.stderr)
    return result.exit_code


def _sim_mavlink(args: argparse.Namespace) -> int:
    """The whole flight program in real time against the fake PX4 (MAVSDK, the MJPEG camera)."""
    if args.planner == "oracle":
        raise UserError("--planner oracle branches the simulator; it flies --transport lockstep only")
    from models.perception import load_perception
    from sim_bridge.lockstep_runner import RunConfig, flight_config, make_selector
    from sim_bridge.mavlink_race import fly_mavlink
    from sim_bridge.tracks import load_track

    course = load_track(args.track)
    perception = load_perception(args.perception_backend, weights_dir=args.weights)
    selector = make_selector(args.planner, args.switcher or _weights_switcher(args))
    cfg = flight_config(args.planner, RunConfig(seed=args.seed, noise=args.noise, use_filter=not args.no_filter))
    log_path = Path(args.out) / "flight.jsonl" if args.out else None
    result = fly_mavlink(course, cfg, perception, selector, args.seed, args.noise, log_path=log_path,
                         verbose=not args.quiet).to_json()
    result.update({"planner": args.planner, "seed": args.seed, "noise": args.noise, "track": course.name,
                   "transport": "mavlink"})
    emit(result, args)
    return 0 if result["success"] else 1


def _param_assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name.strip() or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with a finite number, got {text[:40]!r}")
    return name.strip(), number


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
        freeze_mode=args.freeze_mode,
        takeover_at_s=args.takeover_at,
        no_auto_disarm=args.no_auto_disarm,
        seed=args.seed,
    )
    return run_sitl(track=args.track, seed=args.seed, mavlink_url=args.mavlink, noise=args.noise,
                    faults=faults, camera_port=args.camera_port, camera_factory=start_streamed_camera,
                    params=dict(args.param))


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
            print(json.dumps({k: v for k, v in rresult.items() if k not in ("runs", "traces")}))
        print(f"uds bench race: {len(rresult['runs'])} flights in {rresult['wall_time_s']} s", file=sys.stderr)
        return 0
    if args.what == "planner":
        from models.training.bench_labels import run_bench_planner
        from sim_bridge.bench_planner import print_bench as print_planner

        presult = run_bench_planner(seconds=args.seconds)
        print_planner(presult)
        emit(presult, args)
        return 0
    if args.what == "runtime":
        from sim_bridge.bench_runtime import print_bench as print_runtime
        from sim_bridge.bench_runtime import run_bench_runtime

        rt = run_bench_runtime(track=args.track, noise=args.noise, planner=args.planner)
        print_runtime(rt)
        emit(rt, args)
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


def _weights_switcher(args: argparse.Namespace) -> str | None:
    """`--weights DIR`: the switcher in DIR (uds/threshold only); None: the shipped one."""
    if args.weights is None or args.planner not in ("uds", "uds-dwell", "uds-hyst", "threshold"):
        return None
    from models.switcher import default_switcher_path

    return str(default_switcher_path(args.weights))


# ---------------------------------------------------------------------------- argument validators
# Command-line values cross a boundary: each is checked where it is parsed (finite, in range), so a bad
# value is one line on stderr and exit code 2, before anything starts.

MAX_SEED = 2**64 - 1


def _int_in(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text[:40]!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is out of range {lo}..{hi}")
        return value

    return parse


def _float_in(lo: float, hi: float, above: bool = False) -> Callable[[str], float]:
    """A finite number in [lo, hi] (in (lo, hi] with above=True); NaN and inf are refused."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text[:40]!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text[:40]!r}")
        if not (lo < value if above else lo <= value) or value > hi:
            raise argparse.ArgumentTypeError(f"{value:g} is out of range {'(' if above else '['}{lo:g}, {hi:g}]")
        return value

    return parse


class _Parser(argparse.ArgumentParser):
    """Usage mistakes are one line on stderr and exit code 2, like every other user error (-h shows usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="uds", description="Uncertainty-driven planner switching for drone racing")
    sub = p.add_subparsers(dest="command", required=True)

    def outputs(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--out", metavar="DIR", help="write DIR/result.json")
        sp.add_argument("--json", action="store_true", help="print the result JSON as the last line")

    s = sub.add_parser("sim", help="one race in the simulator")
    s.add_argument("--planner", choices=PILOTS, default="scripted")
    s.add_argument("--track", default="paper", help="built-in name (paper, random:SEED) or a .json/.toml file")
    s.add_argument("--seed", type=_int_in(0, MAX_SEED), default=1_000_000)
    s.add_argument("--noise", choices=NOISE, default="paper")
    s.add_argument("--transport", choices=("lockstep", "mavlink"), default="lockstep")
    s.add_argument("--perception-backend", choices=("onnx", "torch"), default="onnx")
    s.add_argument("--weights", metavar="DIR", default=None,
                   help="learned planners: dronet, covnet (.onnx or .pt by backend) and switcher.npz from DIR "
                        "(default: the shipped weights)")
    s.add_argument("--no-filter", action="store_true", help="plan on DroNet's raw gate estimate (no Kalman filter)")
    s.add_argument("--switcher", default=None, help="uds/threshold: switcher checkpoint (default: the shipped one)")
    s.add_argument("--quiet", action="store_true")
    outputs(s)
    s.set_defaults(func=_cmd_sim)

    t = sub.add_parser("sitl", help="the fake PX4 standalone, for any MAVLink client; runs until SIGINT/SIGTERM")
    t.add_argument("--mavlink", default="udpout://127.0.0.1:14540",
                   help="udpout://HOST:PORT (send to a listening client) or udpin://IP:PORT (listen)")
    t.add_argument("--track", default="paper")
    t.add_argument("--seed", type=_int_in(0, MAX_SEED), default=1_000_000)
    t.add_argument("--noise", default="paper", help="disturbance preset: none, paper, heavy")
    t.add_argument("--camera-port", type=_int_in(-1, 65535), default=8554,
                   help="MJPEG camera stream port (0: ephemeral, -1: off)")
    t.add_argument("--packet-loss", type=_float_in(0.0, 100.0), default=0.0, metavar="PCT")
    t.add_argument("--latency-ms", type=_float_in(0.0, 60_000.0), default=0.0)
    t.add_argument("--link-drop-at", type=_float_in(0.0, 1e6), default=None, metavar="S",
                   help="drop the link at S seconds")
    t.add_argument("--link-drop-s", type=_float_in(0.0, 1e6), default=0.0, metavar="N", help="for N seconds")
    t.add_argument("--reject-commands", action="store_true", help="deny every COMMAND_LONG")
    t.add_argument("--freeze-telemetry-at", type=_float_in(0.0, 1e6), default=None, metavar="S",
                   help="from S seconds the state messages repeat the values of that moment")
    t.add_argument("--freeze-mode", choices=("stale", "stamped", "silent"), default="stale",
                   help="stale: fresh timestamps (default); stamped: timestamps frozen too; silent: none sent")
    t.add_argument("--no-auto-disarm", action="store_true", help="stay armed on the ground after landing")
    t.add_argument("--param", type=_param_assignment, action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter before serving, e.g. COM_OF_LOSS_T=60 (repeatable)")
    t.add_argument("--takeover-at", type=_float_in(0.0, 1e6), default=None, metavar="S",
                   help="the pilot switches to position control (POSCTL) at S seconds")
    t.set_defaults(func=_cmd_sitl)

    b = sub.add_parser("bench", help="benchmarks that print figures")
    b.add_argument("what", choices=("sim", "perception", "planner", "race", "runtime"))
    b.add_argument("--seconds", type=_float_in(0.0, 3600.0, above=True), default=3.0,
                   help="duration of each timed section")
    b.add_argument("--flights", type=_int_in(1, 100_000), default=40)
    b.add_argument("--planners", default=",".join(PLANNERS))
    b.add_argument("--planner", choices=[p for p in PLANNERS if p != "oracle"], default="uds",
                   help="runtime: the planner the timed flight uses")
    b.add_argument("--track", default="paper", help="runtime: the course of the timed flight")
    b.add_argument("--seed0", type=_int_in(0, MAX_SEED - 100_000), default=1_000_000)
    b.add_argument("--jobs", type=_int_in(1, 256), default=2)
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
    d.set_defaults(func=not_yet("dry-run", "nothing is read or written"))

    f = sub.add_parser("fly", help="the real flight (what systemd runs)",
                       description="Fly the configured course. Exit 0: landed and disarmed under its own control "
                                   "(course done, or SIGTERM/SIGINT); 2: bad input or config; 3: a fault ended "
                                   "the flight (link lost, pilot took over, offboard refused, ...).")
    f.add_argument("--config", required=True, help="the flight config (TOML), e.g. systemd/uds.toml")
    f.add_argument("--link", default=None, help="MAVSDK URL, overrides [link] url (serial:///dev/ttyTHS1:921600, "
                                                "udpin://0.0.0.0:14540)")
    f.add_argument("--camera", default=None, help="camera source, overrides [camera] source")
    f.add_argument("--weights", default=None, metavar="DIR", help="model folder, overrides [models] weights")
    f.add_argument("--log-dir", default=None, metavar="DIR", help="flight-log folder, overrides [log] dir")
    f.add_argument("--record", action="store_true", default=None, help="also record the camera frames (MP4)")
    f.set_defaults(func=_cmd_fly)

    from models.training.cli import add_model_commands

    add_model_commands(sub, outputs)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from app.camera import CameraError

    try:
        return int(args.func(args))
    except (UserError, ValueError, OSError, CameraError) as exc:  # track, config and model errors are ValueErrors
        print(f"uds {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
