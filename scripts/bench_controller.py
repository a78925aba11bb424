"""Step time of the standalone runtime (:mod:`agents.runtime`): median and p99, one core.

Designs the rig LQR and the linear MPC on a model fitted on simulator logs around the upright
(bilinear Legendre p = 2, trig on θ), exports both to JSON, loads them with
:func:`agents.runtime.load_runtime` and times ``step(observation)`` on single observations, as
the rig loop calls it (``time.perf_counter`` around each call, 20,000 calls after 500 warm-up).

Run: ``taskset -c 1 nice python scripts/bench_controller.py`` (one core).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def time_steps(ctrl: object, obs: np.ndarray, warmup: int = 500) -> tuple[np.ndarray, np.ndarray]:
    """Wall time and CPU time of the thread [s] of each ``step``: on a loaded machine the wall
    time's tail is the scheduler's (the process waits for a core), the CPU time's the code's."""
    for o in obs[:warmup]:
        ctrl.step(o)
    wall, cpu = np.empty(len(obs)), np.empty(len(obs))
    for i, o in enumerate(obs):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        ctrl.step(o)
        wall[i] = time.perf_counter() - t0
        cpu[i] = time.thread_time() - c0
    return wall, cpu


def main() -> None:
    from koopman_pendulum.threads import limit_blas_threads

    limit_blas_threads()
    from agents.rig_design import design_rig_lqr, design_rig_mpc
    from agents.runtime import load_runtime
    from koopman_models.pq_edmd import PQEDMD
    from pendulum_env.control_data import collect_upright_rollouts

    model = PQEDMD(family="legendre", p=2, q=1.0, trig=[2], inputs="bilinear").fit(
        collect_upright_rollouts(150, seed=0)
    )
    obs = np.random.default_rng(0).normal(scale=[0.1, 0.2, 0.1, 0.3], size=(20_000, 4))
    with tempfile.TemporaryDirectory() as tmp:
        for name, design in (
            ("lqr", design_rig_lqr(model, track_limit=0.5)),
            (
                "mpc (horizon 40, 10 blocks, 60 ADMM iterations)",
                design_rig_mpc(model, track_limit=0.5),
            ),
        ):
            path = Path(tmp) / "controller.json"
            path.write_text(json.dumps(design.controller.to_document()))
            ctrl = load_runtime(path)
            wall, cpu = time_steps(ctrl, obs)
            for kind, t in (("wall", wall * 1e6), ("thread CPU", cpu * 1e6)):
                p99, top = np.percentile(t, 99), t.max()
                print(f"{name}, {kind}: median {np.median(t):.1f} µs, p99 {p99:.1f} µs, "
                      f"max {top:.1f} µs over {t.size} steps")  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
