"""Two race benchmarks of the same seeds side by side: success before → after, races won and lost, laps.

    git show 082597b:models/cards/race/heavy/result.json > before.json
    python -m sim_bridge.bench.compare before.json models/cards/race/heavy/result.json

Races are paired by (method, seed): "won" is a flight that fails in the first result and succeeds in the
second, "lost" the reverse. Laps are the mean over each result's successful flights.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _runs(result: dict[str, Any]) -> dict[str, dict[int, dict[str, Any]]]:
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for run in result["runs"]:
        out.setdefault(run["planner"], {})[int(run["seed"])] = run
    return out


def _lap(runs: dict[int, dict[str, Any]]) -> float | None:
    laps = [r["lap_time_s"] for r in runs.values() if r["success"] and r["lap_time_s"] is not None]
    return round(sum(laps) / len(laps), 2) if laps else None


def compare(before: dict[str, Any], after: dict[str, Any]) -> list[dict[str, Any]]:
    """Per method in both results: successes before and after (share), races won and lost, mean laps."""
    a, b = _runs(before), _runs(after)
    rows = []
    for method in b:
        if method not in a:
            continue
        seeds = sorted(set(a[method]) & set(b[method]))
        rows.append({
            "method": method, "flights": len(seeds),
            "success_before": sum(a[method][s]["success"] for s in seeds) / len(seeds),
            "success_after": sum(b[method][s]["success"] for s in seeds) / len(seeds),
            "won": sum(b[method][s]["success"] and not a[method][s]["success"] for s in seeds),
            "lost": sum(a[method][s]["success"] and not b[method][s]["success"] for s in seeds),
            "lap_before_s": _lap(a[method]), "lap_after_s": _lap(b[method]),
        })
    return rows


def _pct(x: float) -> str:
    return f"{100 * x:g} %"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    rows = compare(json.loads(args.before.read_text()), json.loads(args.after.read_text()))
    print("| method | success | races | lap (s) |\n| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['method']} | {_pct(r['success_before'])} → {_pct(r['success_after'])} | +{r['won']} −{r['lost']} "
              f"| {r['lap_before_s']} → {r['lap_after_s']} |")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
