"""Polynomial-accuracy pruning (eqs. 11-13): threshold logic, paper vs robust errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from koopman_models.fit import pruning


def test_prune_mask_hand_made_errors() -> None:
    # 0: constant (error 0), 1-2: protected order-one, 3-6: products.
    errors = np.array([0.0, 0.1, 0.3, 0.2, 0.5, 0.3, np.nan])
    protected = np.array([False, True, True, False, False, False, False])
    assert pruning.pruning_threshold(errors, protected) == pytest.approx(0.3)
    keep = pruning.prune_mask(errors, protected)
    # eq. 13 keeps ε <= ε̄ (0.3 itself is kept), drops 0.5 and NaN.
    np.testing.assert_array_equal(keep, [True, True, True, True, False, True, False])
    # integer positions are accepted and give the same mask
    np.testing.assert_array_equal(pruning.prune_mask(errors, [1, 2]), keep)


def test_prune_mask_always_keeps_constant_and_protected() -> None:
    errors = np.array([5.0, 0.01, 9.0, 0.02, 0.001])
    protected = np.array([False, True, True, False, False])
    keep = pruning.prune_mask(errors, protected, constant_index=0)
    np.testing.assert_array_equal(keep, [True, True, True, True, True])
    keep = pruning.prune_mask(np.array([5.0, 0.01, 0.02, 0.03]), [1], constant_index=0)
    np.testing.assert_array_equal(keep, [True, True, False, False])
    keep = pruning.prune_mask(np.array([5.0, 0.01, 0.02]), [1], constant_index=None)
    np.testing.assert_array_equal(keep, [False, True, False])


def test_prune_mask_errors() -> None:
    with pytest.raises(ValueError, match="no protected"):
        pruning.prune_mask(np.ones(3), np.zeros(3, dtype=bool))
    with pytest.raises(ValueError, match="shape"):
        pruning.prune_mask(np.ones(3), np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="out of range"):
        pruning.prune_mask(np.ones(3), [5])
    with pytest.raises(ValueError, match="unknown pruning variant"):
        pruning.accuracy_errors(
            np.ones((3, 1)), np.ones((3, 1)), None, np.eye(1), None, variant="x"
        )


def test_order_one_mask() -> None:
    alpha = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 0]])
    np.testing.assert_array_equal(pruning.order_one_mask(alpha), [False, True, True, False, False])


def test_accuracy_errors_residual_definition() -> None:
    rng = np.random.default_rng(0)
    px, u = rng.normal(size=(50, 3)), rng.normal(size=(50, 1))
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    py = px @ A.T + u @ B.T + 0.01 * rng.normal(size=(50, 3))
    res = np.abs(py - px @ A.T - u @ B.T)
    np.testing.assert_allclose(
        pruning.accuracy_errors(px, py, u, A, B, variant="paper"), np.mean(res / np.abs(py), 0)
    )
    np.testing.assert_allclose(
        pruning.accuracy_errors(px, py, u, A, B, variant="robust"), res.mean(0) / py.std(0)
    )
    np.testing.assert_allclose(
        pruning.accuracy_errors(px, py, u, A, B, variant="absolute"), res.mean(0)
    )


def _fit_errors(psi: np.ndarray, variant: str) -> np.ndarray:
    """LS fit of Ψ(y) ≈ A Ψ(x) on consecutive samples of a lifted signal, then eq. (11)."""
    px, py = psi[:-1], psi[1:]
    w, *_ = scipy.linalg.lstsq(px, py)
    return pruning.accuracy_errors(px, py, None, w.T, None, variant=variant)


def _zero_crossing_basis(offset: float) -> np.ndarray:
    # A noisy rotation: ψ1 = cos + offset, ψ2 = sin + offset; both cross zero when |offset| < 1.
    rng = np.random.default_rng(1)
    k = np.arange(400)
    c = np.cos(0.05 * k) + 1e-3 * rng.normal(size=k.size)
    s = np.sin(0.05 * k) + 1e-3 * rng.normal(size=k.size)
    return np.column_stack([np.ones_like(c), c + offset, s + offset])


def test_paper_variant_blows_up_at_zero_crossings_robust_does_not() -> None:
    crossing = _zero_crossing_basis(0.0)
    shifted = _zero_crossing_basis(3.0)  # same signal, never near zero
    paper_x, paper_s = _fit_errors(crossing, "paper"), _fit_errors(shifted, "paper")
    robust_x, robust_s = _fit_errors(crossing, "robust"), _fit_errors(shifted, "robust")
    # Same dynamics, same noise: the robust error is the same for both (affine invariance) ...
    np.testing.assert_allclose(robust_x[1:], robust_s[1:], rtol=1e-8)
    # ... and small; the paper's error of the zero-crossing sin is dominated by |ψ(y)| ≈ 0.
    assert robust_x[2] < 5e-3
    assert paper_x[2] > 10 * paper_s[2]
    # consequence for the threshold: with cos and sin protected, the paper's ε̄ is set by the
    # zero crossing and lets through far worse observables than the robust one.
    assert pruning.pruning_threshold(paper_x, [1, 2]) > 10 * pruning.pruning_threshold(
        paper_s, [1, 2]
    )


def test_robust_threshold_is_family_invariant_on_pendulum_data() -> None:
    """Order-one elements of all families are affine in the variable: same robust ε̄."""
    from _pendulum_data import make_rollouts

    from koopman_models import PQEDMD

    train = make_rollouts(5, 0)
    thr = {}
    for fam in ("legendre", "hermite", "laguerre"):
        for variant in ("robust", "paper"):
            m = PQEDMD(fam, 3, 0.9, trig=[2], prune=variant).fit(train)
            thr[fam, variant] = m.fit_info_["pruning_threshold"]
            # constant and order-one elements survive pruning
            assert np.sum(np.abs(m.indices_).sum(axis=1) == 1) == m.indices_.shape[1]
            assert np.all(m.indices_[m.constant_index_] == 0)
    robust = [thr[f, "robust"] for f in ("legendre", "hermite", "laguerre")]
    paper = [thr[f, "paper"] for f in ("legendre", "hermite", "laguerre")]
    np.testing.assert_allclose(robust, robust[0], rtol=1e-6)
    assert max(paper) / min(paper) > 1.01  # eq. (11) depends on the family's zero crossings


def test_paper_variant_exact_zero_is_finite() -> None:
    px = np.array([[1.0, 0.5], [1.0, 0.2], [1.0, -0.1]])
    py = np.array([[1.0, 0.2], [1.0, 0.0], [1.0, 0.3]])  # an exact zero in ψ_1(y)
    w, *_ = scipy.linalg.lstsq(px, py)
    err = pruning.accuracy_errors(px, py, None, w.T, None, variant="paper")
    assert np.all(np.isfinite(err)) and err[1] > 1e100
    assert np.all(np.isfinite(pruning.accuracy_errors(px, py, None, w.T, None)))
