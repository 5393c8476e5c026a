"""The `uds` command line: one module per command group, each adding its subcommands to one parser.

Every command that produces a result writes it as JSON: `--out DIR` writes
DIR/result.json and `--json` prints it as the last line of stdout. User
mistakes give one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from app.cli import bench, fly, sim, training
from app.cli.common import Parser, UserError


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="uds", description="Uncertainty-driven planner switching for drone racing")
    sub = p.add_subparsers(dest="command", required=True)
    for group in (sim, bench, fly, training):
        group.add_commands(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from firmware_interface.camera import CameraError
    from sim_bridge.jobs import JOB_ERRORS

    try:
        return int(args.func(args))
    except (UserError, ValueError, OSError, CameraError, *JOB_ERRORS) as exc:  # model errors are ValueErrors
        print(f"uds {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
