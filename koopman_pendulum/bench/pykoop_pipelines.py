"""pykoop's pipelines of the benchmark, and pykoop's own multi-step score of any predictor.

Pipelines (:func:`make_pipeline`), each ``AnglePreprocessor(θ)`` (θ -> cos θ, sin θ) first:

``polynomial``
    ``PolynomialLiftingFn(order)`` of state and input together: monomials of ``[x, u]`` up to
    ``order``, so the lifted input holds ``u ψ(x)`` products (pykoop's lifted inputs).
``bilinear``
    ``SplitPipeline(lifting_functions_state=[PolynomialLiftingFn(order)],
    lifting_functions_input=None)`` then ``BilinearInputLiftingFn()``: the state monomials
    ``ψ(x)`` (no constant), and as inputs ``[u, u ⊗ ψ(x)]``: the same bilinear form as
    ``PQEDMD(inputs="bilinear")``, ``z⁺ = A z + B u + Σ_i u_i N_i z``. The strongest pykoop
    pipeline for this plant (``/work/shared/DESIGN.md``, known pitfalls).

Both with ``Edmd(alpha)`` (Tikhonov-regularised least squares).

Score (:func:`pykoop_score`): ``pykoop.score_trajectory`` (negative mean squared error over all
states and samples, initial condition excluded, ``n_steps``: the first steps only, None: the
whole episode, as ``KoopmanPipeline.score`` does) of each method's own open-loop prediction
``x̂_k`` against ``x_k``, with θ's error taken on the circle. pykoop 2.0.1's pipeline scorer
(``KoopmanPipeline.score`` / ``make_scorer``) pairs ``x̂_k`` with ``x_{k+1}`` (its
``shift_episodes`` shifts the expected states, ``predict_trajectory`` does not); with
``pykoop_alignment=True`` the wrapper reproduces that pairing, which is how the tests show it
computes pykoop's number.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "LIFTINGS",
    "PIPELINE_ORDERS",
    "make_pipeline",
    "pipeline_matrix",
    "pykoop_score",
]

#: pykoop lifting of each pipeline (module docstring).
LIFTINGS: tuple[str, ...] = ("polynomial", "bilinear")
#: Orders per lifting. The bilinear order 4 has 125 lifted states and 126 lifted inputs with
#: θ as cos θ, sin θ (251 regressors): fewer than the 1110 training pairs of the smallest
#: protocol; the polynomial order 4 of [x, u] is 209 regressors of the same data but was never
#: selected at order 3 in the benchmark, so it is left out.
PIPELINE_ORDERS: dict[str, tuple[int, ...]] = {"polynomial": (1, 2, 3), "bilinear": (1, 2, 3, 4)}


def make_pipeline(lifting: str, order: int, alpha: float, angles: Sequence[int] = (2,)) -> Any:
    """An unfitted ``pykoop.KoopmanPipeline`` of ``lifting`` (module docstring).

    Parameters
    ----------
    lifting : {"polynomial", "bilinear"}
    order : int
        Polynomial order of the lifting (1: the state itself).
    alpha : float
        Tikhonov weight of ``pykoop.Edmd``.
    angles : sequence of int
        States given to ``AnglePreprocessor`` (empty: no preprocessing).

    Raises
    ------
    ValueError
        On an unknown ``lifting``.
    """
    import pykoop  # optional dependency (the bench extra), only here

    if lifting not in LIFTINGS:
        raise ValueError(f"unknown pykoop lifting {lifting!r}; expected one of {LIFTINGS}")
    steps: list[tuple[str, Any]] = []
    if len(angles):
        steps.append(("angle", pykoop.AnglePreprocessor(angle_features=np.asarray(angles))))
    poly = pykoop.PolynomialLiftingFn(order=int(order))
    if lifting == "polynomial":
        steps.append(("poly", poly))
    else:
        split = pykoop.SplitPipeline(
            lifting_functions_state=[("poly", poly)], lifting_functions_input=None
        )
        steps += [("split", split), ("bilinear", pykoop.BilinearInputLiftingFn())]
    return pykoop.KoopmanPipeline(lifting_functions=steps, regressor=pykoop.Edmd(alpha=alpha))


def pipeline_matrix(rollouts: Sequence[Any], final_state: bool = False) -> np.ndarray:
    """pykoop's data matrix: episode index, state, input, one row per snapshot.

    ``final_state``: also the last state ``x_T`` of each rollout (with its last input repeated,
    never used as an input), so that pykoop's shift yields every pair of the rollout.
    """
    rows = []
    for ep, (s, u, _) in enumerate(rollouts):
        states = s if final_state else s[:-1]
        inputs = np.vstack([u, u[-1:]]) if final_state else u
        rows.append(np.column_stack([np.full(len(states), ep), states, inputs]))
    return np.vstack(rows)


Predictor = Callable[[np.ndarray, np.ndarray], np.ndarray]


def pykoop_score(
    predict: Predictor,
    rollouts: Sequence[Any],
    *,
    n_steps: int | None = None,
    angles: Sequence[int] = (2,),
    pykoop_alignment: bool = False,
) -> float:
    """pykoop's multi-step score (``score_trajectory``, negative MSE) of ``predict`` on
    ``rollouts``: each rollout predicted open loop from its first state with its inputs.

    Parameters
    ----------
    predict : callable
        ``(x0 (n,), u (T, r)) -> x̂ (T+1, n)``.
    rollouts : sequence of (states (T+1, n), inputs (T, r), dt)
    n_steps : int, optional
        Score the first ``n_steps`` predicted steps of each episode only (pykoop's argument).
    angles : sequence of int
        States whose error is taken on the circle (the prediction's angle replaced by the true
        one plus the wrapped difference).
    pykoop_alignment : bool
        Pair ``x̂_k`` with ``x_{k+1}`` over ``k = 1 … T-2``, as pykoop 2.0.1's
        ``KoopmanPipeline.score`` does on :func:`pipeline_matrix` of the same rollouts.

    Returns
    -------
    float
        The score (greater is better; NaN when a prediction is not finite, pykoop's
        ``error_score``).
    """
    import pykoop  # optional dependency, only here

    pred_rows, true_rows = [], []
    for ep, (s, u, _) in enumerate(rollouts):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                xh = np.array(predict(s[0], u), dtype=float)
            except (ValueError, FloatingPointError, np.linalg.LinAlgError, OverflowError):
                xh = np.full(s.shape, np.nan)
            if pykoop_alignment:
                xh, xt = xh[: len(u) - 1], s[1 : len(u)]
            else:
                xt = s
            for j in angles:
                d = np.angle(np.exp(1j * (xh[:, j] - xt[:, j])))
                xh[:, j] = xt[:, j] + d
        episode = np.full((len(xt), 1), ep)
        pred_rows.append(np.hstack([episode, xh]))
        true_rows.append(np.hstack([episode, xt]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # FitFailedWarning on a diverged prediction
        return float(
            pykoop.score_trajectory(
                np.vstack(pred_rows),
                np.vstack(true_rows),
                n_steps=n_steps,
                episode_feature=True,
            )
        )
