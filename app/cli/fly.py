"""`uds fly` (the real flight, what systemd runs) and `uds dry-run` (perception and switcher on a video)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from app.cli.common import not_yet, outputs


def _cmd_fly(args: argparse.Namespace) -> int:
    from app.flight.config import load_config, with_overrides
    from app.flight.fly import run_fly

    cfg = with_overrides(load_config(args.config), link=args.link, camera=args.camera, weights=args.weights,
                         log_dir=args.log_dir, record=args.record)
    result, log_path = run_fly(cfg)
    line = f"uds fly: {result.phase}, {result.reason or 'no reason'}"
    print(line + (f": {result.detail}" if result.detail else "") + f" (log {log_path})", file=sys.stderr)
    return result.exit_code


def add_commands(sub: Any) -> None:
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
