"""The renderer's style families: the classic look unchanged, every other family different, one held out."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.frames import rot_z
from models.training.flights import family_of
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.scene import HELD_OUT_FAMILY, STYLE_FAMILIES, TRAINING_FAMILIES, SceneStyle
from sim_bridge.world.tracks import random_track


def _view(seed: int, family: str) -> tuple[np.ndarray, object]:
    track = random_track(seed)
    g = track.gates[0]
    out = Renderer(track, CameraConfig(), seed, distractors=6, family=family).render(
        g.pos - 4.0 * rot_z(g.yaw_rad)[:, 0] + np.array([0.0, 0.3, 0.3]), rot_z(g.yaw_rad + 0.1), 0)
    return out.image_rgb, out.gate_visibility


def test_the_held_out_family_is_never_a_training_family() -> None:
    assert HELD_OUT_FAMILY in STYLE_FAMILIES and HELD_OUT_FAMILY not in TRAINING_FAMILIES
    assert set(TRAINING_FAMILIES) | {HELD_OUT_FAMILY} <= set(STYLE_FAMILIES)
    draws = {family_of(s, TRAINING_FAMILIES) for s in range(200)}
    assert draws == set(TRAINING_FAMILIES)  # every training family is drawn, the held-out one never
    assert family_of(7, ("classic",)) == "classic"


def test_patterns_is_opt_in_and_leaves_the_training_draws_as_they_were() -> None:
    # the shipped networks' data (`--styles training`) was drawn over these four, in this order
    assert TRAINING_FAMILIES == ("classic", "backdrop", "clutter", "dim")
    assert "patterns" in STYLE_FAMILIES and "patterns" not in TRAINING_FAMILIES
    style = SceneStyle.for_family("patterns", np.random.default_rng(4))
    assert style.backdrop == "patterns" and style.family == "patterns"


def test_classic_is_the_default_and_draws_what_random_draws() -> None:
    a, _ = _view(5, "classic")
    track = random_track(5)
    g = track.gates[0]
    b = Renderer(track, CameraConfig(), 5, distractors=6).render(
        g.pos - 4.0 * rot_z(g.yaw_rad)[:, 0] + np.array([0.0, 0.3, 0.3]), rot_z(g.yaw_rad + 0.1), 0).image_rgb
    np.testing.assert_array_equal(a, b)
    rng1, rng2 = np.random.default_rng(3), np.random.default_rng(3)
    assert SceneStyle.for_family("classic", rng1) == SceneStyle.random(rng2)


@pytest.mark.parametrize("family", [f for f in STYLE_FAMILIES if f != "classic"])
def test_every_family_renders_the_same_gate_differently(family: str) -> None:
    classic, vis_c = _view(11, "classic")
    img, vis = _view(11, family)
    assert img.shape == classic.shape and img.dtype == np.uint8
    assert np.mean(np.abs(img.astype(int) - classic.astype(int))) > 5.0  # another look
    assert vis is not None and vis_c is not None
    assert vis.in_front and vis.frac_in_view == pytest.approx(vis_c.frac_in_view, abs=0.05)  # the same geometry
    np.testing.assert_array_equal(img, _view(11, family)[0])  # deterministic


def test_clutter_hides_parts_of_some_gates() -> None:
    hidden = []
    for seed in range(12):
        track = random_track(seed)
        r = Renderer(track, CameraConfig(), seed, family="clutter")
        for k, g in enumerate(track.gates[:4]):
            d = rot_z(g.yaw_rad)[:, 0]
            for back in (2.0, 3.5, 5.0):
                for lat in (-1.0, 0.0, 1.0):
                    pos = g.pos - back * d + lat * rot_z(g.yaw_rad)[:, 1]
                    vis = r.render(pos, rot_z(g.yaw_rad), k).gate_visibility
                    assert vis is not None
                    hidden.append(vis.frac_unoccluded < 0.97)
    assert 0.02 < np.mean(hidden) < 0.6


def test_unknown_family_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown style family"):
        SceneStyle.for_family("photoreal", np.random.default_rng(0))
