"""Benchmark: the surrogate env of the default sweep's upright model falls when the plant falls.

Usage::

    python scripts/bench_surrogate_band.py              # default grid, starts in the table

Prints, per start, the step at which the real balance env, the surrogate on the default sweep's
model of ``upright_rollouts(40)`` and the surrogate on a plain lifted trig fit
(``PQEDMD("chebyshev_t", 3, 0.7, trig=[2])``) leave the angle band under ``0.3 sin(2π t)``, and
the angular speed there (:mod:`koopman_pendulum.bench.surrogate_band`).
"""

from __future__ import annotations

import sys
import time

import gymnasium as gym

import pendulum_env  # noqa: F401  (registers the ids)
from koopman_pendulum.bench.surrogate_band import (
    fit_plain_upright_model,
    fit_upright_model,
    steps_in_band,
)
from pendulum_env.surrogate import KoopmanSurrogateEnv

STARTS = ([0.0, 0.0, 0.02, 0.0], [0.0, 0.0, -0.03, 0.0], [0.1, 0.0, 0.05, 0.1])


def main() -> int:
    t0 = time.perf_counter()
    model, res = fit_upright_model(40, 0, n_jobs=2)
    row = res.best_row
    print(f"default sweep: {row['family']} p={row['p']} q={row['q']} {row['trig_mode']} "
          f"{row['inputs']} {row['predictor']} margin {row['relift_margin']} "
          f"({time.perf_counter() - t0:.1f} s)")  # fmt: skip
    plain = fit_plain_upright_model(40, 0)
    print("| start [x, v, θ, ω] | real env | surrogate, default sweep | surrogate, plain fit |")
    print("| --- | --- | --- | --- |")
    for start in STARTS:
        cells = []
        for env in (
            gym.make("pendulum_env/CartPendulumBalance-v0"),
            KoopmanSurrogateEnv(model, "balance"),
            KoopmanSurrogateEnv(plain, "balance"),
        ):
            r = steps_in_band(env, start)
            cells.append(f"step {r.steps} ({r.reason}), ω {r.last_state[3]:+.1f} rad/s")
        print(f"| {start} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
