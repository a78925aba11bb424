"""Peak memory and wall time of one PQEDMD fit, in memory or blocked, on synthetic swings.

Run once per configuration (peak RSS is per process):
``python scripts/bench_blocked_fit.py ROWS memory|blocked``.
"""

import resource
import sys
import time

import numpy as np

from koopman_models import PQEDMD

rows, mode = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(0)
t = np.arange(rows + 1) * 0.01
th = np.pi + 1.2 * np.sin(2.1 * t) + 0.01 * rng.normal(size=t.size)
x = 0.3 * np.sin(1.3 * t)
states = np.column_stack([x, np.gradient(x, 0.01), th, np.gradient(th, 0.01)])
inputs = np.sin(3.0 * t[:-1])[:, None]
t0 = time.perf_counter()
m = PQEDMD(family="legendre", p=4, q=0.7, trig=[2])
m.fit([(states, inputs, 0.01)], block_rows=None if mode == "memory" else 4096)
print(
    rows,
    mode,
    f"{time.perf_counter() - t0:.1f} s",
    f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB",
    m.n_observables_,
)
