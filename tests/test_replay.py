"""Record and replay: a simulated flight recorded with --record, re-run tick by tick by `uds replay`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main


def _record(tmp: Path, transport: str, track: str = "paper") -> Path:
    out = tmp / transport
    assert main(["sim", "--planner", "uds", "--transport", transport, "--track", track, "--seed", "1000000",
                 "--noise", "paper", "--record", str(out), "--quiet"]) == 0
    return out / "flight.rec"


@pytest.fixture(scope="module")
def lockstep_recording(recorded_flight: Path) -> Path:
    return recorded_flight / "flight.rec"


def _replay(rec: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, dict[str, object]]:
    capsys.readouterr()
    code = main(["replay", str(rec), "--json", *extra])
    return code, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_recorded_flight_replays_with_the_same_decision_on_every_tick(
        lockstep_recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    meta = json.loads((lockstep_recording / "meta.json").read_text())
    assert meta["frames_dropped"] == 0 and meta["failure"] is None
    assert meta["frames_written"] == len(list((lockstep_recording / "frames").glob("*.png"))) > 100
    code, r = _replay(lockstep_recording, capsys)
    ticks = sum(1 for _ in (lockstep_recording / "ticks.jsonl").open())
    assert code == 0 and r["decisions_differing"] == 0 and r["frames_missing"] == 0
    assert r["ticks"] == ticks and r["decisions"] > 100 and r["max_pose_diff"] == 0.0


@pytest.mark.e2e
def test_a_real_time_mavlink_flight_replays_the_same(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from test_fly_e2e import TWO_GATES  # a two-gate course: a short real-time flight

    track = tmp_path / "two.json"
    track.write_text(json.dumps(TWO_GATES))
    rec = _record(tmp_path, "mavlink", str(track))
    code, r = _replay(rec, capsys)
    assert code == 0 and r["decisions_differing"] == 0 and r["decisions"] > 50, r


@pytest.mark.parametrize("case", ["missing", "not-a-recording", "no-log"])
def test_an_unreadable_recording_is_one_line_and_exit_2(case: str, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "x.rec"
    if case != "missing":
        rec.mkdir()
        (rec / "meta.json").write_text("{\"format\": \"something-else\"}" if case == "not-a-recording" else
                                       json.dumps({"format": "uds-recording", "version": 1, "log": "/nope.jsonl"}))
        (rec / "ticks.jsonl").write_text("")
    assert main(["replay", str(rec)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("uds replay: error:"), err


@pytest.mark.slow
def test_another_switcher_is_asked_what_it_would_have_chosen(
        lockstep_recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import csv

    out = tmp_path / "replay"
    code, r = _replay(lockstep_recording, capsys, "--switcher", "models/weights/switcher_paper.npz",
                      "--out", str(out))
    with (out / "ticks.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == r["decisions"] and (out / "result.json").is_file()
    differing = sum(row["same"] == "0" for row in rows)
    assert differing == r["decisions_differing"] and (code == 0) == (differing == 0)
    assert differing > 0  # the paper's recipe picks otherwise somewhere on a 14 s race
