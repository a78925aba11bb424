"""Lifting of the training data: embedding, fitted scaling, Ψ of every state once.

Snapshot pairs are taken inside each trajectory only; the rows of :math:`\\Psi(X)` and
:math:`\\Psi(Y)` are slices of one evaluation of the basis on all states (no second pass).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from koopman_models.basis import AffineScaling, PolynomialBasis
from koopman_models.data import Trajectory
from koopman_models.embeddings import Embedding
from koopman_models.polynomials import PolynomialFamily

__all__ = ["LiftedData", "lift_training_data", "scaled_range"]


@dataclass
class LiftedData:
    """The training data in the lifted coordinates.

    Attributes
    ----------
    states : ndarray, shape (N_all, n)
        Every state of every trajectory, stacked.
    inputs : ndarray, shape (N, r)
        The inputs of the snapshot pairs.
    emb : ndarray, shape (N_all, m)
        Embedded states.
    scaler : AffineScaling
        Fitted on ``emb``.
    basis : PolynomialBasis
        The full basis (before dropping and pruning).
    psi_all : ndarray, shape (N_all, d0)
    psi_x, psi_y : ndarray, shape (N, d0)
        :math:`\\Psi` at the pairs' first and second states.
    """

    states: np.ndarray
    inputs: np.ndarray
    emb: np.ndarray
    scaler: AffineScaling
    basis: PolynomialBasis
    psi_all: np.ndarray
    psi_x: np.ndarray
    psi_y: np.ndarray


def lift_training_data(
    trajs: Sequence[Trajectory],
    embedding: Embedding,
    family: PolynomialFamily,
    alpha_set: np.ndarray,
    scaling: str,
) -> LiftedData:
    """Embed, scale (fitted here) and lift every training state; ValueError on non-finite Ψ."""
    states = np.concatenate([t.states for t in trajs], axis=0)
    inputs = np.concatenate([t.inputs for t in trajs], axis=0)
    starts = np.cumsum([0] + [t.n_steps + 1 for t in trajs[:-1]])
    x_rows = np.concatenate([s + np.arange(t.n_steps) for s, t in zip(starts, trajs, strict=True)])
    emb = embedding.transform(states)
    if not np.all(np.isfinite(emb)):
        raise ValueError("the embedding produced non-finite values on the training states")
    scaler = AffineScaling.for_family(family, mode=scaling).fit(emb)
    t_all = scaler.transform(emb)
    full_basis = PolynomialBasis(family, alpha_set, scaler)
    with np.errstate(over="ignore", invalid="ignore"):  # checked just below
        psi_all = full_basis(t_all)
    if not np.all(np.isfinite(psi_all)):
        raise ValueError(
            "the basis produced non-finite values on the training data (overflow of a "
            "high-degree polynomial?); use a scaling or a smaller p"
        )
    return LiftedData(
        states=states,
        inputs=inputs,
        emb=emb,
        scaler=scaler,
        basis=full_basis,
        psi_all=psi_all,
        psi_x=psi_all[x_rows],
        psi_y=psi_all[x_rows + 1],
    )


def scaled_range(scaler: AffineScaling, emb: np.ndarray) -> np.ndarray:
    """``(2, m)`` interval of the scaled variables: the scaling's target interval in ``"domain"``
    mode (every training value lies in it), the training range of ``t`` in the other modes."""
    m = emb.shape[1]
    if scaler.mode == "domain":
        lo, hi = scaler.interval
        return np.array([np.full(m, lo), np.full(m, hi)])
    t = scaler.transform(emb)
    return np.array([t.min(axis=0), t.max(axis=0)])
