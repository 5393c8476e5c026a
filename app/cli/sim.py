"""`uds sim` (one race in the simulator, lock-step or over MAVLink) and `uds sitl` (the fake PX4 alone)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from app.cli.common import (
    MAX_SEED,
    NOISE,
    PILOTS,
    UserError,
    check_style,
    emit,
    float_in,
    int_in,
    name_and_number,
    outputs,
    weights_switcher,
)


def _cmd_sim(args: argparse.Namespace) -> int:
    if args.record and args.planner == "scripted":
        raise UserError("--record records UDS's flight program; the scripted pilot is not it: choose --planner")
    check_style(args.style)
    if args.style != "classic" and (args.transport == "mavlink" or args.planner == "scripted"):
        raise UserError("--style: a UDS planner on --transport lockstep only")
    if args.planner != "scripted" and args.transport == "mavlink":
        return _sim_mavlink(args)
    if args.planner != "scripted":
        from models.runtime.perception import load_perception
        from sim_bridge.flights.lockstep_runner import RunConfig, run_lockstep
        from sim_bridge.world.tracks import load_track

        if args.record and args.planner == "oracle":
            raise UserError("--record: the oracle's branches are not one flight to replay; record another planner")
        course = load_track(args.track)
        perception = load_perception(args.perception_backend, weights_dir=args.weights)
        rec = Path(args.record) if args.record else None
        result = run_lockstep(course, args.planner, perception,
                              RunConfig(seed=args.seed, noise=args.noise, use_filter=not args.no_filter,
                                        style=args.style),
                              verbose=not args.quiet, switcher_path=args.switcher or weights_switcher(args),
                              log_path=None if rec is None else str(rec / "flight.jsonl"),
                              record_dir=None if rec is None else rec / "flight.rec")
        emit(result, args)
        return 0 if result.success else 1
    from sim_bridge.flights.demo import run_demo

    demo = run_demo(track=args.track, seed=args.seed, noise=args.noise, transport=args.transport,
                    verbose=not args.quiet)
    emit(demo, args)
    return 0 if demo.success else 1


def _sim_mavlink(args: argparse.Namespace) -> int:
    """The whole flight program in real time against the fake PX4 (MAVSDK, the MJPEG camera)."""
    if args.planner == "oracle":
        raise UserError("--planner oracle branches the simulator; it flies --transport lockstep only")
    from models.runtime.perception import load_perception
    from sim_bridge.flights.lockstep_runner import RunConfig, flight_config, make_selector
    from sim_bridge.flights.mavlink_race import fly_mavlink
    from sim_bridge.world.tracks import load_track

    course = load_track(args.track)
    perception = load_perception(args.perception_backend, weights_dir=args.weights)
    selector = make_selector(args.planner, args.switcher or weights_switcher(args))
    cfg = flight_config(args.planner, RunConfig(seed=args.seed, noise=args.noise, use_filter=not args.no_filter))
    log_path = Path(args.out) / "flight.jsonl" if args.out else None
    if args.record:  # the log and its recording folder beside it: DIR/flight.jsonl, DIR/flight.rec
        log_path = Path(args.record) / "flight.jsonl"
        cfg = replace(cfg, log=replace(cfg.log, record=True))
    result = fly_mavlink(course, cfg, perception, selector, args.seed, args.noise, log_path=log_path,
                         verbose=not args.quiet)
    result = replace(result, planner=args.planner, seed=args.seed, noise=args.noise, track=course.name,
                     transport="mavlink")
    emit(result, args)
    return 0 if result.success else 1


def _param_assignment(text: str) -> tuple[str, float]:
    return name_and_number(text, "NAME=VALUE")


def _cmd_sitl(args: argparse.Namespace) -> int:
    from sim_bridge.px4.camera_stream import start_streamed_camera
    from sim_bridge.px4.mavlink_io import FaultConfig
    from sim_bridge.px4.sitl import run_sitl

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


def add_commands(sub: Any) -> None:
    s = sub.add_parser("sim", help="one race in the simulator")
    s.add_argument("--planner", choices=PILOTS, default="scripted")
    s.add_argument("--track", default="paper", help="built-in name (paper, random:SEED) or a .json/.toml file")
    s.add_argument("--seed", type=int_in(0, MAX_SEED), default=1_000_000)
    s.add_argument("--noise", choices=NOISE, default="paper")
    s.add_argument("--transport", choices=("lockstep", "mavlink"), default="lockstep")
    s.add_argument("--style", default="classic", metavar="FAMILY",
                   help="lockstep: the renderer's style family: classic (default), backdrop, clutter, dim, patterns "
                   "or shapes (shapes is kept out of DroNet's training)")
    s.add_argument("--perception-backend", choices=("onnx", "torch"), default="onnx")
    s.add_argument("--weights", metavar="DIR", default=None,
                   help="learned planners: dronet, covnet (.onnx or .pt by backend) and switcher.npz from DIR "
                        "(default: the shipped weights)")
    s.add_argument("--no-filter", action="store_true", help="plan on DroNet's raw gate estimate (no Kalman filter)")
    s.add_argument("--switcher", default=None, help="uds/threshold: switcher checkpoint (default: the shipped one)")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--record", metavar="DIR", default=None,
                   help="write the flight log (DIR/flight.jsonl) and a recording (DIR/flight.rec) for uds replay")
    outputs(s)
    s.set_defaults(func=_cmd_sim)

    t = sub.add_parser("sitl", help="the fake PX4 standalone, for any MAVLink client; runs until SIGINT/SIGTERM")
    t.add_argument("--mavlink", default="udpout://127.0.0.1:14540",
                   help="udpout://HOST:PORT (send to a listening client) or udpin://IP:PORT (listen)")
    t.add_argument("--track", default="paper")
    t.add_argument("--seed", type=int_in(0, MAX_SEED), default=1_000_000)
    t.add_argument("--noise", default="paper", help="disturbance preset: none, paper, heavy")
    t.add_argument("--camera-port", type=int_in(-1, 65535), default=8554,
                   help="MJPEG camera stream port (0: ephemeral, -1: off)")
    t.add_argument("--packet-loss", type=float_in(0.0, 100.0), default=0.0, metavar="PCT")
    t.add_argument("--latency-ms", type=float_in(0.0, 60_000.0), default=0.0)
    t.add_argument("--link-drop-at", type=float_in(0.0, 1e6), default=None, metavar="S",
                   help="drop the link at S seconds")
    t.add_argument("--link-drop-s", type=float_in(0.0, 1e6), default=0.0, metavar="N", help="for N seconds")
    t.add_argument("--reject-commands", action="store_true", help="deny every COMMAND_LONG")
    t.add_argument("--freeze-telemetry-at", type=float_in(0.0, 1e6), default=None, metavar="S",
                   help="from S seconds the state messages repeat the values of that moment")
    t.add_argument("--freeze-mode", choices=("stale", "stamped", "silent"), default="stale",
                   help="stale: fresh timestamps (default); stamped: timestamps frozen too; silent: none sent")
    t.add_argument("--no-auto-disarm", action="store_true", help="stay armed on the ground after landing")
    t.add_argument("--param", type=_param_assignment, action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter before serving, e.g. COM_OF_LOSS_T=60 (repeatable)")
    t.add_argument("--takeover-at", type=float_in(0.0, 1e6), default=None, metavar="S",
                   help="the pilot switches to position control (POSCTL) at S seconds")
    t.set_defaults(func=_cmd_sitl)
