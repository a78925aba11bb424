r"""The multi-step refinement step of a fit (``multistep=H``).

:func:`koopman_models.multistep.refine_multistep` (see there: cost, windows, stopping rule,
acceptance) refines ``[A B N]`` of the one-step solution on H-step open-loop windows of the
training rollouts, in the **lifted** recursion :math:`z_{j+1} = A z_j + B u_j + \sum_i u_{j,i}
N_i z_j` (also for a model whose ``predictor="relifted"``: the refined matrices are the same ones
the re-lifted predictor uses, but the windows do not re-lift). The windows start from the lifted
true states ``Ψ(x_k)`` of the final basis; the outputs are what ``C z`` recovers (the states, or
the embedded variables in trig ``"replace"`` mode); angle states are compared modulo 2π in
``"append"`` mode. A refinement that the acceptance test rejects, or that diverges, leaves the
one-step solution, with a ``RuntimeWarning`` and ``fit_info["multistep"]["accepted"] = False``
(``"reason"`` says why). The acceptance criterion is the full-length open-loop error of the
training rollouts *by the model's predictor*: lifted rollouts (the module's default), or, for
``predictor="relifted"``, re-lifted rollouts (:func:`relifted_criterion`; measured: refinements
of the lifted windows that lowered the lifted error made re-lifted validation rollouts worse,
0.082 -> 0.103 and 0.020 -> 0.053, bilinear legendre p = 2, so they must be judged re-lifted).

Order in the fit: after pruning; before a data-free stabilisation (``"schur_clip"``,
``"reflect"``, which acts on the refined ``A``); *after* a data-aware stable fit (``"clip"``,
``"norm"``, ``"none"``, ``"soc"``), which replaces the least squares and would discard the
refinement: the refinement then starts from the stable solution and is kept only if it also keeps
the spectral radius (constant mode excluded) within the stable fit's ``max_radius`` (default 1).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from koopman_models.least_squares import LinearFit
from koopman_models.multistep import Criterion, refine_multistep
from koopman_models.relift import ReliftedStep, StepLifter, wrap_angle
from koopman_models.stability import spectral_radius

__all__ = ["refined_multistep", "relifted_criterion"]


def relifted_criterion(
    lifter: StepLifter, c_mat: np.ndarray, trajs: Sequence[Any], angles: Sequence[int]
) -> Criterion:
    """``criterion(A, B, N)``: mean squared error of the re-lifted rollouts of ``trajs`` (from
    their first states, all at once), per state scaled by ``1 / std`` of the training states,
    ``angles`` (state indices) wrapped; ``inf`` when a rollout is not finite."""
    n_max = max(t.n_steps for t in trajs)
    x0 = np.stack([t.states[0] for t in trajs])
    u = np.zeros((len(trajs), n_max, trajs[0].n_inputs))
    for i, t in enumerate(trajs):
        u[i, : t.n_steps] = t.inputs
    true = np.concatenate([t.states[1:] for t in trajs])
    std = np.std(true, axis=0)
    w2 = 1.0 / np.where(std > 0, std, 1.0) ** 2
    angles = list(angles)

    def criterion(a: np.ndarray, b: np.ndarray, n: np.ndarray) -> float:
        stepper = ReliftedStep(lifter, a, b, n, c_mat)
        e = stepper.start(x0)
        xs = np.empty((n_max, x0.shape[0], x0.shape[1]))
        for k in range(n_max):
            y, e = stepper.step(e, u[:, k])
            xs[k] = stepper.states(y).T
        pred = np.concatenate([xs[: t.n_steps, i] for i, t in enumerate(trajs)])
        with np.errstate(all="ignore"):
            err = pred - true
            err[:, angles] = wrap_angle(err[:, angles])
            value = float(np.mean(np.sum(err**2 * w2, axis=1)))
        return value if np.isfinite(value) else float("inf")

    return criterion


def refined_multistep(
    fit: LinearFit,
    psi_all: np.ndarray,
    outputs: np.ndarray,
    inputs: np.ndarray,
    lengths: Sequence[int],
    c_mat: np.ndarray,
    horizon: int,
    options: Mapping[str, Any],
    angle_outputs: Sequence[int],
    bilinear: bool,
    fit_info: dict[str, Any],
    max_radius: float | None = None,
    criterion: Criterion | None = None,
) -> LinearFit:
    """``fit`` refined on H-step windows (module docstring); diagnostics in
    ``fit_info["multistep"]`` (the info of ``refine_multistep`` plus ``"solution"``:
    ``"multistep"`` or ``"one-step"``, and ``"radius"`` before / after).

    ``psi_all`` (N_all, d0): the full basis at every training state, rollouts stacked;
    ``outputs`` (N_all, n_out): what ``C`` recovers; ``inputs`` (N, r): the inputs of the
    snapshot pairs, stacked; ``lengths``: the number of inputs of each rollout; ``c_mat`` the
    recovery of the kept observables. ``max_radius``: the spectral bound a refinement must keep
    (None: no bound). ``criterion``: the acceptance criterion (None: the module's default, the
    lifted full-length error of the training rollouts).
    """
    s_starts = np.cumsum([0, *[t + 1 for t in lengths[:-1]]])
    u_starts = np.cumsum([0, *lengths[:-1]])
    kept = fit.kept
    z = [psi_all[s : s + t + 1][:, kept] for s, t in zip(s_starts, lengths, strict=True)]
    y = [outputs[s : s + t + 1] for s, t in zip(s_starts, lengths, strict=True)]
    u = [inputs[s : s + t] for s, t in zip(u_starts, lengths, strict=True)]
    a, b, n_mat, info = refine_multistep(
        fit.a, fit.b, fit.n if bilinear else None, c_mat, z, y, u,
        horizon=horizon, constant_index=fit.constant, angle_outputs=list(angle_outputs),
        criterion=criterion, **dict(options),
    )  # fmt: skip
    info = dict(info)
    info["radius_before"] = float(spectral_radius(fit.a, constant_index=fit.constant))
    info["radius"] = float(spectral_radius(a, constant_index=fit.constant))
    if info["accepted"] and max_radius is not None and info["radius"] > max_radius:
        reason = (
            f"the refinement raised the spectral radius to {info['radius']:.6g} > "
            f"{max_radius:g}, the bound of the stable fit"
        )
        warnings.warn(
            f"multistep refinement not kept: {reason}; the stable one-step solution is used",
            RuntimeWarning,
            stacklevel=3,
        )
        info.update(accepted=False, reason=reason, radius=info["radius_before"])
    info["solution"] = "multistep" if info["accepted"] else "one-step"
    fit_info["multistep"] = info
    if not info["accepted"]:
        return fit
    n_out = fit.n if n_mat is None else np.ascontiguousarray(n_mat, dtype=float)
    return LinearFit(
        np.ascontiguousarray(a, dtype=float),
        np.ascontiguousarray(b, dtype=float),
        kept,
        fit.constant,
        n_out,
    )
