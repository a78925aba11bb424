"""Balance from a hanging-only log, on randomized rigs: fit, then the rig LQR, judged on the rig.

For each rig (the nominal rig first, then :func:`pendulum_env.rigs.draw_rig` per draw):

1. **Feasible?** The LQR on the rig's TRUE linearization (:class:`agents.lqr.LinearizedLQR`
   with the rig's parameters) must balance every start; rigs where it does not are dropped and
   counted (no controller designed on data could be expected to do better from those starts).
2. **Log** from hanging, two excitations, 12 rollouts each, never upright:
   ``resonant``: :func:`pendulum_env.resonant_excitation.resonant_hanging_log` (frequency from a
   free swing, amplitude staircase to swings of 1.6-2.2 rad, ≤ 2.3 rad kept);
   ``paper``: the paper's sinusoids (A ∈ (0.1, 1), ω ∈ (π, 3π)), 400 steps.
3. **Fit**, 9 rollouts train, 3 validate: ``default``, as ``koopman-pendulum fit LOG --angles
   theta`` does: its grid (:data:`koopman_pendulum.fit.config.DEFAULT`: Legendre, p ∈ {2, 3, 4},
   q ∈ {0.7, 1.0}, plain and clipped fits) with trig on θ and the sweep's default bilinear
   re-lifted candidates; ``invariant``, as ``fit LOG --angles theta --mirror --trig-mode replace
   --linear x --p 4,5,6,7,8 --q 1`` does (:data:`INVARIANT`): θ as (cos θ, sin θ) only, the
   mirror symmetry, and x in no product (the cart's dynamics do not depend on where it is).
4. **Design**: (a) :class:`agents.lqr.KoopmanLQR` with its defaults (the nominal rig's
   ``DEFAULT_Q``), (b) :func:`agents.rig_design.design_rig_lqr` (Bryson weights from the rig's
   track, the input bound and the data), run by the rig runtime; on the ``invariant`` fit (b).
5. **Judge** on the rig for 10 s from rest at θ0 ∈ {±0.05, ±0.1, ±0.15} rad:
   :data:`agents.success.BALANCE_SETTLED` with the rig's track; a rig counts as balanced when
   all 6 starts succeed.

Run: ``nice python scripts/bench_rig_balance.py --rigs 24 > /tmp/rig_balance.log``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from typing import Any

import numpy as np

from pendulum_env.constants import MIRROR_SYMMETRY, X

THETAS = np.array([-0.15, -0.1, -0.05, 0.05, 0.1, 0.15])
NOMINAL = {"cart_mass": 1.12, "pole_mass": 0.0905, "pole_length": 0.365, "cart_friction": 6.65,
           "force_gain": 7.5, "track_limit": 0.5}  # fmt: skip


def judge(policy: Any, rig: dict[str, float]) -> int:
    """Starts of :data:`THETAS` balanced on the rig for 10 s."""
    from agents.evaluation import simulate
    from agents.success import BALANCE_SETTLED
    from pendulum_env.rigs import rig_params

    starts = np.zeros((THETAS.size, 4))
    starts[:, 2] = THETAS
    crit = dataclasses.replace(BALANCE_SETTLED, track_limit=rig["track_limit"])
    res = simulate(policy, starts, params=rig_params(rig), duration=10.0, criterion=crit)
    return int(np.sum(res.success))


def paper_log(rig: dict[str, float], seed: int) -> list:
    from pendulum_env.datasets import collect_excitation_rollouts

    rolls = collect_excitation_rollouts(12, 400, seed=seed, env_kwargs=rig)
    return [r.as_tuple() for r in rolls]


#: The ``invariant`` fit's sweep options (the ``fit`` command line of the module docstring).
INVARIANT = {
    "families": ["legendre"], "p": [4, 5, 6, 7, 8], "q": [1.0], "trig_mode": "replace",
    "inputs": "bilinear", "predictor": "relifted",
    "model_kw": {"symmetry": MIRROR_SYMMETRY, "linear_states": [X]},
}  # fmt: skip


def fit(rollouts: list, invariant: bool = False) -> Any:
    from koopman_models.selection.sweep import sweep
    from koopman_pendulum.fit.config import DEFAULT

    grid = INVARIANT if invariant else {
        "families": list(DEFAULT.families), "p": list(DEFAULT.p), "q": list(DEFAULT.q),
    }  # fmt: skip
    res = sweep(rollouts[:9], rollouts[9:], trig=[2], stabilize=list(DEFAULT.stabilize),
                progress=False, **grid)  # fmt: skip
    return res.best


def bryson(model: Any, rig: dict[str, float]) -> tuple[int, str]:
    """Starts balanced by the Bryson-weighted rig LQR of ``model``, and its upright check."""
    from agents.rig_design import RuntimePolicy, design_rig_lqr

    if model is None:
        return 0, "no model passed the sweep's stability filter"
    try:
        design = design_rig_lqr(model, track_limit=rig["track_limit"])
    except ValueError as exc:
        return 0, f"design failed: {exc}"[:100]
    check = "ok" if design.check.ok else "; ".join(design.check.messages)[:100]
    return judge(RuntimePolicy(design.controller), rig), check


def controllers(rollouts: list, rig: dict[str, float]) -> tuple[dict[str, int], str]:
    """Starts balanced by each design, and the upright checks' verdicts."""
    from agents.lqr import KoopmanLQR

    out = {}
    model = fit(rollouts)
    try:
        out["default_Q"] = judge(KoopmanLQR(model), rig)
    except (ValueError, AttributeError):  # no model, or no design on it
        out["default_Q"] = 0
    out["bryson"], check = bryson(model, rig)
    out["invariant"], check_inv = bryson(fit(rollouts, invariant=True), rig)
    return out, f"{check} / invariant: {check_inv}"


