"""Where label flights run, and what it costs: the same label flights on one process, on N local processes
and on Ray with N workers, timed, with their label files compared byte for byte; then Ray's own cost per
job, measured on jobs that do nothing.

    python -m sim_bridge.bench.scale --flights 40 --jobs 2 --out models/cards/scale

Each configuration runs `uds data planner` as its own process (so Ray starts and stops inside the timing,
as it does for a user) into OUT/runs/<configuration>. OUT/result.json holds the wall times, the samples
per minute, whether the label files are identical, and the Ray overhead: the start of a local Ray with N
workers, and the wall time per job of `noop` jobs beyond the local processes' (the dispatch cost).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def noop(x: int) -> int:
    return x


def _labels(flights: int, seed0: int, where: list[str], out: Path) -> dict[str, Any]:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "app", "data", "planner", "--flights", str(flights), "--seed0", str(seed0),
           "--quiet", "--out", str(out), *where]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    meta = json.loads((out / "meta.json").read_text())
    return {"command": "uds " + " ".join(cmd[3:]), "wall_s": round(wall, 1), "samples": meta["samples"],
            "samples_per_min": round(60.0 * meta["samples"] / wall, 1)}


def _overhead(jobs: int, n: int) -> dict[str, Any]:
    from sim_bridge.bench.scale import noop  # by its module's name, not __main__'s, for the workers
    from sim_bridge.jobs import LOCAL_RAY, ExecConfig, ray_session, run_jobs

    work = [(i, i) for i in range(n)]
    t0 = time.perf_counter()
    list(run_jobs(noop, work, cfg=ExecConfig(jobs=jobs)))
    local = time.perf_counter() - t0
    t0 = time.perf_counter()
    ray, _ = ray_session(LOCAL_RAY, jobs)
    start = time.perf_counter() - t0
    try:
        list(run_jobs(noop, [(0, 0)], cfg=ExecConfig(jobs=jobs, ray=LOCAL_RAY)))  # the actors' first start
        t0 = time.perf_counter()
        list(run_jobs(noop, work, cfg=ExecConfig(jobs=jobs, ray=LOCAL_RAY)))
        on_ray = time.perf_counter() - t0
    finally:
        ray.shutdown()
    return {"noop_jobs": n, "local_processes_s": round(local, 2), "ray_start_s": round(start, 1),
            "ray_s": round(on_ray, 2), "ray_ms_per_job": round(1e3 * on_ray / n, 2),
            "local_ms_per_job": round(1e3 * local / n, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.bench.scale", description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=40)
    ap.add_argument("--seed0", type=int, default=900_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--noop-jobs", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path("models/cards/scale"))
    a = ap.parse_args(argv)
    runs = a.out / "runs"
    where = {"jobs 1": ["--jobs", "1"], f"jobs {a.jobs}": ["--jobs", str(a.jobs)],
             f"ray, {a.jobs} workers": ["--ray", "--jobs", str(a.jobs)]}
    result: dict[str, Any] = {"flights": a.flights, "seed0": a.seed0, "runs": {}}
    for name, flags in where.items():
        result["runs"][name] = _labels(a.flights, a.seed0, flags, runs / name.replace(" ", "_").replace(",", ""))
        print(name, result["runs"][name], flush=True)
    files = [(runs / name.replace(" ", "_").replace(",", "") / "samples.npz").read_bytes() for name in where]
    result["labels_identical"] = all(f == files[0] for f in files)
    result["ray_overhead"] = _overhead(a.jobs, a.noop_jobs)
    print(result["ray_overhead"], flush=True)
    shutil.rmtree(runs)  # the label files are compared; what stays is the figures
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
