"""Scaling and tensor-product bases: product structure, exact recovery, jacobian, guards."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.special as sp

from koopman_models.bases.basis import AffineScaling, PolynomialBasis, reference_interval
from koopman_models.bases.indices import full_tensor_indices, pq_indices
from koopman_models.bases.polynomials import FAMILIES, get_family

SCIPY = {
    "hermite": lambda k, t: sp.eval_hermite(k, t),
    "legendre": lambda k, t: sp.eval_legendre(k, t),
    "laguerre": lambda k, t: sp.eval_laguerre(k, t),
    "chebyshev_t": lambda k, t: sp.eval_chebyt(k, t),
    "chebyshev_u": lambda k, t: sp.eval_chebyu(k, t),
    "gegenbauer": lambda k, t: sp.eval_gegenbauer(k, 1.5, t),
    "jacobi": lambda k, t: sp.eval_jacobi(k, 5.0, 3.0, t),
}


def raw_data(rng: np.random.Generator, n: int = 200, m: int = 4) -> np.ndarray:
    """Variables of very different scales and offsets, like x [m], θ [rad], ω [rad/s]."""
    scales = np.array([0.3, 3.0, 12.0, 1e-3, 250.0, 1.0])[:m]
    offsets = np.array([0.0, 3.1, -5.0, 1e-3, 1e3, -0.5])[:m]
    return offsets + scales * rng.normal(size=(n, m))


@pytest.mark.parametrize("family", FAMILIES)
def test_columns_are_products_of_scipy_univariates(family):
    rng = np.random.default_rng(0)
    alpha = pq_indices(3, 5, 1.1)
    basis = PolynomialBasis(family, alpha)
    t = rng.uniform(-1.0, 1.0, size=(50, 3))
    got = basis(t)
    ref = np.ones((50, alpha.shape[0]))
    for j in range(3):
        ref *= SCIPY[family](alpha[None, :, j], t[:, j : j + 1])
    scale = np.abs(ref).max(axis=0)
    assert np.all(np.abs(got - ref) <= 1e-12 * (np.abs(ref) + scale))
    assert basis.n_observables == alpha.shape[0]
    assert np.all(got[:, basis.constant_index] == 1.0)


def test_shapes_with_leading_axes_and_single_samples():
    basis = PolynomialBasis("legendre", pq_indices(3, 3, 1.0))
    t = np.random.default_rng(1).uniform(-1, 1, size=(2, 5, 3))
    out = basis(t)
    assert out.shape == (2, 5, basis.n_observables)
    assert np.array_equal(out[1, 3], basis(t[1, 3]))
    assert basis.jacobian(t).shape == (2, 5, basis.n_observables, 3)
    const = PolynomialBasis("legendre", [[0, 0]])
    assert const(np.zeros((4, 2))).tolist() == [[1.0]] * 4
    with pytest.raises(ValueError, match="3 variables"):
        basis(np.zeros((4, 2)))


def test_paper_example_hermite_basis_values():
    # Hermite, p = 3, q = 0.7, two variables: 1, 2x1, 2x2, 4x1²-2, 4x1x2, 4x2²-2 (eq. 15).
    basis = PolynomialBasis("hermite", pq_indices(2, 3, 0.7))
    x1, x2 = 0.3, -1.7
    expected = [1, 2 * x1, 2 * x2, 4 * x1**2 - 2, 4 * x1 * x2, 4 * x2**2 - 2]
    np.testing.assert_allclose(basis(np.array([x1, x2])), expected, rtol=1e-14)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("mode", ["domain", "standard", "none"])
def test_recovery_is_exact_for_every_family(family, mode):
    rng = np.random.default_rng(2)
    e = raw_data(rng, m=4)
    scaling = AffineScaling.for_family(family, mode=mode).fit(e)
    basis = PolynomialBasis(family, pq_indices(4, 3, 0.9), scaling)
    psi = basis.lift(e)
    rec_e = basis.recovery_matrix(to="e")
    rec_t = basis.recovery_matrix()
    assert rec_e.shape == rec_t.shape == (4, basis.n_observables)
    span = e.max(axis=0) - e.min(axis=0)
    assert np.all(np.abs(psi @ rec_e.T - e) <= 1e-12 * (np.abs(e).max(axis=0) + span))
    t = scaling.transform(e)
    assert np.all(np.abs(psi @ rec_t.T - t) <= 1e-12 * (1 + np.abs(t).max(axis=0)))
    # Only the constant and the order-one elements are used.
    used = np.flatnonzero(np.any(rec_e != 0, axis=0))
    allowed = {basis.constant_index, *basis.order_one_indices.tolist()}
    assert set(used.tolist()) <= allowed


def test_recovery_absent_elements():
    # No order-one element of variable 1: no exact linear recovery.
    basis = PolynomialBasis("legendre", [[0, 0], [1, 0], [0, 2]])
    assert basis.order_one_index(1) == -1
    assert basis.recovery_matrix() is None
    # Legendre's P1 = t needs no constant for t ...
    no_const = PolynomialBasis("legendre", [[1, 0], [0, 1], [1, 1]])
    assert no_const.constant_index == -1
    np.testing.assert_array_equal(no_const.recovery_matrix(), [[1, 0, 0], [0, 1, 0]])
    # ... but Laguerre's L1 = 1 - t does.
    assert PolynomialBasis("laguerre", [[1, 0], [0, 1]]).recovery_matrix() is None


def test_order_one_positions_of_a_graded_set():
    basis = PolynomialBasis("jacobi", pq_indices(6, 4, 0.7))
    assert basis.constant_index == 0
    assert basis.order_one_indices.tolist() == [1, 2, 3, 4, 5, 6]
    assert basis.order_one_index(-1) == 6
    with pytest.raises(IndexError):
        basis.order_one_index(6)
    assert basis.total_degree[0] == 0 and np.all(basis.total_degree[1:7] == 1)


@pytest.mark.parametrize("family", ["hermite", "laguerre", "jacobi", "chebyshev_u"])
def test_jacobian_matches_finite_differences(family):
    rng = np.random.default_rng(3)
    basis = PolynomialBasis(family, pq_indices(3, 4, 1.0))
    t = rng.uniform(-0.9, 0.9, size=(7, 3))
    jac = basis.jacobian(t)
    h = 1e-6
    for j in range(3):
        dt = np.zeros(3)
        dt[j] = h
        fd = (basis(t + dt) - basis(t - dt)) / (2 * h)
        scale = 1 + np.abs(basis(t)).max()
        assert np.max(np.abs(jac[:, :, j] - fd)) < 1e-7 * scale


def test_subset_consistency():
    rng = np.random.default_rng(4)
    e = raw_data(rng, m=3)
    scaling = AffineScaling().fit(e)
    basis = PolynomialBasis("chebyshev_t", pq_indices(3, 4, 0.9), scaling)
    full = basis.lift(e)
    mask = rng.random(basis.n_observables) < 0.5
    mask[[0, *basis.order_one_indices]] = True
    sub = basis.subset(mask)
    assert sub.n_observables == int(mask.sum())
    np.testing.assert_array_equal(sub.lift(e), full[:, mask])
    np.testing.assert_allclose(sub.lift(e) @ sub.recovery_matrix("e").T, e, atol=1e-12 * 30)
    pos = np.array([5, 0, 2])
    np.testing.assert_array_equal(basis.subset(pos)(e[:3]), basis(e[:3])[:, pos])
    assert sub.scaling is scaling and sub.family == basis.family
    with pytest.raises(ValueError, match="mask"):
        basis.subset(mask[:-1])


def test_memory_guard_refuses_before_allocating():
    basis = PolynomialBasis("legendre", full_tensor_indices(6, 2))  # d = 729
    # A broadcast view: 1e8 samples cost no memory here; the result would need ~583 GB.
    t = np.broadcast_to(np.zeros(6), (10**8, 6))
    with pytest.raises(ValueError, match=r"N=100000000.*d=729.*583200000000 bytes"):
        basis(t)
    small = PolynomialBasis("legendre", pq_indices(2, 3, 1.0), max_bytes=1000)
    small(np.zeros((20, 2)))  # 20 * 6 * 8 = 960 bytes
    with pytest.raises(ValueError, match="max_bytes=1000"):
        small(np.zeros((21, 2)))
    with pytest.raises(ValueError, match="bytes"):
        small.jacobian(np.zeros((20, 2)))


def test_bad_indices():
    with pytest.raises(ValueError, match="duplicate"):
        PolynomialBasis("legendre", [[0, 0], [1, 0], [1, 0]])
    with pytest.raises(ValueError, match="non-negative"):
        PolynomialBasis("legendre", [[0, 0], [-1, 0]])
    with pytest.raises(ValueError, match=r"\(d, m\)"):
        PolynomialBasis("legendre", [0, 1])
    with pytest.raises(ValueError, match="unknown polynomial family"):
        PolynomialBasis("bessel", [[0]])
    with pytest.raises(ValueError, match="scaling has 2"):
        PolynomialBasis("legendre", [[0]], AffineScaling().fit(np.zeros((3, 2))))


def test_basis_config_round_trip():
    e = raw_data(np.random.default_rng(5), m=2)
    basis = PolynomialBasis(
        get_family("jacobi", a=1.5, b=-0.5), pq_indices(2, 4, 0.8), AffineScaling().fit(e)
    )
    again = PolynomialBasis.from_config(json.loads(json.dumps(basis.get_config())))
    np.testing.assert_array_equal(again.lift(e), basis.lift(e))
    assert again.family == basis.family


# -- AffineScaling ---------------------------------------------------------------------------
def test_domain_scaling_maps_the_training_range():
    e = raw_data(np.random.default_rng(6), m=4)
    for family in FAMILIES:
        lo, hi = reference_interval(family)
        t = AffineScaling.for_family(family).fit_transform(e)
        np.testing.assert_allclose(t.min(axis=0), lo, atol=1e-12)
        np.testing.assert_allclose(t.max(axis=0), hi, atol=1e-12)
    assert reference_interval("laguerre") == (0.0, 4.0)
    assert reference_interval("hermite") == (-1.0, 1.0)


def test_standard_and_none_scalings():
    e = raw_data(np.random.default_rng(7), m=3)
    t = AffineScaling("standard").fit_transform(e)
    np.testing.assert_allclose(t.mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(t.std(axis=0), 1, atol=1e-12)
    s = AffineScaling("none").fit(e)
    np.testing.assert_array_equal(s.transform(e), e)


@pytest.mark.parametrize("mode", ["domain", "standard"])
def test_constant_variable_does_not_divide_by_zero(mode):
    e = np.column_stack([np.linspace(0, 1, 9), np.full(9, 7.5)])
    s = AffineScaling(mode, interval=(0.0, 4.0)).fit(e)
    assert s.scale_[1] == 1.0
    t = s.transform(e)
    assert np.all(np.isfinite(t))
    assert np.all(t[:, 1] == (2.0 if mode == "domain" else 0.0))
    np.testing.assert_allclose(s.inverse(t), e, rtol=1e-15)


def test_scaling_inverse_config_and_errors():
    e = raw_data(np.random.default_rng(8), m=3)
    s = AffineScaling().fit(e)
    np.testing.assert_allclose(s.inverse(s.transform(e)), e, rtol=1e-13, atol=1e-13)
    again = AffineScaling.from_config(json.loads(json.dumps(s.get_config())))
    np.testing.assert_array_equal(again.transform(e), s.transform(e))
    assert AffineScaling.from_config(AffineScaling().get_config()).scale_ is None
    with pytest.raises(RuntimeError, match="not fitted"):
        AffineScaling().transform(e)
    bad = e.copy()
    bad[4, 2] = np.nan
    with pytest.raises(ValueError, match="variable 2 at sample 4"):
        AffineScaling().fit(bad)
    with pytest.raises(ValueError, match="mode"):
        AffineScaling("minmax")
    with pytest.raises(ValueError, match="interval"):
        AffineScaling(interval=(1.0, -1.0))
    with pytest.raises(ValueError, match="3 variables"):
        s.transform(e[:, :2])
