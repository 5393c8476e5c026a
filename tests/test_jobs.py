"""The executor of independent flight jobs (`sim_bridge.jobs`): the same results in one process, on two
local processes and on Ray; a store that resumes; a dead worker retried once, then reported;
workers that end with a killed driver."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_bridge.jobs import (
    ExecConfig,
    ExecutorError,
    JobError,
    JobsFailed,
    JobStore,
    run_jobs,
    save_npz,
)

_STATE: dict[str, Any] = {}


def _init(payload: Any) -> None:
    _STATE["offset"] = payload["offset"]
    _STATE["inits"] = _STATE.get("inits", 0) + 1


def _square(x: int) -> tuple[int, int, int]:
    """x² + the payload's offset, and the pid and init count of the worker that ran it."""
    return x * x + _STATE["offset"], os.getpid(), _STATE["inits"]


def _die_once(args: tuple[int, str]) -> int:
    """Kills its own worker the first time it runs (a marker file remembers), then succeeds."""
    x, marker_dir = args
    marker = Path(marker_dir) / f"tried-{x}"
    if x == 3 and not marker.exists():
        marker.write_text("died")
        os._exit(1)
    return x + 100


def _always_die(x: int) -> int:
    if x == 2:
        os._exit(1)
    return x


def _raise(x: int) -> int:
    if x == 1:
        raise ValueError("bad seed")
    return x


def _note_pid_and_wait(args: tuple[int, str]) -> int:
    """Writes its worker's pid to a file, then waits long past the test."""
    x, pid_dir = args
    (Path(pid_dir) / f"{x}.pid").write_text(str(os.getpid()))
    time.sleep(120.0)
    return x


def _keys(results: list[tuple[Any, Any]]) -> list[Any]:
    return [k for k, _ in results]


@pytest.mark.parametrize("jobs", [1, 2])
def test_every_job_runs_once_with_the_payload_sent_once_per_worker(jobs: int) -> None:
    work = [(f"j{i}", i) for i in range(7)]
    out = dict(run_jobs(_square, work, init=_init, payload={"offset": 10}, cfg=ExecConfig(jobs=jobs)))
    assert sorted(out) == sorted(k for k, _ in work)
    assert all(out[f"j{i}"][0] == i * i + 10 for i in range(7))
    if jobs == 2:  # two worker processes, each initialised once
        assert len({pid for _, pid, _ in out.values()} - {os.getpid()}) <= 2
        assert all(inits == 1 for _, _, inits in out.values())


def test_ordered_results_follow_the_jobs_order_and_an_early_stop_cancels_the_rest() -> None:
    work = [(i, i) for i in range(20)]
    got = []
    for k, r in run_jobs(_square, work, init=_init, payload={"offset": 0}, cfg=ExecConfig(jobs=2), ordered=True):
        got.append((k, r[0]))
        if k == 4:
            break
    assert got == [(i, i * i) for i in range(5)]


def test_a_store_keeps_finished_jobs_and_a_second_run_skips_them(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "s", {"what": "test"})
    first = dict(run_jobs(_square, [(f"k{i}", i) for i in range(3)], init=_init, payload={"offset": 1},
                          cfg=ExecConfig(jobs=1), store=store))
    progress: list[tuple[int, int]] = []
    # the same store, two more jobs: the three stored ones are not run again (the offset would show it)
    again = dict(run_jobs(_square, [(f"k{i}", i) for i in range(5)], init=_init, payload={"offset": 1000},
                          cfg=ExecConfig(jobs=1), store=JobStore(tmp_path / "s", {"what": "test"}),
                          on_done=lambda d, t: progress.append((d, t))))
    assert all(again[f"k{i}"] == first[f"k{i}"] for i in range(3))
    assert again["k3"][0] == 9 + 1000 and again["k4"][0] == 16 + 1000
    assert progress[0] == (3, 5) and progress[-1] == (5, 5)


def test_a_store_of_other_settings_is_refused(tmp_path: Path) -> None:
    JobStore(tmp_path / "s", {"noise": "paper"})
    with pytest.raises(ExecutorError, match="other settings"):
        JobStore(tmp_path / "s", {"noise": "heavy"})


def test_a_corrupt_stored_job_is_a_one_line_error(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "s", {})
    (tmp_path / "s" / "k0.pkl").write_bytes(b"not a pickle")
    with pytest.raises(ExecutorError, match="corrupt"):
        list(run_jobs(_square, [("k0", 0)], cfg=ExecConfig(jobs=1), store=store))


