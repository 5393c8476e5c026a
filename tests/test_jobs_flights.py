"""Real flight jobs on the executor: label flights, perception data and race flights give the same bytes in
one process, on two local processes and on a local Ray of two CPUs; a label run killed midway resumes to
the files of an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.cli.main import main

pytestmark = pytest.mark.slow

LABELS = ["data", "planner", "--flights", "3", "--flight-limit", "4", "--horizon", "0.6", "--quiet"]
FRAMES = ["data", "perception", "--product", "dronet", "--split", "val", "--frames", "40", "--styles", "training",
          "--quiet"]
RACE = ["bench", "race", "--flights", "2", "--planners", "uds,min-acc", "--noise", "heavy", "--quiet"]
WHERE = {"one process": ["--jobs", "1"], "two processes": ["--jobs", "2"], "ray": ["--ray", "--jobs", "2"]}


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 0
    capsys.readouterr()


def test_outputs_are_the_same_bytes_in_one_process_on_two_and_on_ray_and_a_dead_ray_worker_is_retried(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One test, so that one local Ray of 2 CPUs serves it all (the commands find it running and leave it)."""
    pytest.importorskip("ray")
    from sim_bridge.jobs import LOCAL_RAY, ExecConfig, ray_session, run_jobs
    from tests.test_jobs import _die_once

    ray, _ = ray_session(LOCAL_RAY, 2, join=False)
    try:
        for name, where in WHERE.items():
            d = tmp_path / name.replace(" ", "_")
            _run(LABELS + where + ["--out", str(d / "labels")], capsys)
            _run(FRAMES + where + ["--out", str(d / "frames")], capsys)
            _run(RACE + where + ["--out", str(d / "race")], capsys)
        marks = tmp_path / "marks"
        marks.mkdir()
        retried = dict(run_jobs(_die_once, [(i, (i, str(marks))) for i in range(5)],
                                cfg=ExecConfig(jobs=2, ray=LOCAL_RAY)))
    finally:
        ray.shutdown()
    files = ["labels/samples.npz", "frames/dronet_val/images.npy", "frames/dronet_val/labels.npz",
             "race/result.json"]
    first = {f: (tmp_path / "one_process" / f).read_bytes() for f in files}
    assert all(len(b) > 0 for b in first.values())
    for name in ("two_processes", "ray"):
        for f in files:
            assert (tmp_path / name / f).read_bytes() == first[f], f"{f} differs on {name}"
    # the perception set's per-flight store is gone once the set is written; the others stay to resume
    assert not (tmp_path / "ray" / "frames" / "dronet_val" / ".jobs").exists()
    assert len(list((tmp_path / "ray" / "labels" / ".jobs").glob("seed-*.pkl"))) == 3
    # a Ray worker killed by its job: the job ran again on a fresh worker
    assert retried == {i: i + 100 for i in range(5)} and (marks / "tried-3").exists()


def test_a_label_run_killed_midway_resumes_to_the_files_of_an_uninterrupted_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["data", "planner", "--flights", "4", "--flight-limit", "4", "--horizon", "0.6", "--quiet", "--jobs", "1"]
    _run(args + ["--out", str(tmp_path / "whole")], capsys)
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "app", *args, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    try:
        while len(list((out / ".jobs").glob("seed-*.pkl"))) < 2:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no flight finished in 300 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    kept = {p.name: p.stat().st_mtime_ns for p in (out / ".jobs").glob("seed-*.pkl")}
    assert 2 <= len(kept) <= 3 and not (out / "samples.npz").exists()
    _run(args + ["--out", str(out)], capsys)
    assert (out / "samples.npz").read_bytes() == (tmp_path / "whole" / "samples.npz").read_bytes()
    # the flights finished before the kill were not flown again
    assert all((out / ".jobs" / name).stat().st_mtime_ns == t for name, t in kept.items())
