"""`uds train dronet --style-weight FAMILY=W`: the draw probabilities and the flag's parsing."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from app.cli.training import style_weight
from models.training.train_dronet import sampling_weights


def test_a_weighted_family_is_drawn_that_many_times_as_often() -> None:
    styles = np.array(["classic"] * 100 + ["dim"] * 100 + ["clutter"] * 200)
    p = sampling_weights(styles, (("classic", 3.0),))
    assert np.isclose(p.sum(), 1.0)
    assert np.isclose(p[0] / p[150], 3.0) and np.isclose(p[150], p[300])
    draws = styles[np.random.default_rng(0).choice(len(styles), size=60_000, p=p)]
    # classic: 300 of 600 weight units, so half of the draws
    assert abs(float(np.mean(draws == "classic")) - 0.5) < 0.01


def test_a_family_the_set_lacks_or_a_bad_weight_is_refused() -> None:
    styles = np.array(["dim", "clutter"])
    with pytest.raises(ValueError, match="no training frame is in that style family"):
        sampling_weights(styles, (("classic", 3.0),))
    with pytest.raises(ValueError, match="must be > 0"):
        sampling_weights(styles, (("dim", 0.0),))


@pytest.mark.parametrize("text", ["classic", "classic=", "=3", "classic=-1", "classic=nan", "classic=x"])
def test_the_flag_wants_family_equals_a_positive_weight(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="FAMILY=W"):
        style_weight(text)
    assert style_weight("classic=2.5") == ("classic", 2.5)
