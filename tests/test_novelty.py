"""The novelty statistics (`models.runtime.novelty`): the Mahalanobis score's invariants and its file checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.runtime.novelty import FEATURE_DIM, REF_QUANTILE, fit_novelty, load_novelty
from models.runtime.npz import meta_member
from models.runtime.version import ModelLoadError

SHA = "ab" * 32


def _features(seed: int, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(FEATURE_DIM, FEATURE_DIM))  # correlated features, as a network's are
    return rng.normal(size=(n, FEATURE_DIM)) @ mix + rng.normal(size=FEATURE_DIM)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_scores_are_non_negative_and_the_reference_is_the_fit_sets_quantile(seed: int) -> None:
    f = _features(seed)
    m = fit_novelty(f, SHA)
    nu = m.d2_batch(f) / m.d2_ref
    assert np.all(nu >= 0.0)
    assert np.mean(nu <= 1.0) >= REF_QUANTILE - 1e-9
    assert abs(m.score(f[0]) - nu[0]) <= 1e-9 * max(1.0, nu[0])


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 10.0), st.floats(-5.0, 5.0))
def test_the_score_does_not_depend_on_the_features_units(seed: int, scale: float, shift: float) -> None:
    """Fitting and scoring a·f + b gives the same ν as f: the score is in the fit set's own units."""
    f, probe = _features(seed), _features(seed + 1, 20)
    a = fit_novelty(f, SHA)
    b = fit_novelty(scale * f + shift, SHA)
    np.testing.assert_allclose(b.d2_batch(scale * probe + shift) / b.d2_ref, a.d2_batch(probe) / a.d2_ref,
                               rtol=1e-4)  # the correlation matrix is ill-conditioned: float rounding


def test_a_frame_far_from_the_fit_set_scores_high() -> None:
    f = _features(0)
    m = fit_novelty(f, SHA)
    far = f.mean(0) + 6.0 * f.std(0)
    assert m.score(far) > 10.0 and m.score(f.mean(0)) < 0.1


def test_the_file_round_trips_and_bad_files_are_refused(tmp_path: Path) -> None:
    m = fit_novelty(_features(1), SHA)
    path = m.save(tmp_path / "novelty.npz")
    back = load_novelty(path, SHA)
    probe = _features(2, 5)
    np.testing.assert_array_equal(back.d2_batch(probe), m.d2_batch(probe))
    with pytest.raises(ModelLoadError, match="another DroNet"):
        load_novelty(path, "cd" * 32)
    with pytest.raises(ModelLoadError, match="no such"):
        load_novelty(tmp_path / "missing.npz", SHA)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ModelLoadError, match="corrupt"):
        load_novelty(garbage, SHA)
    bad = tmp_path / "bad.npz"
    meta = {"layer": "conv0-pool-mean", "dronet_sha256": SHA, "fit_frames": 1, "shrinkage": 0.05}
    np.savez(bad, mean=m.mean, scale=-m.scale, precision=m.precision, d2_ref=m.d2_ref, meta_json=meta_member(meta))
    with pytest.raises(ModelLoadError, match="malformed"):
        load_novelty(bad, SHA)
    strings = tmp_path / "strings.npz"  # text outside meta_json: refused before numpy reads it
    np.savez(strings, mean=m.mean, scale=m.scale, precision=m.precision, d2_ref=m.d2_ref, layer="conv0-pool-mean")
    with pytest.raises(ModelLoadError, match="not a number type"):
        load_novelty(strings, SHA)


def test_too_few_frames_is_an_error() -> None:
    with pytest.raises(ValueError, match="N > d"):
        fit_novelty(_features(0, FEATURE_DIM), SHA)


def test_the_holds_statistic_round_trips_and_is_the_score_when_absent(tmp_path: Path) -> None:
    from dataclasses import replace

    rng = np.random.default_rng(3)
    clean = rng.normal(size=(400, FEATURE_DIM))
    every = np.concatenate([clean, rng.normal(scale=4.0, size=(400, FEATURE_DIM))])  # disturbed ones too
    plain = fit_novelty(clean, SHA)
    model = replace(plain, hold=fit_novelty(every, SHA))
    loaded = load_novelty(model.save(tmp_path / "n.npz"), SHA)
    x = rng.normal(scale=4.0, size=FEATURE_DIM)  # like a disturbed training frame
    assert loaded.hold is not None and loaded.unfamiliarity(x) == pytest.approx(model.unfamiliarity(x))
    assert loaded.unfamiliarity(x) < loaded.score(x)  # unlike the clean frames, not unlike all of them
    assert plain.unfamiliarity(x) == plain.score(x)
