"""The shipped networks on a small fixed-seed set of held-out flights (test seeds), with generous bounds.

The full figures come from `uds eval perception` (model cards); these only catch a broken or stale model.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from models.nets.dronet import load_dronet
from models.runtime.perception import load_perception
from models.runtime.version import file_sha256
from models.training.flights import draw_flight, fly
from models.training.train_dronet import BASELINE_NOISE_MAX, pose_errors

W = Path(__file__).resolve().parents[1] / "models" / "weights"


def _first_seed(start: int, preset: str) -> int:
    return next(s for s in range(start, start + 200) if draw_flight(s).preset == preset)


def _by_episode(flight: list, pick: Any) -> tuple[list, list]:  # type: ignore[type-arg]
    """The shipped perception over a flight: pick(frame, estimate) for frames outside / inside a disturbance
    episode (the presets' sensor noise counts as outside); a pick of None skips the frame."""
    p = load_perception("onnx")
    clean: list[Any] = []
    disturbed: list[Any] = []
    for f in flight:
        e = p.step(f.image_rgb)
        lv = np.asarray(f.levels)
        value = pick(f, e)
        if value is None:
            continue
        (clean if not np.any(lv[:5]) and lv[5] <= BASELINE_NOISE_MAX else disturbed).append(value)
    return clean, disturbed


@pytest.fixture(scope="module")
def heavy_flight() -> list:  # type: ignore[type-arg]
    return list(fly(_first_seed(800_000, "heavy"), every=1))


def test_cards_describe_the_shipped_files() -> None:
    for name, files in (("dronet", ("dronet.pt",)), ("covnet", ("covnet.pt",))):
        card = json.loads((W / f"{name}.card.json").read_text())
        assert card["sha256"] == file_sha256(W / files[0]), f"{name}.card.json is stale: rerun uds eval perception"
    c = json.loads((W / "covnet.card.json").read_text())
    assert c["dronet_sha256"] == file_sha256(W / "dronet.pt")


def test_switcher_card_describes_the_shipped_switcher() -> None:
    from models.runtime.switcher import load_switcher

    card = json.loads((W / "switcher.card.json").read_text())
    assert card["sha256"] == file_sha256(W / "switcher.pt"), "switcher.card.json is stale: rerun uds eval switcher"
    assert card["npz_sha256"] == file_sha256(W / "switcher.npz")
    _, meta = load_switcher(W / "switcher.npz")
    assert meta["source_sha256"] == card["sha256"], "switcher.npz was exported from another switcher.pt"


@pytest.mark.slow
def test_dronet_beats_a_constant_prediction(heavy_flight: list) -> None:  # type: ignore[type-arg]
    import torch

    model, norm, _ = load_dronet(W / "dronet.pt")
    frames = [f for f in heavy_flight if f.vis_code in (0, 1) and f.pixels >= 20]
    assert len(frames) > 50
    x = torch.from_numpy(np.stack([f.image_rgb for f in frames])).permute(0, 3, 1, 2).float()
    with torch.no_grad():
        pred = norm.denormalise(model(x)[:, :4]).double().numpy()
    true = np.array([f.pose for f in frames])
    err = pose_errors(pred, true).mean(axis=0)
    const = pose_errors(np.broadcast_to(np.asarray(norm.mean), true.shape).copy(), true).mean(axis=0)
    assert err[0] < 0.5 * const[0] and err[0] < 0.8  # metres
    assert np.all(err[1:] < 0.6 * const[1:])


@pytest.mark.slow
def test_covnet_variance_rises_with_disturbance(heavy_flight: list) -> None:  # type: ignore[type-arg]
    clean, disturbed = _by_episode(heavy_flight, lambda f, e: e.var_sum
                                   if e.var is not None and f.vis_code in (0, 1) else None)
    assert len(clean) > 10 and len(disturbed) > 10
    assert np.mean(disturbed) > 1.5 * np.mean(clean)


@pytest.mark.slow
def test_onnx_and_torch_agree_on_real_frames(heavy_flight: list) -> None:  # type: ignore[type-arg]
    a, b = load_perception("torch"), load_perception("onnx")
    for f in heavy_flight[:16]:
        ea, eb = a.step(f.image_rgb), b.step(f.image_rgb)
        np.testing.assert_allclose(ea.pose, eb.pose, atol=1e-4)
        if ea.var is not None:
            np.testing.assert_allclose(ea.var, eb.var, rtol=1e-3, atol=1e-4)


def test_novelty_statistics_belong_to_the_shipped_dronet() -> None:
    from models.runtime.novelty import load_novelty

    card = json.loads((W / "novelty.card.json").read_text())
    model = load_novelty(W / "novelty.npz", file_sha256(W / "dronet.pt"))
    assert card["dronet_sha256"] == model.dronet_sha256 and card["fit_frames"] == model.fit_frames
    assert load_perception("onnx").novelty is not None  # the shipped ONNX export carries the features


@pytest.mark.slow
def test_novelty_rises_on_disturbed_frames(heavy_flight: list) -> None:  # type: ignore[type-arg]
    clean, disturbed = _by_episode(heavy_flight, lambda f, e: e.novelty)
    assert len(clean) + len(disturbed) == len(heavy_flight)  # every frame has its novelty
    assert len(clean) > 10 and len(disturbed) > 10
    assert np.median(clean) < 1.0 < np.mean(disturbed)
