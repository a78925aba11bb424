"""Univariate families against scipy.special (values, derivatives, order-one coefficients)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.special as sp

from koopman_models.bases.polynomials import FAMILIES, PolynomialFamily, get_family

MAX_DEGREE = 8

# (name, params, scipy value k -> pi_k(t), scipy derivative k -> pi_k'(t) via a classical identity)
CASES = [
    ("hermite", {}, lambda k, t: sp.eval_hermite(k, t),
     lambda k, t: 2 * k * sp.eval_hermite(k - 1, t)),
    ("legendre", {}, lambda k, t: sp.eval_legendre(k, t),
     lambda k, t: (k + 1) / 2 * sp.eval_jacobi(k - 1, 1.0, 1.0, t)),
    ("laguerre", {}, lambda k, t: sp.eval_laguerre(k, t),
     lambda k, t: -sp.eval_genlaguerre(k - 1, 1.0, t)),
    ("laguerre", {"alpha": 0.5}, lambda k, t: sp.eval_genlaguerre(k, 0.5, t),
     lambda k, t: -sp.eval_genlaguerre(k - 1, 1.5, t)),
    ("chebyshev_t", {}, lambda k, t: sp.eval_chebyt(k, t),
     lambda k, t: k * sp.eval_chebyu(k - 1, t)),
    ("chebyshev_u", {}, lambda k, t: sp.eval_chebyu(k, t),
     lambda k, t: 2 * sp.eval_gegenbauer(k - 1, 2.0, t)),
    ("gegenbauer", {}, lambda k, t: sp.eval_gegenbauer(k, 1.5, t),
     lambda k, t: 3.0 * sp.eval_gegenbauer(k - 1, 2.5, t)),
    ("gegenbauer", {"alpha": 0.7}, lambda k, t: sp.eval_gegenbauer(k, 0.7, t),
     lambda k, t: 1.4 * sp.eval_gegenbauer(k - 1, 1.7, t)),
    ("jacobi", {}, lambda k, t: sp.eval_jacobi(k, 5.0, 3.0, t),
     lambda k, t: (k + 9) / 2 * sp.eval_jacobi(k - 1, 6.0, 4.0, t)),
    ("jacobi", {"a": -0.5, "b": 0.5}, lambda k, t: sp.eval_jacobi(k, -0.5, 0.5, t),
     lambda k, t: (k + 1) / 2 * sp.eval_jacobi(k - 1, 0.5, 1.5, t)),
    ("jacobi", {"a": 0.0, "b": 0.0}, lambda k, t: sp.eval_legendre(k, t),
     lambda k, t: (k + 1) / 2 * sp.eval_jacobi(k - 1, 1.0, 1.0, t)),
]  # fmt: skip


def points(name: str, rng: np.random.Generator) -> np.ndarray:
    if name == "hermite":
        return rng.normal(0.0, 1.5, 64)
    if name == "laguerre":
        return rng.uniform(0.0, 8.0, 64)
    return rng.uniform(-1.1, 1.1, 64)


def assert_close(got: np.ndarray, ref: np.ndarray) -> None:
    """rtol 1e-12, with an absolute floor of 1e-12 × the largest |value| of that degree
    (values near a root have no meaningful relative accuracy)."""
    scale = np.maximum(np.abs(ref).max(axis=0, keepdims=True), 1.0)
    assert np.all(np.abs(got - ref) <= 1e-12 * (np.abs(ref) + scale)), np.max(
        np.abs(got - ref) / (np.abs(ref) + scale)
    )


@pytest.mark.parametrize(("name", "params", "value", "deriv"), CASES)
def test_values_and_derivatives_match_scipy(name, params, value, deriv):
    rng = np.random.default_rng(1)
    t = points(name, rng)
    fam = get_family(name, **params)
    got = fam.evaluate(t, MAX_DEGREE)
    assert got.shape == (t.size, MAX_DEGREE + 1)
    ref = np.stack([value(k, t) for k in range(MAX_DEGREE + 1)], axis=-1)
    assert_close(got, ref)
    assert np.all(got[:, 0] == 1.0)
    dref = np.stack([np.zeros_like(t)] + [deriv(k, t) for k in range(1, MAX_DEGREE + 1)], axis=-1)
    assert_close(fam.derivative(t, MAX_DEGREE), dref)
    v2, d2 = fam.evaluate_with_derivative(t, MAX_DEGREE)
    assert np.array_equal(v2, got) and np.array_equal(d2, fam.derivative(t, MAX_DEGREE))
    tab, dtab = fam.table_with_derivative(t, MAX_DEGREE)
    assert np.array_equal(tab.T, got) and np.array_equal(dtab.T, d2)


@pytest.mark.parametrize(
    ("name", "params", "c0c1"),
    [
        ("hermite", {}, (0.0, 2.0)),
        ("legendre", {}, (0.0, 1.0)),
        ("laguerre", {}, (1.0, -1.0)),
        ("laguerre", {"alpha": 2.0}, (3.0, -1.0)),
        ("chebyshev_t", {}, (0.0, 1.0)),
        ("chebyshev_u", {}, (0.0, 2.0)),
        ("gegenbauer", {"alpha": 0.75}, (0.0, 1.5)),
        ("jacobi", {}, (1.0, 5.0)),
        ("jacobi", {"a": 0.5, "b": 2.0}, (-0.75, 2.25)),
    ],
)
def test_order_one(name, params, c0c1):
    fam = get_family(name, **params)
    assert fam.order_one() == c0c1
    t = np.linspace(-3, 3, 13)
    c0, c1 = c0c1
    assert np.array_equal(fam.evaluate(t, 1)[:, 1], c0 + c1 * t)


def test_low_degrees_and_shapes():
    fam = get_family("legendre")
    assert fam.evaluate(np.array([0.3, 0.4]), 0).tolist() == [[1.0], [1.0]]
    assert fam.evaluate(np.zeros((2, 3)), 2).shape == (2, 3, 3)
    assert fam.derivative(np.array([0.3]), 1).tolist() == [[0.0, 1.0]]
    with pytest.raises(ValueError, match="max_degree"):
        fam.evaluate(np.zeros(2), -1)
    with pytest.raises(ValueError, match="max_degree"):
        fam.evaluate(np.zeros(2), 2.5)


def test_family_registry_and_identity():
    assert FAMILIES == (
        "hermite", "legendre", "laguerre", "chebyshev_t", "chebyshev_u", "gegenbauer", "jacobi"
    )  # fmt: skip
    for name in FAMILIES:
        fam = get_family(name)
        assert isinstance(fam, PolynomialFamily) and fam.name == name
        assert PolynomialFamily.from_config(fam.get_config()) == fam
        assert hash(get_family(name)) == hash(fam)
    assert get_family("jacobi").params == {"a": 5.0, "b": 3.0}
    assert get_family("gegenbauer").params == {"alpha": 1.5}
    assert get_family("Chebyshev-T").name == "chebyshev_t"
    assert get_family("jacobi", a=1) != get_family("jacobi")
    assert get_family("hermite").domain == (-np.inf, np.inf)
    assert get_family("laguerre").domain == (0.0, np.inf)
    assert get_family("legendre").domain == (-1.0, 1.0)
    fam = get_family("hermite")
    assert get_family(fam) is fam
    with pytest.raises(AttributeError):
        fam.name = "legendre"
    p = fam.params
    p["x"] = 1
    assert fam.params == {}


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("bessel", {}, "hermite, legendre, laguerre"),
        ("gegenbauer", {"alpha": 0.0}, "alpha"),
        ("gegenbauer", {"alpha": -0.5}, "alpha"),
        ("jacobi", {"a": -1.0}, "a must be > -1"),
        ("jacobi", {"b": -2.0}, "b must be > -1"),
        ("jacobi", {"c": 1.0}, "unknown parameter"),
        ("laguerre", {"alpha": -1.0}, "alpha"),
        ("hermite", {"alpha": 1.0}, "unknown parameter"),
        ("jacobi", {"a": float("nan")}, "finite"),
        ("jacobi", {"a": "5"}, "real number"),
    ],
)
def test_bad_names_and_parameters(name, params, match):
    with pytest.raises(ValueError, match=match):
        get_family(name, **params)


@pytest.mark.parametrize("name", FAMILIES)
def test_families_pickle_round_trip(name):
    """joblib workers pickle families: the copy equals and evaluates like the original."""
    import pickle

    family = get_family(name)
    copy = pickle.loads(pickle.dumps(family))
    assert copy == family and copy.params == family.params
    t = np.linspace(-1.0, 1.0, 7)
    np.testing.assert_array_equal(copy.evaluate(t, 4), family.evaluate(t, 4))
