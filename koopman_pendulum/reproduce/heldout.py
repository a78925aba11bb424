"""Held-out rollouts of a re-lifted fit: every clipping margin and trajectory in one loop.

A sweep evaluates the candidates of one fit (they differ only in ``relift_margin``) one after the
other, and the held-out hook predicts every evaluation trajectory on its own for each margin: with
three margins and four trajectories, twelve rollouts of up to 10× a test rollout whose cost per
step is the overhead of numpy calls, not arithmetic. :func:`relifted_predictions` runs them as the
columns of one rollout, the loop of :func:`koopman_models.predict.relift.relifted_rollout` with a
clipping box per column. The elementwise steps are the same operations column by column; the one
product whose rounding depends on the batch (``G Ψ``: a matrix-vector product for one trajectory, a
matrix-matrix product for several) is done column by column as the matrix-vector product of a
single rollout. So every prediction is ``model.predict(x0, u)`` of its own trajectory, bit for bit
(``tests/test_reproduce.py`` and the full run's tables check it).

The predictions of a fit are kept for the next candidates of the same fit only (one entry,
recognised by the evaluation sets and the fitted arrays themselves, which the candidates of one
fit share); a rollout that raises leaves nothing behind.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["relifted_predictions"]

_FITTED = ("A_", "B_", "N_", "C_")
#: The last fit's evaluation sets and arrays, and its predictions by margin, then by set.
_LAST: dict[str, Any] = {}


def relifted_predictions(
    model: Any, evalsets: dict[str, list[Any]], margins: Sequence[float]
) -> dict[str, list[np.ndarray]] | None:
    """``model``'s open-loop predictions of every ``evalsets`` trajectory (``(states, inputs,
    dt)`` tuples), computed for all ``margins`` of its fit at once and kept for them.

    None when the shared loop does not apply: not a re-lifted model, or a margin (the model's
    or one of ``margins``) without a clipping box; the caller predicts one trajectory at a time.
    """
    if getattr(model, "predictor", None) != "relifted":
        return None
    mus = tuple(dict.fromkeys([model.relift_margin, *margins]))
    if any(mu is None for mu in mus) or any(model.relift_box(mu) is None for mu in mus):
        return None
    arrays = (evalsets, *(getattr(model, k) for k in _FITTED))
    cached = _LAST.get("arrays")
    if (
        cached is None
        or any(a is not b for a, b in zip(arrays, cached, strict=True))
        or model.relift_margin not in _LAST["preds"]
    ):
        _LAST.clear()
        _LAST["preds"] = _predict_all(model, evalsets, mus)
        _LAST["arrays"] = arrays  # the objects themselves: their ids cannot be reused meanwhile
    return _LAST["preds"][model.relift_margin]


def _predict_all(
    model: Any, evalsets: dict[str, list[Any]], mus: tuple[float, ...]
) -> dict[float, dict[str, list[np.ndarray]]]:
    """Predictions by margin and evaluation set, from one rollout with a column per pair."""
    trajs = [(name, t) for name, ts in evalsets.items() for t in ts]
    lengths = [len(np.asarray(t[1])) for _, t in trajs]
    n_cols = len(mus) * len(trajs)
    x0 = np.empty((n_cols, model.n_states_))
    u = np.zeros((n_cols, max(lengths), model.n_inputs_))
    boxes = []
    for col, (mu, (_, t)) in enumerate((mu, tr) for mu in mus for tr in trajs):
        x0[col] = np.asarray(t[0], dtype=float)[0]
        inputs = np.asarray(t[1], dtype=float)
        u[col, : len(inputs)] = inputs.reshape(len(inputs), -1)
        boxes.append(model.relift_box(mu))
    x_hat = _columnwise_rollout(model, x0, u, boxes)
    out: dict[float, dict[str, list[np.ndarray]]] = {}
    col = 0
    for mu in mus:
        per_set: dict[str, list[np.ndarray]] = {name: [] for name in evalsets}
        for (name, _), n in zip(trajs, lengths, strict=True):
            per_set[name].append(x_hat[col, : n + 1])
            col += 1
        out[mu] = per_set
    return out


def _columnwise_rollout(
    model: Any, x0: np.ndarray, u: np.ndarray, boxes: list[np.ndarray]
) -> np.ndarray:
    """``relifted_rollout`` of ``model`` with the clipping box ``boxes[j]`` in column ``j`` and
    ``G Ψ`` column by column (module doc); shape ``(B, T+1, n)``."""
    from koopman_models.predict.relift import StepLifter, relifted_rollout

    lifter = StepLifter(model.embedding_, model.scaling_, model.basis_, np.stack(boxes, axis=2))
    return relifted_rollout(lifter, x0, u, model.A_, model.B_, model.N_, model.C_, columnwise=True)
