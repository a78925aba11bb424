r"""The Koopman route of the RL comparison: its data budget, its model, its open-loop check.

:func:`collect_model_data` spends exactly (up to a rollout's minimum length) ``n_real_steps`` real
env steps on excitation data, :func:`fit_koopman_model` selects a model with
:func:`koopman_models.selection.sweep.sweep` on a validation split of those data, and
:func:`open_loop_error` measures how well the model predicts the *real* closed loop of a policy,
to explain a surrogate-trained agent's failure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.policy import Policy
from agents.rl.agent import real_env_id, wrapped_angle
from agents.rl.hyperparams import check_task

__all__ = [
    "CONTROL_SWEEP",
    "VALIDATION_WINDOW",
    "ModelData",
    "collect_model_data",
    "fit_koopman_model",
    "open_loop_error",
]

#: Sweep settings for control models (as ``scripts/design_lqr.py`` selects its models). The
#: upright is open-loop unstable (λ ≈ 1.055 per step), so the sweep's default stability filter
#: (spectral radius ≤ 1.001, 10× extended rollouts) would reject every faithful model of it:
#: radii up to 1.2 are accepted and the rollout test covers the validation horizon only. Trig
#: embedding of θ, one family (a p-q set spans the same functions in every family; they differ in
#: conditioning only).
CONTROL_SWEEP: dict[str, Any] = {
    "families": ("legendre",),
    "p": (2, 3),
    "q": (1.0, 1.3),
    "trig": (2,),
    "radius_tol": 0.2,
    "long_horizon": 1,
    "divergence_factor": 10.0,
    # A linear lifted predictor: the surrogate env and the LQR are designed on z+ = A z + B u.
    "inputs": ("linear",),
    "predictor": ("lifted",),
}
#: Validation rollouts are cut into windows of this many steps (0.25 s) for the selection: whole
#: open-loop rollouts of an unstable plant measure only the growth of the unstable mode, while a
#: feedback policy needs the short-horizon prediction.
VALIDATION_WINDOW = 25


@dataclass
class ModelData:
    """Excitation data for a model, with their cost in real env steps.

    Attributes
    ----------
    train, validation : list of (states (T+1, 4), inputs (T, 1), dt)
    real_steps : int
        Env steps spent (transitions of every rollout, validation included, plus, for rollouts
        from hanging, an upper bound of the draws the data collector rejected for leaving the
        track).
    sources : dict of str to int
        Real steps per kind of rollout (``"upright"``, ``"hanging"``, ``"rejected"``).
    """

    train: list[tuple[np.ndarray, np.ndarray, float]]
    validation: list[tuple[np.ndarray, np.ndarray, float]]
    real_steps: int
    sources: dict[str, int]


def _upright_rollouts(n_steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Rollouts around the upright (:mod:`pendulum_env.control_data`) totalling ``n_steps``."""
    from pendulum_env.control_data import collect_upright_rollouts

    out: list[tuple[np.ndarray, np.ndarray, float]] = []
    total, chunk = 0, 0
    while total < n_steps:
        batch = collect_upright_rollouts(
            n_rollouts=20, seed=int(seed) * 1000 + chunk, excitation="mixed"
        )
        chunk += 1
        for states, inputs, dt in batch:
            left = n_steps - total
            if left < 10:  # a shorter rollout carries almost nothing; stop below the budget
                return out
            take = min(len(inputs), left)
            out.append((states[: take + 1], inputs[:take], dt))
            total += take
        if chunk > 10_000:
            raise RuntimeError("could not collect the requested upright data")
    return out


def _split(rollouts: list[Any], fraction: float = 0.2) -> tuple[list[Any], list[Any]]:
    """Last ``fraction`` of the rollouts for validation, in :data:`VALIDATION_WINDOW` windows."""
    n_val = max(1, round(fraction * len(rollouts)))
    if len(rollouts) - n_val < 1:
        raise ValueError(
            f"need at least 2 rollouts for a train/validation split, got {len(rollouts)}"
        )
    w = VALIDATION_WINDOW
    windows = []
    for states, inputs, dt in rollouts[-n_val:]:
        starts = range(0, max(len(inputs) - w, 0) + 1, w)
        windows.extend((states[a : a + w + 1], inputs[a : a + w], dt) for a in starts)
    return rollouts[:-n_val], windows


