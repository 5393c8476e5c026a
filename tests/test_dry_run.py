"""`uds dry-run`: the flight's per-tick pipeline on a video the simulator rendered, through the CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from sim_bridge.flights.clip import Clip, render_clip


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    return render_clip(tmp_path_factory.mktemp("clip") / "clip.avi", seconds=10.0, episode_onset_s=4.0,
                       episode_s=3.0)


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "frames.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_clip_gives_one_row_per_frame_and_every_output(clip: Clip, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "dry"
    assert main(["dry-run", clip.path, "--out", str(out), "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = _rows(out)
    assert len(rows) == clip.frames == summary["frames"]
    assert list(rows[0])[:10] == ["t", "r", "theta", "psi", "phi", "var_r", "var_theta", "var_psi", "var_phi",
                                  "var_sum"]
    t = np.array([float(r["t"]) for r in rows])
    assert np.all(np.diff(t) > 0) and abs(t[1] - t[0] - 1 / clip.fps) < 1e-3  # the video's own clock
    ticks = [r for r in rows if r["ticked"] == "1"]
    assert abs(len(ticks) - clip.frames / 2) <= 2  # 15 Hz on a 30 fps video
    assert {r["strategy"] for r in ticks} <= {"min-vel", "min-acc", "min-jerk", "min-jerk-stop", "safe"}
    warm = [r for r in ticks if r["var_sum"] not in ("nan", "")]
    assert len(warm) >= len(ticks) - 12  # CovNet needs 12 ticks to warm up
    inside = [float(r["var_sum"]) for r in warm if clip.episode_onset_s <= float(r["t"]) < clip.episode_end_s]
    outside = [float(r["var_sum"]) for r in warm if not clip.episode_onset_s <= float(r["t"]) < clip.episode_end_s]
    assert len(inside) > 20 and len(outside) > 20 and np.mean(inside) > np.mean(outside)  # the disturbance shows
    assert all(abs(sum(float(r[f"p_{c}"]) for c in ("min-vel", "min-acc", "min-jerk", "min-jerk-stop", "safe"))
                   - 1.0) < 1e-3 for r in warm)
    video = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == clip.frames
    png = cv2.imread(str(out / "timeline.png"))
    assert png is not None and png.shape[1] > 800
    saved = json.loads((out / "summary.json").read_text())
    assert saved == summary == json.loads((out / "result.json").read_text())
    assert summary["realtime_factor"] > 1.0 and abs(summary["fps"] - clip.fps) < 0.01  # faster than it plays
    assert summary["telemetry"] is None


def test_any_size_in_grey_is_prepared_as_in_flight(clip: Clip, tmp_path: Path) -> None:
    grey = tmp_path / "grey.avi"
    src = cv2.VideoCapture(clip.path)
    w = cv2.VideoWriter(str(grey), cv2.VideoWriter_fourcc(*"MJPG"), clip.fps, (320, 240), False)
    for _ in range(60):
        ok, frame = src.read()
        assert ok
        w.write(cv2.cvtColor(cv2.resize(frame, (320, 240)), cv2.COLOR_BGR2GRAY))
    w.release()
    out = tmp_path / "dry"
    assert main(["dry-run", str(grey), "--out", str(out), "--quiet", "--no-plot"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 60 and summary["native_hw"] == [240, 320]
    assert not (out / "timeline.png").exists()


def test_telemetry_feeds_the_vehicle_state(tmp_path: Path) -> None:
    short = render_clip(tmp_path / "short.avi", seconds=2.0, episode_onset_s=0.5, episode_s=1.0)
    tel = tmp_path / "tel.csv"
    lines = ["t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,qw,qx,qy,qz,p_rad_s,q_rad_s,r_rad_s"]
    lines += [f"{t:.2f},{2.0 * t:.3f},0,-2,2,0,0,1,0,0,0,0,0,0.1" for t in np.arange(0.0, 3.01, 0.1)]
    tel.write_text("\n".join(lines) + "\n")
    out = tmp_path / "dry"
    assert main(["dry-run", short.path, "--telemetry", str(tel), "--out", str(out), "--quiet", "--no-plot"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["telemetry"] == str(tel) and summary["frames"] == short.frames


@pytest.mark.parametrize("case", ["missing", "corrupt", "telemetry-header", "telemetry-values", "no-out"])
def test_bad_input_is_one_line_and_exit_2(case: str, clip: Clip, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    video, extra = clip.path, []
    if case == "missing":
        video = str(tmp_path / "nothing.mp4")
    elif case == "corrupt":
        video = str(tmp_path / "corrupt.mp4")
        Path(video).write_bytes(b"\x00\x01not a video" * 100)
    elif case.startswith("telemetry"):
        tel = tmp_path / "tel.csv"
        tel.write_text("time,x\n0,1\n" if case == "telemetry-header" else
                       "t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,qw,qx,qy,qz,p_rad_s,q_rad_s,r_rad_s\n"
                       "0,1,2,3,4,5,6,1,0,0,0,0,0,zero\n")
        extra = ["--telemetry", str(tel)]
    args = ["dry-run", video, *extra, "--quiet", "--no-plot"] + ([] if case == "no-out" else
                                                                 ["--out", str(tmp_path / "o")])
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("uds dry-run: error:"), err
