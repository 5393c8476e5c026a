"""`uds log plot` and `uds log csv` on a real flight log (a lock-step race flown by the flight program)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import pytest

from app.cli import main


@pytest.fixture(scope="module")
def flight_log(recorded_flight: Path) -> Path:
    return recorded_flight / "flight.jsonl"


@pytest.mark.slow
def test_the_plot_is_drawn_from_a_real_log(flight_log: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "plot", str(flight_log), "--to", str(tmp_path / "f.png"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    png = cv2.imread(r["out"])
    assert png is not None and png.shape[1] >= 1200
    assert r["states"] > 50 and r["ticks"] > 50 and r["ending"].startswith("landed")


@pytest.mark.slow
def test_the_csv_has_every_state_and_tick_in_time_order(flight_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    assert main(["log", "csv", str(flight_log), "--to", str(out)]) == 0
    records = [json.loads(line) for line in flight_log.read_text().splitlines()]
    with out.open(newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == sum(r["kind"] in ("state", "tick") for r in records)
    t = [float(r["t_s"]) for r in table]
    assert t == sorted(t)
    ticks = [r for r in table if r["kind"] == "tick"]
    assert {r["strategy"] for r in ticks} <= {"min-vel", "min-acc", "min-jerk", "min-jerk-stop", "safe"}
    assert any(r["var_sum"] for r in ticks)


@pytest.mark.parametrize("content", [None, "", "not json\n", '{"kind":"start","t_s":0}\n'])
def test_a_log_without_a_flight_is_one_line_and_exit_2(content: str | None, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "f.jsonl"
    if content is not None:
        log.write_text(content)
    for what in ("plot", "csv"):
        assert main(["log", what, str(log)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("uds log: error:"), err
