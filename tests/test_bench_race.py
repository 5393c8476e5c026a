"""The race benchmark's reporting: Wilson intervals, the σ²_sum-quartile agile share, the table beside the
paper's, and a 2-flight run through result.json and the three plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_bridge.bench.race import RaceBench, agile_share_by_sigma, table_md, wilson


@given(st.integers(0, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_brackets_the_rate(kn: tuple[int, int]) -> None:
    k, n = kn
    lo, hi = wilson(k, n)
    p = k / n if n else 0.5
    assert 0.0 <= lo <= p <= hi <= 1.0
    if n:
        assert hi - lo > 0.0  # never a point, even at 0/n or n/n


def test_wilson_narrows_with_more_flights() -> None:
    lo10, hi10 = wilson(5, 10)
    lo100, hi100 = wilson(50, 100)
    assert hi100 - lo100 < hi10 - lo10
    assert wilson(40, 40)[0] == pytest.approx(0.9124, abs=1e-4)  # 40/40: the lower bound is not 1


def _trace(sigma: list[float | None], strategy: list[str]) -> dict[str, Any]:
    n = len(sigma)
    return {"t_s": [k / 15 for k in range(n)], "sigma2_sum": sigma, "strategy": strategy,
            "north_m": [0.0] * n, "east_m": [0.0] * n, "end_ne_m": [0.0, 0.0]}


def test_agile_share_uses_cuts_pooled_over_methods() -> None:
    traces = {
        "a": [_trace([None, 1.0, 2.0], ["safe", "min-acc", "min-vel"]),
              _trace([3.0, 4.0], ["min-jerk", "safe"])],
        "b": [_trace([5.0, 6.0, 7.0, 8.0], ["min-acc", "min-acc", "safe", "min-jerk"])],
    }
    out = agile_share_by_sigma(traces)
    q25, q75 = np.percentile(np.arange(1.0, 9.0), [25, 75])  # the warm-up tick (None) is not pooled
    assert out["a"]["cuts"] == pytest.approx([q25, q75]) and out["b"]["cuts"] == out["a"]["cuts"]
    assert out["a"]["low"] == pytest.approx(0.5)  # σ² 1 (min-acc), 2 (min-vel)
    assert out["a"]["high"] is None  # a never flew with σ² ≥ 6.25
    assert out["b"]["low"] is None
    assert out["b"]["high"] == pytest.approx(0.5)  # σ² 7 (safe), 8 (min-jerk)


def test_agile_share_without_any_sigma() -> None:
    out = agile_share_by_sigma({"uds": [_trace([None, None], ["safe", "safe"])]})
    assert out["uds"] == {"low": None, "high": None, "cuts": None}


def _method(rate: float, ci: list[float], lap: float | None, std: float | None,
            share: dict[str, float]) -> dict[str, Any]:
    return {"flights": 10, "success_rate": rate, "success_ci95": ci, "lap_time_mean_s": lap, "lap_time_std_s": std,
            "mean_speed_m_s": 3.456, "crashes": {}, "crash_causes": {}, "planner_share": share,
            "agile_share_sigma_quartiles": {"low": 0.75, "high": 0.125, "cuts": [0.5, 2.0]}}


def test_table_puts_ours_beside_the_paper() -> None:
    result = {"flights": 10, "noise": "paper", "seed0": 1_000_000, "filter": True, "wall_time_s": 12.3,
              "methods": {"uds": _method(0.9, [0.6, 0.98], 9.87, 0.65, {"min-acc": 0.6, "safe": 0.4}),
                          "min-jerk": _method(0.3, [0.1, 0.6], 12.34, None, {"min-jerk": 1.0}),
                          "oracle": _method(1.0, [0.72, 1.0], 9.5, 0.5, {"min-vel": 1.0})}}
    md = table_md(result)
    race, share = md.split("Planner share")

    def cells(text: str) -> dict[str, list[str]]:
        return {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
                for line in text.splitlines() if line.startswith("| ")}

    rows = cells(race)
    assert rows["uds"][:6] == ["90.0 %", "60–98 %", "100.0 %", "9.87 ± 0.65", "20.15 ± 2.65", "3.46"]
    assert rows["uds"][6:8] == ["75.0 %", "12.5 %"]
    assert rows["min-jerk"][2:5] == ["10.0 %", "12.34", "19.17 ± 2.12"]
    assert rows["oracle"][2] == "—" and rows["oracle"][4] == "—"  # the paper has no oracle
    # The planner-share table: every switching method beside the paper's UDS.
    shares = cells(share)
    assert shares["strategy"] == ["uds", "oracle", "paper UDS"]
    assert shares["min-vel"] == ["0.0 %", "100.0 %", "47.8 %"]
    assert shares["safe"] == ["40.0 %", "0.0 %", "14.0 %"]
    assert "only the ordering compares" in md and "12.3 s" in md


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> tuple[RaceBench, Path]:
    from sim_bridge.bench.race import run_bench_race, write_outputs

    # min-acc crashes on seed 1,000,003 (models/cards/race/paper)
    r = run_bench_race(2, ["min-acc", "uds"], seed0=1_000_003, jobs=1, progress=False)
    out = tmp_path_factory.mktemp("bench_race")
    write_outputs(r, out)
    return r, out


@pytest.mark.slow
def test_smoke_traces(bench: tuple[RaceBench, Path]) -> None:
    r, _ = bench
    assert len(r.traces) == 4
    for f in r.traces:
        tr = f["trace"]
        n = len(tr["t_s"])
        assert n > 10 and all(len(tr[k]) == n for k in ("sigma2_sum", "strategy", "north_m", "east_m"))
        assert all(b > a for a, b in zip(tr["t_s"], tr["t_s"][1:], strict=False))
        assert any(s is not None for s in tr["sigma2_sum"])  # CovNet warms up within the race
        if f["planner"] == "min-acc":
            assert set(tr["strategy"]) <= {"min-acc", "safe"}
    for run in r.runs:
        assert run["mean_speed_m_s"] is not None and 0.5 < run["mean_speed_m_s"] < 20.0


@pytest.mark.slow
def test_smoke_outputs(bench: tuple[RaceBench, Path]) -> None:
    _, out = bench
    saved = json.loads((out / "result.json").read_text())
    assert "traces" not in saved and all("trace" not in run for run in saved["runs"])
    for m in saved["methods"].values():
        assert m["flights"] == 2 and m["mean_speed_m_s"] > 0
        a = m["agile_share_sigma_quartiles"]
        assert set(a) == {"low", "high", "cuts"} and a["cuts"][0] <= a["cuts"][1]
    assert saved["methods"]["uds"]["agile_share_sigma_quartiles"]["cuts"] == \
        saved["methods"]["min-acc"]["agile_share_sigma_quartiles"]["cuts"]
    for name in ("tradeoff.png", "sigma_timeline.png", "trajectories.png"):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 200, name
    assert not (out / "success.png").exists()
    assert "paper lap time" in (out / "table.md").read_text()


@pytest.mark.slow
def test_weights_folder_flies_the_networks_it_holds(bench: tuple[RaceBench, Path], tmp_path: Path) -> None:
    """--weights: a folder holding the shipped networks flies the same race as the default, and the result
    names the folder and every file's bytes; without the novelty statistics it flies other networks' race."""
    import hashlib
    import shutil

    from models.runtime.perception import DEFAULT_WEIGHTS, perception_files
    from sim_bridge.bench.race import run_bench_race

    shipped, _ = bench
    for name, path in perception_files("onnx").items():
        shutil.copy(path, tmp_path / name)
    r = run_bench_race(1, ["uds"], seed0=1_000_003, jobs=1, progress=False, weights_dir=tmp_path)
    assert r.weights == str(tmp_path) and shipped.weights is None
    assert r.files_sha256 == shipped.files_sha256
    assert r.files_sha256["dronet.onnx"] == hashlib.sha256((Path(DEFAULT_WEIGHTS) / "dronet.onnx").read_bytes()
                                                           ).hexdigest()
    assert r.runs == [run for run in shipped.runs if run["planner"] == "uds" and run["seed"] == 1_000_003]
    (tmp_path / "novelty.npz").unlink()
    bare = run_bench_race(1, ["uds"], seed0=1_000_003, jobs=1, progress=False, weights_dir=tmp_path)
    assert "novelty.npz" not in bare.files_sha256 and "novelty.npz" in r.files_sha256


@pytest.mark.slow
def test_a_race_in_another_style_flies_other_frames(bench: tuple[RaceBench, Path]) -> None:
    """--style: the same course and seed drawn in the held-out look flies another flight, and says so."""
    from sim_bridge.bench.race import run_bench_race

    shipped, _ = bench
    r = run_bench_race(1, ["uds"], seed0=1_000_003, jobs=1, progress=False, style="shapes")
    assert r.style == "shapes" and shipped.style == "classic"
    mine = next(f for f in shipped.traces if f["planner"] == "uds" and f["seed"] == 1_000_003)["trace"]
    assert r.traces[0]["trace"]["sigma2_sum"] != mine["sigma2_sum"], "the frames were the classic ones"
    assert "drawn in the `shapes` style" in table_md(r.to_json())
    assert "style" not in table_md(shipped.to_json()).split("\n")[0]
    with pytest.raises(ValueError, match="choose one of"):
        run_bench_race(1, ["uds"], seed0=1_000_003, jobs=1, progress=False, style="photo")


@pytest.mark.slow
def test_smoke_explains_every_crash(bench: tuple[RaceBench, Path]) -> None:
    """Every crash the referee calls gets a cause from the crash anatomy, in the result and in the table."""
    r, out = bench
    assert sum(sum(m["crashes"].values()) for m in r.methods.values()) >= 1
    for m in r.methods.values():
        assert m["flights"] == 2
        assert sum(m["crash_causes"].values()) == sum(m["crashes"].values())
    assert "crash causes" in (out / "table.md").read_text()


@pytest.mark.slow
def test_tradeoff_cli_draws_several_presets(bench: tuple[RaceBench, Path], tmp_path: Path) -> None:
    from sim_bridge.bench.plots import main

    _, out = bench
    heavy = json.loads((out / "result.json").read_text())
    heavy["noise"] = "heavy"
    (tmp_path / "heavy.json").write_text(json.dumps(heavy))
    png = tmp_path / "both.png"
    assert main(["tradeoff", str(png), str(out / "result.json"), str(tmp_path / "heavy.json")]) == 0
    assert cv2.imread(str(png)) is not None


def test_compare_pairs_races_by_method_and_seed() -> None:
    from sim_bridge.bench.compare import compare

    def result(outcomes: dict[str, list[bool]]) -> dict[str, object]:
        return {"runs": [{"planner": m, "seed": 1_000_000 + k, "success": ok, "lap_time_s": 10.0 + k if ok else None}
                         for m, oks in outcomes.items() for k, ok in enumerate(oks)]}

    rows = compare(result({"uds": [True, False, False, True], "min-acc": [True, True, True, True]}),
                   result({"uds": [True, True, True, False], "min-acc": [True, True, True, True], "new": [True]}))
    by = {r["method"]: r for r in rows}
    assert set(by) == {"uds", "min-acc"}  # a method only one side flew is left out
    assert (by["uds"]["won"], by["uds"]["lost"]) == (2, 1)
    assert by["uds"]["success_before"] == 0.5 and by["uds"]["success_after"] == 0.75
    assert by["uds"]["lap_before_s"] == 11.5 and by["uds"]["lap_after_s"] == 11.0
    assert (by["min-acc"]["won"], by["min-acc"]["lost"]) == (0, 0)


def test_cli_refuses_an_unknown_style_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli.main import main

    code = main(["bench", "race", "--flights", "1", "--style", "photo"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "--style 'photo'" in err[0] and "shapes" in err[0]
