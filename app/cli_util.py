"""What the `uds` command line and the offline subcommands (`models.training.cli`) share: the user-error type
and the JSON result writer. Imports nothing from the project, so either side may import it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


class UserError(Exception):
    """A mistake the user can fix: printed as one line, exit code 2."""


def emit(result: dict[str, Any], args: argparse.Namespace) -> None:
    """`--out DIR` writes DIR/result.json; `--json` prints the result as the last line of stdout."""
    if getattr(args, "out", None):
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    if getattr(args, "json", False):
        print(json.dumps(result))
