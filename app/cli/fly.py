"""`uds fly` (the real flight, what systemd runs) and `uds dry-run` (perception and switcher on a video)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from app.cli.common import SELECTORS, UserError, emit, outputs, weights_switcher


def _cmd_fly(args: argparse.Namespace) -> int:
    from app.flight.config import load_config, with_overrides
    from app.flight.fly import run_fly

    cfg = with_overrides(load_config(args.config), link=args.link, camera=args.camera, weights=args.weights,
                         log_dir=args.log_dir, record=args.record)
    result, log_path = run_fly(cfg)
    line = f"uds fly: {result.phase}, {result.reason or 'no reason'}"
    print(line + (f": {result.detail}" if result.detail else "") + f" (log {log_path})", file=sys.stderr)
    return result.exit_code


def _cmd_dry_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.field.dry_run import DryRunError, dry_run
    from app.field.plots import PlotsMissing, pyplot
    from app.flight.assemble import make_selector
    from app.flight.course import load_course
    from firmware_interface.camera_geometry import CameraGeometry
    from models.runtime.perception import load_perception

    if args.out is None:
        raise UserError("dry-run needs --out DIR (the CSV, the annotated video, the timeline and summary.json)")
    if not args.no_plot:
        try:
            pyplot()
        except PlotsMissing as exc:
            raise UserError(f"{exc} (or --no-plot)") from None
    priors = None
    if args.course is not None:
        course = load_course(args.course)
        priors = [(g.pos, float(g.yaw_rad)) for g in course.gates]
    geometry = CameraGeometry()
    if args.config is not None:
        from app.flight.config import camera_geometry, load_config

        geometry = camera_geometry(load_config(args.config).camera)
    perception = load_perception(args.perception_backend, weights_dir=args.weights)
    selector = make_selector(args.planner, args.switcher or weights_switcher(args))
    try:
        result = dry_run(Path(args.video), Path(args.out), perception, selector,
                         telemetry=Path(args.telemetry) if args.telemetry else None, course_priors=priors,
                         progress=not args.quiet, plot=not args.no_plot, geometry=geometry)
    except DryRunError as exc:
        raise UserError(str(exc)) from None
    print(f"uds dry-run: {result.frames} frames ({result.video_s} s of video) in {result.wall_s} s, "
          f"{result.realtime_factor}x real time; mean var_sum {result.var_sum_mean}; flies {result.strategy_share}"
          f" -> {args.out}", file=sys.stderr)
    emit(result, args)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.field.replay import ReplayError, replay

    try:
        result = replay(Path(args.recording), Path(args.log) if args.log else None, args.weights, args.switcher,
                        ticks_csv=Path(args.out) / "ticks.csv" if args.out else None)
    except ReplayError as exc:
        raise UserError(str(exc)) from None
    same = "none" if result.decisions_differing == 0 else f"{result.decisions_differing}"
    print(f"uds replay: {result.ticks} ticks, {result.decisions} decisions; differing from the log: {same}"
          + (f"; {result.frames_missing} frames missing from the recording" if result.frames_missing else ""),
          file=sys.stderr)
    emit(result, args)
    return 0 if result.decisions_differing == 0 else 1


def _cmd_log(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.field.log_tools import LogError, plot, write_csv
    from app.field.plots import PlotsMissing

    log = Path(args.log)
    out = Path(args.to) if args.to else log.with_suffix(".png" if args.what == "plot" else ".csv")
    try:
        result = plot(log, out) if args.what == "plot" else write_csv(log, out)
    except (LogError, PlotsMissing) as exc:
        raise UserError(str(exc)) from None
    print(f"uds log {args.what}: {result.states} telemetry and {result.ticks} tick records -> {result.out}",
          file=sys.stderr)
    emit(result, args)
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    import asyncio
    import time
    from pathlib import Path

    from app.field.record import record_manual
    from app.flight.config import load_config, with_overrides

    cfg = with_overrides(load_config(args.config), link=args.link, camera=args.camera)
    out = Path(args.out) if args.out else Path(cfg.log.dir) / time.strftime("record-%Y%m%d-%H%M%S.rec", time.gmtime())
    if out.exists():
        raise UserError(f"{out} exists; record into a new folder")
    result = asyncio.run(record_manual(cfg, out, args.seconds))
    print(f"uds record: {result.seconds} s, {result.ticks} ticks, {result.frames_written} frames written"
          f" ({result.frames_dropped} dropped), {result.telemetry_samples} telemetry samples -> {out}",
          file=sys.stderr)
    emit(result, args)
    return 0


def add_commands(sub: Any) -> None:
    rc = sub.add_parser("record", help="record the camera and the telemetry while a pilot flies (never commands "
                        "the vehicle): the input of `uds label recording`")
    rc.add_argument("--config", required=True, help="the flight config (TOML): [link], [camera], [log] dir")
    rc.add_argument("--link", default=None, help="MAVSDK URL, overrides [link] url")
    rc.add_argument("--camera", default=None, help="camera source, overrides [camera] source")
    rc.add_argument("--seconds", type=float, default=None, help="stop after this long (default: SIGINT/SIGTERM)")
    rc.add_argument("--out", default=None, metavar="DIR", help="the recording folder (default: [log] dir/"
                    "record-<UTC time>.rec)")
    rc.add_argument("--json", action="store_true", help="print the result JSON as the last line")
    rc.set_defaults(func=_cmd_record)

    lg = sub.add_parser("log", help="a flight log as a figure (plot) or one CSV table (csv)")
    lg.add_argument("what", choices=("plot", "csv"))
    lg.add_argument("log", help="a flight log (flight-....jsonl)")
    lg.add_argument("--to", metavar="FILE", default=None, help="the PNG or CSV (default: beside the log)")
    lg.add_argument("--json", action="store_true", help="print the result JSON as the last line")
    lg.set_defaults(func=_cmd_log)

    r = sub.add_parser("replay", help="re-run a recorded flight's perception ticks and compare with its log",
                       description="Re-runs every perception tick of a recording (uds fly --record, uds sim "
                                   "--record) through the flight's per-tick core on the recorded clock, and reports "
                                   "where its decisions differ from the flight log. Exit 0: none differ; 1: some "
                                   "do (e.g. with --weights); 2: the recording cannot be read.")
    r.add_argument("recording", help="the recording folder (flight-....rec)")
    r.add_argument("--log", default=None, help="the flight log (default: the one the recording names)")
    r.add_argument("--weights", metavar="DIR", default=None, help="replay with these models instead")
    r.add_argument("--switcher", metavar="FILE", default=None,
                   help="replay with this switcher: what it would have chosen (--out DIR/ticks.csv lists each tick)")
    outputs(r)
    r.set_defaults(func=_cmd_replay)

    d = sub.add_parser("dry-run", help="perception + switcher on a recorded video, no vehicle",
                       description="The flight's per-tick pipeline (DroNet, CovNet, the gate filter, the switcher) "
                                   "on a video, at 15 Hz on the video's clock. Writes DIR/frames.csv, "
                                   "DIR/annotated.mp4, DIR/timeline.png and DIR/summary.json. Without --telemetry "
                                   "the vehicle is at rest: its velocity and body-rate features are zero.")
    d.add_argument("video", help="any video OpenCV reads (any size, grey or colour)")
    d.add_argument("--telemetry", metavar="CSV", help="t_s, north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s, "
                   "qw, qx, qy, qz, p_rad_s, q_rad_s, r_rad_s on the video's clock")
    d.add_argument("--course", metavar="FILE", help="the gates' positions (with --telemetry)")
    d.add_argument("--config", metavar="TOML", default=None, help="a flight config whose [camera] table gives the "
                   "video's lens and mount (default: a 90° pinhole, no tilt)")
    d.add_argument("--planner", choices=SELECTORS, default="uds")
    d.add_argument("--perception-backend", choices=("onnx", "torch"), default="onnx")
    d.add_argument("--weights", metavar="DIR", default=None, help="a model folder (default: the shipped models)")
    d.add_argument("--switcher", default=None, help="a switcher file (default: the one in --weights)")
    d.add_argument("--no-plot", action="store_true", help="skip timeline.png (no matplotlib needed)")
    d.add_argument("--quiet", action="store_true")
    outputs(d)  # DIR: the CSV, the video, the plot, summary.json and result.json
    d.set_defaults(func=_cmd_dry_run)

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
    f.add_argument("--record", action="store_true", default=None,
                   help="also write a recording folder beside the log (uds replay re-runs it)")
    f.set_defaults(func=_cmd_fly)