def collect_model_data(task: str, n_real_steps: int, seed: int) -> ModelData:
    """Spend about ``n_real_steps`` real env steps on data for a control model of ``task``.

    ``balance``: short rollouts from a box around the upright under random / sinusoidal
    excitation (:func:`pendulum_env.control_data.collect_upright_rollouts`, its defaults; every
    other rollout of each kind), cut to the budget. ``swingup``: half of the budget on the paper's
    excitation from hanging at rest (:func:`pendulum_env.datasets.collect_excitation_rollouts`,
    2.45 s rollouts), half on rollouts around the upright, since the swing-up task goes from one to
    the other. 20 % of the rollouts of each kind are the validation split (they cost real steps
    too, and are counted); they are cut into windows of :data:`VALIDATION_WINDOW` steps.

    Raises
    ------
    ValueError
        Unknown task, or a budget below 100 steps (too few for a train/validation split).
    """
    check_task(task)
    if isinstance(n_real_steps, bool) or int(n_real_steps) != n_real_steps or n_real_steps < 100:
        raise ValueError(f"n_real_steps must be an integer >= 100, got {n_real_steps!r}")
    n = int(n_real_steps)
    if task == "balance":
        up = _upright_rollouts(n, seed)
        tr, va = _split(up)
        steps = sum(len(r[1]) for r in up)
        return ModelData(tr, va, steps, {"upright": steps})
    from pendulum_env.datasets import collect_excitation_rollouts

    n_samples = 245
    n_hang = max(2, round(0.5 * n / n_samples))
    hang = collect_excitation_rollouts(n_hang, n_samples, seed=int(seed))
    hang_t = [r.as_tuple() for r in hang]
    rejected = int(sum(r.rejected for r in hang)) * n_samples  # upper bound of their cost
    hang_steps = sum(len(r[1]) for r in hang_t)
    up = _upright_rollouts(max(100, n - hang_steps), seed)
    up_steps = sum(len(r[1]) for r in up)
    htr, hva = _split(hang_t)
    utr, uva = _split(up)
    return ModelData(
        htr + utr,
        hva + uva,
        hang_steps + up_steps + rejected,
        {"hanging": hang_steps, "upright": up_steps, "rejected": rejected},
    )


def fit_koopman_model(
    data: ModelData, sweep_kw: Mapping[str, Any] | None = None
) -> tuple[Any, dict[str, Any]]:
    """Select a model on ``data`` with :func:`koopman_models.selection.sweep.sweep`.

    Parameters
    ----------
    data : ModelData
    sweep_kw : dict, optional
        Overrides of :data:`CONTROL_SWEEP` (e.g. a smaller grid).

    Returns
    -------
    model : PQEDMD
    info : dict
        The winner's table row (basis, validation ε and ε_M, spectral radius) and the sweep time.

    Raises
    ------
    ValueError
        When no candidate passes the sweep's stability filter (the message has every status).
    """
    from koopman_models.selection.sweep import sweep

    kw = {**CONTROL_SWEEP, **dict(sweep_kw or {})}
    kw["trig"] = list(kw["trig"]) if kw.get("trig") is not None else None
    res = sweep(data.train, data.validation, progress=False, **kw)
    if res.best is None:
        statuses = [(r["family"], r["p"], r["q"], r["status"], r.get("error")) for r in res.table]
        raise ValueError(f"no stable Koopman model on these data: {statuses}")
    row = res.best_row
    keys = (
        "family",
        "p",
        "q",
        "n_final",
        "val_mean_abs",
        "val_max_abs",
        "spectral_radius",
        "status",
    )
    info = {k: _plain(row.get(k)) for k in keys}
    info["sweep_time"] = float(res.elapsed)
    info["n_fits"] = int(res.n_fits)
    return res.best, info


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    return value if value is None or isinstance(value, str) else str(value)


def open_loop_error(
    model: Any,
    policy: Policy,
    task: str,
    seed: int = 10_000,
    horizons: Sequence[int] = (50, 100, 200),
) -> dict[str, Any]:
    """How well ``model`` predicts the real closed loop of ``policy``.

    One real episode of ``task`` (start seed ``seed``, as the first episode of
    :func:`evaluate_agent`) is run with ``policy``; the model is then rolled out open loop from
    its first state with the recorded commands, ``x̂ = model.predict(s₀, u)``. Per horizon ``H``
    (0.5, 1, 2 s): ``mean |s − x̂|`` over the first ``H`` steps and the four states, with the angle
    compared modulo 2π (``inf`` when the rollout diverged; shorter episodes use what exists).

    Returns
    -------
    dict
        ``{"H<k>": error, ..., "per_state_H100": [4 errors], "episode_length": T}``.
    """
    import gymnasium as gym

    env = gym.make(real_env_id(task))
    obs, info = env.reset(seed=int(seed))
    states, actions = [np.asarray(info["state"], dtype=float)], []
    state, start = None, np.ones(1, dtype=bool)
    for _ in range(max(horizons)):
        a, state = policy.predict(obs[None], state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        u = np.asarray(a, dtype=float).reshape(-1)[:1]
        obs, _, terminated, truncated, info = env.step(u.astype(np.float32))
        actions.append(float(np.clip(u[0], -1.0, 1.0)))
        states.append(np.asarray(info["state"], dtype=float))
        if terminated or truncated:
            break
    env.close()
    s = np.asarray(states)
    with np.errstate(all="ignore"):
        pred = np.asarray(model.predict(s[0], np.asarray(actions)[:, None]), dtype=float)
        diff = np.abs(pred - s)
        diff[:, 2] = np.abs(wrapped_angle(pred[:, 2] - s[:, 2]))
    out: dict[str, Any] = {"episode_length": len(actions)}
    for h in horizons:
        d = diff[1 : h + 1]
        out[f"H{h}"] = float(d.mean()) if np.isfinite(d).all() else math.inf
    d100 = diff[1:101]
    out["per_state_H100"] = [float(v) if np.isfinite(v) else math.inf for v in d100.mean(axis=0)]
    return out