@pytest.mark.parametrize("jobs", [1, 2])
def test_an_exception_in_a_job_stops_the_run_naming_the_job(jobs: int) -> None:
    with pytest.raises(JobError, match="job seed-1: ValueError: bad seed"):
        list(run_jobs(_raise, [(f"seed-{i}", i) for i in range(3)], cfg=ExecConfig(jobs=jobs)))


def test_a_worker_that_dies_costs_its_job_one_retry(tmp_path: Path) -> None:
    work = [(i, (i, str(tmp_path))) for i in range(6)]
    out = dict(run_jobs(_die_once, work, cfg=ExecConfig(jobs=2)))
    assert out == {i: i + 100 for i in range(6)}
    assert (tmp_path / "tried-3").exists()


def test_a_job_whose_worker_dies_twice_is_reported_after_the_others_are_stored(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "s", {})
    with pytest.raises(JobsFailed, match=r"1 job\(s\) lost their worker twice.*\(2\)"):
        list(run_jobs(_always_die, [(i, i) for i in range(5)], cfg=ExecConfig(jobs=2), store=store))
    assert {i for i in range(5) if store.has(i)} == {0, 1, 3, 4}


def test_save_npz_gives_the_same_bytes_for_the_same_arrays(tmp_path: Path) -> None:
    arrays = {"a": np.arange(12, dtype=np.float32).reshape(3, 4), "b": np.array("sha")}
    p1, p2 = save_npz(tmp_path / "1.npz", **arrays), save_npz(tmp_path / "2.npz", **arrays)
    assert p1.read_bytes() == p2.read_bytes()
    with np.load(p1) as z:
        assert np.array_equal(z["a"], arrays["a"]) and str(z["b"]) == "sha"


def test_ray_missing_is_one_line(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import importlib.util

    from app.cli.main import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    assert main(["data", "planner", "--flights", "1", "--ray", "--out", "/nonexistent/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ray needs ray" in err[0] and "uds[cluster]" in err[0]


def _bad_init(_payload: Any) -> None:
    raise ValueError("dronet.onnx: corrupt")


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_worker_whose_init_fails_is_one_error_not_a_death_to_retry(jobs: int) -> None:
    with pytest.raises((ExecutorError, ValueError), match="dronet.onnx: corrupt"):
        list(run_jobs(_square, [(i, i) for i in range(4)], init=_bad_init, cfg=ExecConfig(jobs=jobs)))


def _mark(args: tuple[int, str]) -> int:
    """Leaves a file saying it ran; job 0 is slow, so the others could run far ahead of it."""
    i, folder = args
    if i == 0:
        time.sleep(1.5)
    (Path(folder) / f"ran-{i}").write_text("")
    return i


def test_in_order_a_job_starts_at_most_two_per_worker_past_the_one_awaited(tmp_path: Path) -> None:
    it = run_jobs(_mark, [(i, (i, str(tmp_path))) for i in range(30)], cfg=ExecConfig(jobs=2), ordered=True)
    assert next(it) == (0, 0)
    ran = len(list(tmp_path.glob("ran-*")))
    assert ran <= 2 * 2, f"{ran} jobs ran while the first was awaited"
    assert [k for k, _ in it] == list(range(1, 30))


def _alive(pid: int) -> bool:
    """Running, not a zombie (an exited worker whose new parent has not reaped it yet has ended)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return not stat.parent.parent.exists()  # no /proc: kill(pid, 0) is all there is


def test_the_workers_end_when_the_driver_is_killed(tmp_path: Path) -> None:
    # A driver killed by a signal never shuts its pool down; its two workers, each mid-job, must not go on.
    driver = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
              "from sim_bridge.jobs import ExecConfig, run_jobs\n"
              "from test_jobs import _note_pid_and_wait\n"
              f"list(run_jobs(_note_pid_and_wait, [(i, (i, {str(tmp_path)!r})) for i in range(2)], "
              "cfg=ExecConfig(jobs=2)))\n")
    proc = subprocess.Popen([sys.executable, "-c", driver], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("*.pid"))) < 2:
            assert proc.poll() is None, "the driver ended before its workers started"
            assert time.monotonic() < deadline, "the workers did not start in 120 s"
            time.sleep(0.05)
        pids = [int(p.read_text()) for p in tmp_path.glob("*.pid")]
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids), "a worker outlived its driver by 30 s"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
