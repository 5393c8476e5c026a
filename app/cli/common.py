"""What every `uds` command group shares: the user-error type, the JSON result writer, the parser whose usage
errors are one line, the argument validators, and the names a command line may give a planner.

Imports nothing above the core, so every command module may import it; heavy imports (torch, the simulator)
happen inside the command handlers, so `uds --help` stays fast.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, Protocol

from app.core.planners import SELECTORS

PLANNERS = SELECTORS + ("oracle",)  # the oracle branches the simulator: benchmarks only
# `scripted` is the simulator's demo pilot (it knows the true gates), not UDS.
PILOTS = ("scripted",) + PLANNERS
NOISE = ("none", "paper", "heavy")


class UserError(Exception):
    """A mistake the user can fix: printed as one line, exit code 2."""


class JsonResult(Protocol):
    """A command's typed result: written as JSON once, here at the command line."""

    def to_json(self) -> dict[str, Any]:
        """The result as the JSON object `--out` writes and `--json` prints."""


def emit(result: JsonResult, args: argparse.Namespace) -> None:
    """`--out DIR` writes DIR/result.json (where `--out` is the result's folder, see `outputs`); `--json`
    prints the result as the last line of stdout."""
    doc = result.to_json()
    if getattr(args, "out_is_result", False) and getattr(args, "out", None):
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "result.json").write_text(json.dumps(doc, indent=2) + "\n")
    if getattr(args, "json", False):
        print(json.dumps(doc))


def outputs(sp: argparse.ArgumentParser) -> None:
    """The two result options every command that produces a result takes. (A command whose `--out` is where
    it writes its product, data or weights, takes only `--json`.)"""
    sp.add_argument("--out", metavar="DIR", help="write DIR/result.json")
    sp.add_argument("--json", action="store_true", help="print the result JSON as the last line")
    sp.set_defaults(out_is_result=True)


EXTRA_HINTS = {"train": "pip install torch==2.13.0 && pip install 'uds[train]' (torch first: the CPU wheel)",
               "plots": "pip install 'uds[plots]'", "cluster": "pip install 'uds[cluster]'"}


def need_extra(module: str, extra: str, what: str) -> None:
    """UserError (one line) when `module`, from the optional extra `extra`, is not installed."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise UserError(f"{what} needs {module}, which the base install leaves out: {EXTRA_HINTS[extra]}")


def weights_switcher(args: argparse.Namespace) -> str | None:
    """`--weights DIR`: the switcher in DIR (uds/threshold only); None: the shipped one."""
    if args.weights is None or args.planner not in ("uds", "uds-dwell", "uds-hyst", "threshold"):
        return None
    from models.runtime.switcher import default_switcher_path

    return str(default_switcher_path(args.weights))


def check_style(style: str) -> None:
    """`--style`: UserError (one line) unless it names one of the renderer's style families."""
    from sim_bridge.world.scene import STYLE_FAMILIES

    if style not in STYLE_FAMILIES:
        raise UserError(f"--style {style!r}: choose one of {', '.join(STYLE_FAMILIES)}")


# ---------------------------------------------------------------------------- argument validators
# Command-line values cross a boundary: each is checked where it is parsed (finite, in range), so a bad
# value is one line on stderr and exit code 2, before anything starts.

MAX_SEED = 2**64 - 1


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text[:40]!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is out of range {lo}..{hi}")
        return value

    return parse


def float_in(lo: float, hi: float, above: bool = False) -> Callable[[str], float]:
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


class Parser(argparse.ArgumentParser):
    """Usage mistakes are one line on stderr and exit code 2, like every other user error (-h shows usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


def name_and_number(text: str, form: str) -> tuple[str, float]:
    """NAME=NUMBER with a finite number (`form` names it in the error, e.g. NAME=VALUE)."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name.strip() or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"expected {form} with a finite number, got {text[:40]!r}")
    return name.strip(), number


def add_jobs_args(sp: argparse.ArgumentParser, what: str = "flights", resumable: bool = True) -> None:
    """`--jobs N` and `--ray [ADDRESS]`: where independent jobs run (`sim_bridge.jobs`)."""
    from sim_bridge.jobs import LOCAL_RAY

    sp.add_argument("--jobs", type=int_in(1, 4096), default=None, metavar="N",
                    help=f"{what} at once: local worker processes (default 2), or Ray workers with --ray "
                    "(default: every free CPU of the cluster)")
    sp.add_argument("--workers", dest="jobs", type=int_in(1, 4096), help=argparse.SUPPRESS)  # the old name
    sp.add_argument("--ray", nargs="?", const=LOCAL_RAY, default=None, metavar="ADDRESS",
                    help="run them as Ray tasks: on the cluster at ADDRESS (or `auto`); without one, on the cluster "
                    "`ray start` made here, else on a local Ray started for the run (pip install 'uds[cluster]')")
    if resumable:
        sp.add_argument("--fresh", action="store_true", help="forget the jobs a stopped run finished and start over "
                        "(by default a run started again skips them)")


def exec_config(args: argparse.Namespace) -> Any:
    """The `sim_bridge.jobs.ExecConfig` of `add_jobs_args`' flags; a one-line error when Ray is asked for
    and missing."""
    from sim_bridge.jobs import ExecConfig

    if args.ray is not None:
        need_extra("ray", "cluster", "--ray")
    return ExecConfig(jobs=args.jobs, ray=args.ray)
