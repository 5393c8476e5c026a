"""Boundary conditions of the planners' polynomials (paper Eqs. 3–5) as hypothesis properties."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.core import polynomials as poly

pos = arrays(np.float64, 3, elements=st.floats(-50, 50))
vel = arrays(np.float64, 3, elements=st.floats(-10, 10))
acc = arrays(np.float64, 3, elements=st.floats(-20, 20))
dur = st.floats(0.2, 10.0)
TOL = 1e-9


@given(pos, pos, dur)
def test_linear_meets_end_points(p0, pf, t_f) -> None:
    c = poly.linear(p0, pf, t_f)
    assert np.allclose(poly.evaluate(c, 0.0), p0, atol=TOL, rtol=0)
    assert np.allclose(poly.evaluate(c, t_f), pf, atol=TOL, rtol=0)


@given(pos, vel, pos, vel, dur)
def test_cubic_meets_p_and_v(p0, v0, pf, vf, t_f) -> None:
    c = poly.cubic(p0, v0, pf, vf, t_f)
    for t, p, v in ((0.0, p0, v0), (t_f, pf, vf)):
        ps, vs, _ = poly.sample(c, t)
        assert np.allclose(ps, p, atol=TOL, rtol=0) and np.allclose(vs, v, atol=TOL, rtol=0)


@pytest.mark.slow
@given(pos, vel, acc, pos, vel, acc, dur)
def test_quintic_meets_p_v_a(p0, v0, a0, pf, vf, af, t_f) -> None:
    c = poly.quintic(p0, v0, a0, pf, vf, af, t_f)
    for t, p, v, a in ((0.0, p0, v0, a0), (t_f, pf, vf, af)):
        ps, vs, as_ = poly.sample(c, t)
        assert np.allclose(ps, p, atol=TOL, rtol=0)
        assert np.allclose(vs, v, atol=TOL, rtol=0)
        assert np.allclose(as_, a, atol=TOL, rtol=0)


@given(pos, vel, acc, pos, dur)
def test_quintic_to_rest_ends_at_rest(p0, v0, a0, pf, t_f) -> None:
    c = poly.quintic(p0, v0, a0, pf, np.zeros(3), np.zeros(3), t_f)
    _, v, a = poly.sample(c, t_f)
    assert np.allclose(v, 0.0, atol=TOL) and np.allclose(a, 0.0, atol=TOL)


def test_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(0)
    c = poly.quintic(*(rng.normal(size=3) for _ in range(6)), 2.0)
    eps = 1e-6
    p, v, a = poly.sample(c, 0.7)
    assert np.allclose(v, (poly.evaluate(c, 0.7 + eps) - poly.evaluate(c, 0.7 - eps)) / (2 * eps), atol=1e-6)
    _, v_hi, _ = poly.sample(c, 0.7 + eps)
    _, v_lo, _ = poly.sample(c, 0.7 - eps)
    assert np.allclose(a, (v_hi - v_lo) / (2 * eps), atol=1e-5)


def test_closed_forms_match_linear_solve() -> None:
    rng = np.random.default_rng(1)
    p0, v0, a0, pf, vf, af = (rng.normal(size=1) for _ in range(6))
    t = 1.7
    powers = lambda t, d: [t**k if d == 0 else (np.prod(range(k - d + 1, k + 1)) * t ** (k - d) if k >= d else 0)  # noqa: E731
                           for k in range(6)]
    m = np.array([powers(0.0, 0), powers(0.0, 1), powers(0.0, 2), powers(t, 0), powers(t, 1), powers(t, 2)], float)
    ref = np.linalg.solve(m, np.concatenate([p0, v0, a0, pf, vf, af]))
    assert np.allclose(poly.quintic(p0, v0, a0, pf, vf, af, t)[0], ref, atol=1e-10)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_duration(bad: float) -> None:
    with pytest.raises(ValueError):
        poly.cubic(0, 0, 1, 0, bad)


def _sample_as_arrays(c: np.ndarray, t: float) -> tuple[np.ndarray, ...]:
    """The array form of Horner's rule, written out: what `poly.sample` must equal bit for bit."""
    def horner(k: np.ndarray) -> np.ndarray:
        out = np.zeros(k.shape[0])
        for j in range(k.shape[1] - 1, -1, -1):
            out = out * t + k[:, j]
        return out
    d1 = poly.derivative(c)
    return horner(c), horner(d1), horner(poly.derivative(d1))


@given(arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(1, 7)), elements=st.floats(-1e6, 1e6)),
       st.floats(0.0, 20.0))
def test_float_horner_is_the_array_form_bit_for_bit(c: np.ndarray, t: float) -> None:
    got, want = poly.sample(c, t), _sample_as_arrays(c, t)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape and g.tobytes() == w.tobytes()
    assert poly.evaluate(c, t).tobytes() == want[0].tobytes()
