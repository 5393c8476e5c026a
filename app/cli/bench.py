"""`uds bench`: the benchmarks that print figures (race, runtime, planner, perception, sim)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from app.cli.common import (
    MAX_SEED,
    NOISE,
    PLANNERS,
    UserError,
    add_jobs_args,
    check_style,
    emit,
    exec_config,
    float_in,
    int_in,
    outputs,
)
from app.core.pipeline import MAX_VAR_SUM, UNFAMILIAR_NU


def _thread_counts(text: str) -> tuple[int, ...]:
    try:
        if ".." in text:
            lo, hi = (int(x) for x in text.split("..", 1))
            counts = tuple(range(lo, hi + 1))
        else:
            counts = tuple(int(x) for x in text.split(",") if x)
    except ValueError:
        counts = ()
    if not counts or not all(1 <= n <= 64 for n in counts):
        raise argparse.ArgumentTypeError(f"expected thread counts 1..64 such as 2, 1,2 or 1..4, got {text[:40]!r}")
    return counts


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "race":
        from sim_bridge.bench.race import run_bench_race, table_md, write_outputs

        planners = [p for p in args.planners.split(",") if p]
        for p in planners:
            if p not in PLANNERS:
                raise UserError(f"unknown planner {p!r}; valid: {', '.join(PLANNERS)}")
        from sim_bridge.jobs import JOBS_DIR

        check_style(args.style)
        if args.weights is not None:
            from models.runtime.perception import default_paths

            missing = [str(p) for p in default_paths("onnx", args.weights) if not p.is_file()]
            if missing:
                raise UserError(f"--weights {args.weights}: no {', '.join(missing)} (make them with uds export onnx)")

        store = None
        if args.out:  # each finished flight is kept there, so a stopped benchmark resumes
            store = Path(args.out) / JOBS_DIR
            if args.fresh:
                shutil.rmtree(store, ignore_errors=True)
        rresult = run_bench_race(args.flights, planners, seed0=args.seed0, noise=args.noise, jobs=exec_config(args),
                                 use_filter=not args.no_filter, progress=not args.quiet,
                                 switcher=args.switcher, unfamiliar_nu=args.unfamiliar_nu, store=store,
                                 max_var_sum=args.max_var_sum, weights_dir=args.weights, style=args.style)
        rjson = rresult.to_json()
        print(table_md(rjson), end="", flush=True)
        if args.out:
            write_outputs(rresult, Path(args.out))
        if args.json:  # the summary: the flights' rows are in --out's result.json
            print(json.dumps({**{k: v for k, v in rjson.items() if k != "runs"}, **rresult.timing()}))
        print(f"uds bench race: {len(rresult.runs)} flights in {rresult.wall_time_s} s on {rresult.executor}",
              file=sys.stderr)
        return 0
    if args.what == "planner":
        from models.training.bench_planner import print_bench as print_planner
        from models.training.bench_planner import run_bench_planner

        presult = run_bench_planner(seconds=args.seconds)
        print_planner(presult)
        emit(presult, args)
        return 0
    if args.what == "dry-run":
        from sim_bridge.bench.dry_run_episodes import print_bench as print_episodes
        from sim_bridge.bench.dry_run_episodes import run_bench_dry_run_episodes

        episodes = run_bench_dry_run_episodes()
        print_episodes(episodes)
        emit(episodes, args)
        return 0
    if args.what == "runtime":
        from sim_bridge.bench.runtime import print_bench as print_runtime
        from sim_bridge.bench.runtime import run_bench_runtime

        rt = run_bench_runtime(track=args.track, noise=args.noise, planner=args.planner)
        print_runtime(rt)
        emit(rt, args)
        return 0
    if args.what == "perception":
        from models.training.bench_perception import print_bench, run_bench_perception

        result = run_bench_perception(seconds=args.seconds, threads=args.threads)
        print_bench(result)
        emit(result, args)
        return 0
    from sim_bridge.bench.sim import run_bench_sim

    sresult = run_bench_sim(seconds=args.seconds)
    emit(sresult, args)
    return 0


def add_commands(sub: Any) -> None:
    b = sub.add_parser("bench", help="benchmarks that print figures")
    b.add_argument("what", choices=("sim", "perception", "planner", "race", "runtime", "dry-run"))
    b.add_argument("--seconds", type=float_in(0.0, 3600.0, above=True), default=3.0,
                   help="duration of each timed section")
    b.add_argument("--flights", type=int_in(1, 100_000), default=40)
    b.add_argument("--planners", default=",".join(PLANNERS))
    b.add_argument("--planner", choices=[p for p in PLANNERS if p != "oracle"], default="uds",
                   help="runtime: the planner the timed flight uses")
    b.add_argument("--track", default="paper", help="runtime: the course of the timed flight")
    b.add_argument("--seed0", type=int_in(0, MAX_SEED - 100_000), default=1_000_000)
    add_jobs_args(b, "race flights")
    b.add_argument("--threads", type=_thread_counts, default=(1, 2), metavar="N|A..B|A,B",
                   help="perception: inference threads to compare, e.g. 1..4 (default 1,2)")
    b.add_argument("--noise", choices=NOISE, default="paper", help="race: disturbance preset")
    b.add_argument("--no-filter", action="store_true", help="race: plan on raw DroNet measurements")
    b.add_argument("--unfamiliar-nu", type=float_in(1.0, 1e9), default=UNFAMILIAR_NU, metavar="NU",
                   help=f"race: hold on frames whose unfamiliarity is at least NU (1e9: never; default "
                   f"{UNFAMILIAR_NU:g})")
    b.add_argument("--max-var-sum", type=float_in(0.01, 1e9), default=MAX_VAR_SUM, metavar="S",
                   help=f"race: leave unused the measurements whose summed variance σ²_sum exceeds S (1e9: never; "
                   f"default {MAX_VAR_SUM:g})")
    b.add_argument("--switcher", default=None, help="race: switcher checkpoint for uds/threshold (default: shipped)")
    b.add_argument("--weights", default=None, metavar="DIR",
                   help="race: the folder of the networks to fly, DroNet, CovNet and novelty statistics as "
                   "`uds export onnx` writes them (default: the shipped models/weights)")
    b.add_argument("--style", default="classic", metavar="FAMILY",
                   help="race: the renderer's style family every course is drawn in: classic (default), backdrop, "
                   "clutter, dim, patterns or shapes (the one kept out of training)")
    b.add_argument("--quiet", action="store_true")
    outputs(b)
    b.set_defaults(func=_cmd_bench)
