"""`uds bench dry-run`: does CovNet's σ²_sum rise during a disturbance episode in a dry run, and does
DroNet's error?

Rendered clips (10 s, 30 fps, one episode from 4 to 7 s) of two kinds: hovering 5 m and 8 m before the
first gate (every frame sees the gate at the same range, so only the episode changes the frames) and the
fly-through of the course at 3 m/s (the range changes, and σ²_sum peaks as each gate leaves the view).
Each with three episodes at the paper's levels and above. For each clip the dry run's ticks inside the
episode and outside it give: the mean σ²_sum, and DroNet's mean range error |r̂ − r| against the clip's
true range.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.core.results import Result
from app.field.dry_run import dry_run
from app.flight.assemble import make_selector
from models.runtime.perception import load_perception
from sim_bridge.flights.clip import render_clip
from sim_bridge.world.disturbances import Levels

EPISODES = {
    "paper photometric (b 2.1, c 3.8, s 0.04)": Levels(brightness=2.114, contrast=3.811, saturation=0.039),
    "heavy photometric (b 4, c 6, s 0.05)": Levels(brightness=4.0, contrast=6.0, saturation=0.05),
    "blur 4 + noise 3": Levels(blur=4.0, noise=3.0),
}
GEOMETRIES = {"hover 5 m": 5.0, "hover 8 m": 8.0, "fly-through": None}
ONSET_S, EPISODE_S = 4.0, 3.0


@dataclass(frozen=True)
class EpisodeCase(Result):
    geometry: str
    episode: str
    var_sum_inside: float
    var_sum_outside: float
    ratio: float
    r_err_inside_m: float
    r_err_outside_m: float


@dataclass(frozen=True)
class DryRunEpisodesBench(Result):
    cases: tuple[EpisodeCase, ...]
    inside_above_outside: int  # cases where the mean σ²_sum inside the episode is above the mean outside
    wall_s: float


def run_bench_dry_run_episodes() -> DryRunEpisodesBench:
    import csv

    t0 = time.perf_counter()
    perception, selector = load_perception("onnx", threads=1), make_selector("uds")
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        for geo, hover in GEOMETRIES.items():
            for name, levels in EPISODES.items():
                clip = render_clip(Path(tmp) / "clip.avi", seconds=10.0, episode_onset_s=ONSET_S,
                                   episode_s=EPISODE_S, hover_m=hover, levels=levels)
                out = Path(tmp) / "dry"
                dry_run(Path(clip.path), out, perception, selector, progress=False, plot=False)
                with (out / "frames.csv").open(newline="") as fh:
                    rows = [r for r in csv.DictReader(fh) if r["ticked"] == "1"]
                ins, outs, e_in, e_out = [], [], [], []
                for r in rows:
                    t, v, rr = float(r["t"]), float(r["var_sum"]), float(r["r"])
                    frame = int(r["frame"]) - 1
                    err = abs(rr - clip.true_range_m[frame]) if math.isfinite(rr) else math.nan
                    inside = ONSET_S <= t < ONSET_S + EPISODE_S
                    if math.isfinite(v):
                        (ins if inside else outs).append(v)
                    if math.isfinite(err):
                        (e_in if inside else e_out).append(err)
                vi, vo = float(np.mean(ins)), float(np.mean(outs))
                cases.append(EpisodeCase(geo, name, round(vi, 4), round(vo, 4), round(vi / vo, 2),
                                         round(float(np.mean(e_in)), 3), round(float(np.mean(e_out)), 3)))
    return DryRunEpisodesBench(tuple(cases), sum(c.var_sum_inside > c.var_sum_outside for c in cases),
                               round(time.perf_counter() - t0, 1))


def print_bench(r: DryRunEpisodesBench) -> None:
    print("| clip | episode | σ²_sum inside | outside | ratio | |r̂ − r| inside (m) | outside (m) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for c in r.cases:
        print(f"| {c.geometry} | {c.episode} | {c.var_sum_inside} | {c.var_sum_outside} | {c.ratio} | "
              f"{c.r_err_inside_m} | {c.r_err_outside_m} |")
    print(f"σ²_sum higher inside the episode than outside in {r.inside_above_outside} of {len(r.cases)} clips")
