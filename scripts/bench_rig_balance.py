"""Balance from a hanging-only log, on randomized rigs: fit, then the rig LQR, judged on the rig.

For each rig (parameters drawn per seed, see :func:`random_rig`; the nominal rig first):
12 excitation rollouts from hanging (the paper's sinusoids, 400 steps, never upright), fitted
with the ``fit`` job's grid (Legendre, p ∈ {2, 3, 4}, q ∈ {0.7, 1.0}, trig on θ appended or
replacing it, bilinear inputs, validation selection); then the LQR on the model's
linearization at the upright with (a) the nominal rig's
``DEFAULT_Q`` (``KoopmanLQR`` defaults) and (b) Bryson weights from the track, the input bound
and the data (:func:`agents.rig_design.design_rig_lqr`). Each is run on the rig for 10 s from
rest at θ0 ∈ {±0.05, ±0.1, ±0.15} rad; a rig counts as balanced when every start stays within
0.1 rad in the last seconds and the cart within the track (``BALANCE_SETTLED``).

Run: ``nice python scripts/bench_rig_balance.py --rigs 20 > /tmp/rig_balance.log``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def random_rig(rng: np.random.Generator) -> dict[str, float]:
    """Rig parameters: pole 0.2-0.8 m and 0.04-0.25 kg, cart 0.6-2 kg, cart friction 0.05-12
    N·s/m (log-uniform: almost frictionless rigs included), motor gain 5-12 N."""
    return {
        "cart_mass": float(rng.uniform(0.6, 2.0)),
        "pole_mass": float(rng.uniform(0.04, 0.25)),
        "pole_length": float(rng.uniform(0.2, 0.8)),
        "cart_friction": float(np.exp(rng.uniform(np.log(0.05), np.log(12.0)))),
        "force_gain": float(rng.uniform(5.0, 12.0)),
    }


def hanging_log(rig: dict[str, float], seed: int) -> list:
    from pendulum_env.datasets import collect_excitation_rollouts

    rolls = collect_excitation_rollouts(12, 400, seed=seed, env_kwargs=rig)
    return [(r.states, r.inputs, r.dt) for r in rolls]


def fit(rollouts: list) -> object:
    from koopman_models.selection.sweep import sweep

    train, val = rollouts[:9], rollouts[9:]
    # Bilinear inputs: the input enters the rod through cos θ, whose sign flips between hanging
    # and upright; a constant input matrix fitted at hanging has the wrong sign at the upright.
    res = sweep(train, val, families=["legendre"], p=[2, 3, 4], q=[0.7, 1.0], trig=[2],
                trig_mode=["append", "replace"], inputs=["bilinear"], stabilize=[None, "clip"],
                progress=False)  # fmt: skip
    return res.best


def judge(policy: object, rig: dict[str, float]) -> tuple[int, int]:
    from agents.evaluation import simulate
    from pendulum_env.dynamics import CartPendulumParams

    thetas = np.array([-0.15, -0.1, -0.05, 0.05, 0.1, 0.15])
    starts = np.zeros((thetas.size, 4))
    starts[:, 2] = thetas
    res = simulate(policy, starts, params=CartPendulumParams(**rig), duration=10.0)
    return int(np.sum(res.success)), thetas.size


def main() -> None:
    from agents.lqr import KoopmanLQR
    from agents.rig_design import RuntimePolicy, design_rig_lqr

    ap = argparse.ArgumentParser()
    ap.add_argument("--rigs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    totals = {"default_Q": 0, "bryson": 0}
    print("rig | M m l mu G | max swing from hanging [rad] | default_Q | bryson | upright check")
    for k in range(args.rigs):
        rig = {} if k == 0 else random_rig(rng)
        t0 = time.perf_counter()
        rolls = hanging_log(rig, seed=1000 + k)
        swing = max(float(np.max(np.abs(s[:, 2] - np.pi))) for s, _, _ in rolls)
        model = fit(rolls)
        row = {}
        try:
            row["default_Q"] = judge(KoopmanLQR(model, design="linearization"), rig)
        except ValueError as exc:
            row["default_Q"] = (0, 6)
            print(f"  default_Q: {exc}")
        try:
            design = design_rig_lqr(model, track_limit=0.5)
            row["bryson"] = judge(RuntimePolicy(design.controller), rig)
            check = "ok" if design.check.ok else "; ".join(design.check.messages)[:120]
        except ValueError as exc:
            row["bryson"], check = (0, 6), f"design failed: {exc}"[:120]
        for key, (ok, total) in row.items():
            totals[key] += ok == total
        vals = " ".join(f"{rig.get(p, d):.3g}" for p, d in (
            ("cart_mass", 1.12), ("pole_mass", 0.0905), ("pole_length", 0.365),
            ("cart_friction", 6.65), ("force_gain", 7.5)))  # fmt: skip
        print(f"{k} | {vals} | {swing:.2f} | {row['default_Q'][0]}/6 | {row['bryson'][0]}/6 | "
              f"{check} ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    for key, n in totals.items():
        print(
            f"{key}: balanced (all 6 starts) on {n} of {args.rigs} rigs "
            f"({100 * n / args.rigs:.0f} %)"
        )


if __name__ == "__main__":
    main()
