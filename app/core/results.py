"""Commands' results as frozen dataclasses, turned into JSON in one place (`Result.to_json`).

A result's fields are what its command reports; sections that are tables of figures keyed by name (per
method, per split, per threads setting) stay mappings inside it. `to_json` writes nested dataclasses as
objects, enums by value, tuples as lists, paths as strings and numpy scalars as numbers.
"""

from __future__ import annotations

import dataclasses
from enum import Enum
from pathlib import PurePath
from typing import Any

import numpy as np


def plain(value: Any) -> Any:
    """`value` as JSON-ready Python: dicts, lists, str, int, float, bool and None. A dataclass that is not a
    `Result` but has its own `to_json` is written by it."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        own = getattr(value, "to_json", None)
        if own is not None and not isinstance(value, Result):  # a dataclass that writes its own JSON
            return plain(own())
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Enum):
        return plain(value.value)
    if isinstance(value, dict):
        return {str(plain(k)): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class Result:
    """Base of the commands' result dataclasses: `to_json` is the JSON `--out` writes and `--json` prints."""

    def to_json(self) -> dict[str, Any]:
        out = plain(self)
        assert isinstance(out, dict), "a Result is a dataclass"
        return out


@dataclasses.dataclass(frozen=True)
class Percentiles(Result):
    """A timing's spread in milliseconds (None when nothing was measured)."""

    n: int
    median: float | None
    p99: float | None
    max: float | None

    @classmethod
    def of(cls, values_ms: list[float]) -> Percentiles:
        if not values_ms:
            return cls(0, None, None, None)
        a = np.asarray(values_ms, float)
        return cls(int(a.size), round(float(np.median(a)), 2), round(float(np.percentile(a, 99)), 2),
                   round(float(a.max()), 2))