def run_rig(k: int, rig: dict[str, float], excitations: list[str]) -> dict[str, Any] | None:
    from agents.lqr import LinearizedLQR
    from pendulum_env.resonant_excitation import resonant_hanging_log
    from pendulum_env.rigs import rig_params

    t0 = time.perf_counter()
    vals = " ".join(f"{rig[p]:.3g}" for p in NOMINAL)
    if judge(LinearizedLQR(rig_params(rig)), rig) < THETAS.size:
        print(f"{k} | {vals} | dropped: the true-linearization LQR fails", flush=True)
        return None
    row: dict[str, Any] = {}
    for exc in excitations:
        if exc == "resonant":
            rolls, info = resonant_hanging_log(rig_params(rig), rig["track_limit"], seed=k)
            extra = f"ω_n {info['omega_n']:.2f}, {info['steps']} steps"
        else:
            rolls, extra = paper_log(rig, seed=1000 + k), "400 steps"
        swing = max(float(np.max(np.abs(s[:, 2] - math.pi))) for s, _, _ in rolls)
        res, check = controllers(rolls, rig)
        row[exc] = res
        print(f"{k} | {vals} | {exc}: swing {swing:.2f} rad ({extra}) | default_Q "
              f"{res['default_Q']}/6 | bryson {res['bryson']}/6 | invariant "
              f"{res['invariant']}/6 | {check}", flush=True)  # fmt: skip
    print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return row


def main() -> None:
    from koopman_pendulum.threads import limit_blas_threads
    from pendulum_env.rigs import draw_rig

    limit_blas_threads()
    ap = argparse.ArgumentParser()
    ap.add_argument("--rigs", type=int, default=24, help="randomized rigs after the nominal one")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--excitations", default="resonant,paper")
    args = ap.parse_args()
    excitations = args.excitations.split(",")
    rng = np.random.default_rng(args.seed)
    print("rig | " + " ".join(NOMINAL) + " | excitation | default_Q | bryson | invariant | "
          "upright checks")  # fmt: skip
    rows = []
    for k in range(args.rigs + 1):
        rig = dict(NOMINAL) if k == 0 else draw_rig(rng)
        rows.append(run_rig(k, rig, excitations))
    kept = [r for r in rows if r is not None]
    print(f"feasible rigs: {len(kept)} of {len(rows)} ({len(rows) - len(kept)} dropped)")
    for exc in excitations:
        for key in ("default_Q", "bryson", "invariant"):
            n = sum(r[exc][key] == THETAS.size for r in kept)
            print(f"{exc} / {key}: balanced (all 6 starts) on {n} of {len(kept)} feasible rigs "
                  f"({100 * n / max(len(kept), 1):.0f} %)")  # fmt: skip


if __name__ == "__main__":
    main()
