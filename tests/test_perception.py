"""The perception component, ONNX export/parity and `uds eval perception`, on a tiny freshly trained pair.

`uds train perception` runs end to end here (a few steps): DroNet, CovNet on it, covnet.pt, ONNX export.
The shipped weights are checked in tests/test_shipped_weights.py.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from models.runtime.perception import (
    SEQ_LEN,
    Perception,
    PerceptionEstimate,
    PerceptionLoadError,
    load_perception,
)
from models.training.dataset import gen_config, generate
from models.training.eval_styles import GOALS
from sim_bridge.jobs import ExecConfig

ONE = ExecConfig(jobs=1)  # the data in this process


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    data = tmp_path_factory.mktemp("data")
    for split in ("train", "val", "test"):  # enough clean training frames for the novelty fit (> 64)
        generate(gen_config("dronet", split, 240 if split == "train" else 24), data / f"dronet_{split}",
                 progress=False, jobs=ONE)
        generate(gen_config("covnet", split, 4), data / f"covnet_{split}", progress=False, jobs=ONE)
    out = tmp_path_factory.mktemp("weights")
    rc = main(["train", "perception", "--data", str(data), "--out", str(out), "--epochs", "1", "--covnet-epochs",
               "1", "--max-steps", "3", "--batch-size", "8", "--fp32", "--quiet"])
    assert rc == 0
    return data, out


def _frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 200, 200, 3), dtype=np.uint8)


@pytest.mark.slow
def test_train_perception_writes_all_files(tiny: tuple[Path, Path]) -> None:
    _, out = tiny
    for name in ("dronet.pt", "covnet.pt", "covnet_nll.pt", "dronet.onnx", "covnet.onnx", "novelty.npz"):
        assert (out / name).is_file(), name


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_ring_buffer_warms_up_then_reports_variances(tiny: tuple[Path, Path], backend: str) -> None:
    _, out = tiny
    ext = "onnx" if backend == "onnx" else "pt"
    p = load_perception(backend, out / f"dronet.{ext}", out / f"covnet.{ext}")
    ests = [p.step(img) for img in _frames(SEQ_LEN + 2)]
    assert all(e.warming_up and e.var is None for e in ests[:SEQ_LEN - 1])
    assert all(not e.warming_up and e.var is not None and all(v > 0 for v in e.var) for e in ests[SEQ_LEN - 1:])
    assert p.buffered == SEQ_LEN
    p.reset()
    assert p.step(_frames(1)[0]).warming_up


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_novelty_raises_the_variances_only_on_unfamiliar_frames(tiny: tuple[Path, Path], tmp_path: Path,
                                                                backend: str) -> None:
    """σ² = CovNet's σ² · max(1, ν): the same networks without the statistics give CovNet's own."""
    import shutil

    _, out = tiny
    ext = "onnx" if backend == "onnx" else "pt"
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in (f"dronet.{ext}", f"covnet.{ext}"):
        shutil.copy(out / name, bare / name)
    with_nu = load_perception(backend, weights_dir=out)
    without = load_perception(backend, weights_dir=bare)
    assert with_nu.novelty is not None and without.novelty is None
    from models.training.dataset import load_frames

    frames = np.concatenate([load_frames(tiny[0] / "dronet_test").images[:SEQ_LEN + 4], _frames(4, seed=9)])
    seen = []
    for img in frames:
        a, b = with_nu.step(img), without.step(img)
        assert a.novelty is not None and b.novelty is None
        if a.var is None:
            continue
        assert b.var is not None
        np.testing.assert_allclose(a.var, np.asarray(b.var) * max(1.0, a.novelty), rtol=1e-5)
        seen.append(a.novelty)
    assert max(seen) > 1.0  # random pixels are unlike any rendered frame


@pytest.mark.slow
def test_statistics_need_the_features_and_the_same_dronet(tiny: tuple[Path, Path], tmp_path: Path) -> None:
    import shutil

    from models.runtime.novelty import load_novelty

    _, out = tiny
    with pytest.raises(PerceptionLoadError, match="another DroNet"):  # the shipped DroNet with these statistics
        load_perception("onnx", novelty=out / "novelty.npz")
    assert load_novelty(out / "novelty.npz", load_perception("onnx", weights_dir=out).meta.dronet_sha256)
    old = tmp_path / "old"
    old.mkdir()
    for name in ("covnet.onnx", "novelty.npz"):
        shutil.copy(out / name, old / name)
    import onnx
    import torch

    from models.nets.dronet import load_dronet
    from models.training.export_onnx import _export, _set_meta

    dronet, _, _ = load_dronet(out / "dronet.pt")  # an export from before the features: 5 outputs
    _export(dronet, torch.zeros(1, 3, 200, 200), old / "dronet.onnx", "images", "out")
    _set_meta(old / "dronet.onnx", {p.key: p.value for p in onnx.load(str(out / "dronet.onnx")).metadata_props
                                    if p.key != "uds_features"})
    with pytest.raises(PerceptionLoadError, match="exported without the features"):
        load_perception("onnx", weights_dir=old)


@pytest.mark.slow
def test_onnx_matches_torch_within_1e4(tiny: tuple[Path, Path]) -> None:
    _, out = tiny
    pt = load_perception("torch", out / "dronet.pt", out / "covnet.pt")
    ox = load_perception("onnx", out / "dronet.onnx", out / "covnet.onnx")
    for img in _frames(SEQ_LEN + 4, seed=3):
        a, b = pt.step(img), ox.step(img)
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-4, rtol=0)
        assert abs(a.gate_prob - b.gate_prob) <= 1e-4
        if a.var is not None:
            assert b.var is not None
            np.testing.assert_allclose(pt.backend.covnet(np.zeros((12, 4), np.float32)),
                                       ox.backend.covnet(np.zeros((12, 4), np.float32)), atol=1e-4)
            np.testing.assert_allclose(a.var, b.var, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_step_is_thread_safe(tiny: tuple[Path, Path]) -> None:
    """Concurrent steps are serialised: the buffer ends full and every call returns a whole estimate."""
    _, out = tiny
    p = load_perception("onnx", out / "dronet.onnx", out / "covnet.onnx")
    frames = _frames(8)
    results: list[PerceptionEstimate] = []
    lock = threading.Lock()

    def worker(k: int) -> None:
        for j in range(6):
            e = p.step(frames[(k + j) % len(frames)])
            with lock:
                results.append(e)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert len(results) == 24 and p.buffered == SEQ_LEN
    assert sum(not e.warming_up for e in results) == 24 - (SEQ_LEN - 1)


@pytest.mark.slow
def test_bad_frames_and_nan_outputs(tiny: tuple[Path, Path]) -> None:
    _, out = tiny
    p = load_perception("onnx", out / "dronet.onnx", out / "covnet.onnx")
    with pytest.raises(ValueError, match=r"\(200, 200, 3\) uint8"):
        p.step(np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        p.step(np.zeros((200, 200, 3), np.float32))

    class NanBackend:
        meta = p.meta

        def dronet(self, image_rgb: np.ndarray) -> np.ndarray:
            return np.full(5, np.nan, np.float32)

        def covnet(self, seq_norm: np.ndarray) -> np.ndarray:  # pragma: no cover - never reached
            return np.ones(4, np.float32)

    q = Perception(NanBackend())
    e = q.step(_frames(1)[0])
    assert e.fault is not None and "non-finite" in e.fault and not e.gate_visible and q.buffered == 0


@pytest.mark.slow
def test_bad_weight_files_are_one_line_errors(tiny: tuple[Path, Path], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    _, out = tiny
    with pytest.raises(PerceptionLoadError, match="no such ONNX file"):
        load_perception("onnx", tmp_path / "x.onnx", out / "covnet.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(PerceptionLoadError, match="corrupt"):
        load_perception("onnx", bad, out / "covnet.onnx")
    with pytest.raises(PerceptionLoadError, match="architecture"):
        load_perception("onnx", out / "covnet.onnx", out / "covnet.onnx")
    with pytest.raises(PerceptionLoadError, match="another DroNet"):  # covnet.pt was trained on another DroNet
        load_perception("torch", Path("models/weights/dronet.pt"), out / "covnet.pt")
    with pytest.raises(PerceptionLoadError, match="backend"):
        load_perception("tensorrt")
    assert main(["export", "onnx", "--dronet", str(tmp_path / "none.pt"), "--covnet", str(out / "covnet.pt"),
                 "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such weights file" in err[0]


@pytest.mark.slow
def test_export_cli_reports_parity(tiny: tuple[Path, Path], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    _, out = tiny
    assert main(["export", "onnx", "--dronet", str(out / "dronet.pt"), "--covnet", str(out / "covnet.pt"),
                 "--out-dir", str(tmp_path), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["max_abs_diff_dronet"] <= 1e-4 and res["max_abs_diff_covnet"] <= 1e-4


@pytest.mark.slow
def test_eval_perception_json_has_the_contract_keys(tiny: tuple[Path, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    data, out = tiny
    shapes = tmp_path / "shapes"
    generate(gen_config("dronet", "test", 24, styles=("shapes",)), shapes / "dronet_test", progress=False, jobs=ONE)
    rc = main(["eval", "perception", "--data", str(data), "--dronet", str(out / "dronet.pt"), "--covnet",
               str(out / "covnet.pt"), "--jobs", "1", "--quiet", "--json", "--out", str(tmp_path),
               "--figure", str(tmp_path / "noise.png"), "--cards", str(tmp_path / "cards"),
               "--compare-covnet", str(out / "covnet_nll.pt"), "--held-out", str(shapes),
               "--compare-dronet", str(out / "dronet.pt")])
    assert rc == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["frames"] == 24
    for key in ("mae_clean", "mae_disturbed"):
        assert set(res["dronet"][key]) == {"r_m", "theta_deg", "psi_deg", "phi_deg"}
    for key in ("mean_z2", "coverage_1sigma", "coverage_2sigma", "spearman"):
        assert set(res["covnet"][key]) == {"r", "theta", "psi", "phi"}
    assert "disturbed_to_clean_var_ratio" in res["covnet"]
    vis = res["dronet"]["visibility"]
    assert vis["empty_frames"] + vis["other_gate_frames"] + vis["gate_frames"] == 24
    assert set(res["dronet"]["held_out"]["by_style"]) == {"shapes"}
    assert res["dronet"]["held_out"]["all"]["frames"] == 24
    assert res["dronet_other"]["dronet"]["by_style"] == res["dronet"]["by_style"]  # the same DroNet, compared
    assert set(res["goals"]) == set(GOALS)
    assert all(g["met"] in (True, False, None) for g in res["goals"].values())
    in_dist = res["goals"]["r_mae_clean_2_10m_in_distribution_m"]
    assert in_dist["value"] == res["dronet"]["mae_clean_visible_2_10m"]["r_m"]
    assert (tmp_path / "result.json").is_file()
    assert "covnet_other" in res
    for name in ("dronet.md", "covnet.md", "dronet.card.json", "covnet.card.json"):
        assert (tmp_path / "cards" / name).stat().st_size > 200
    if res.get("figure"):
        assert Path(res["figure"]).stat().st_size > 1000


def test_eval_perception_missing_data_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "perception", "--data", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "meta.json" in err[0]


@pytest.mark.slow
def test_novelty_fit_measures_the_held_out_style_and_writes_its_card(tiny: tuple[Path, Path],
                                                                     tmp_path: Path) -> None:
    data, out = tiny
    shapes = tmp_path / "shapes"
    generate(gen_config("dronet", "test", 24, styles=("shapes",)), shapes / "dronet_test", progress=False, jobs=ONE)
    card = tmp_path / "novelty.md"
    assert main(["train", "novelty", "--data", str(data), "--dronet", str(out / "dronet.pt"), "--out",
                 str(tmp_path), "--held-out", str(shapes), "--card", str(card), "--quiet"]) == 0
    figures = json.loads((tmp_path / "novelty.card.json").read_text())
    assert set(figures["splits"]) == {"val", "test", "held_out"}
    assert figures["splits"]["held_out"]["frames"] == 24
    text = card.read_text()
    assert "held-out style" in text and "--held-out" in text and (tmp_path / "novelty.npz").is_file()
