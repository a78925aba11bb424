"""Memory guard of the blocked fit: 2 M snapshot pairs fitted under an address-space limit that
the in-memory fit of the same data exceeds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Address-space limit of the child [bytes]: the interpreter, numpy and scipy take about 0.6 GB
#: of it; the data (2 M pairs of 4 states) 80 MB; the in-memory fit's lifted copies (about 6 of
#: 2 M × 28 regressors × 8 bytes) some 2.7 GB more.
LIMIT_BYTES = 1536 * 2**20

CHILD = """
import resource, sys
limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
import numpy as np
from koopman_models import PQEDMD

rows = 2_000_000
t = np.arange(rows + 1) * 0.01
th = np.pi + 1.2 * np.sin(2.1 * t)
x = 0.3 * np.sin(1.3 * t)
states = np.column_stack([x, 0.39 * np.cos(1.3 * t), th, 2.52 * np.cos(2.1 * t)])
inputs = np.sin(3.0 * t[:-1])[:, None]
model = PQEDMD(family="legendre", p=3, q=1.0, trig=[2], stabilize="clip")
try:
    model.fit([(states, inputs, 0.01)], block_rows=None if sys.argv[1] == "memory" else 8192)
except MemoryError:
    print("MemoryError")
    raise SystemExit(3)
print("fitted", model.n_samples_, model.n_observables_)
"""


def _fit(mode: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(LIMIT_BYTES)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=600,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS is enforced on Linux")
def test_two_million_pairs_fit_blocked_under_a_limit_the_in_memory_fit_exceeds():
    blocked = _fit("blocked")
    assert blocked.returncode == 0, blocked.stderr[-2000:]
    assert blocked.stdout.split()[:2] == ["fitted", "2000000"]
    in_memory = _fit("memory")
    assert in_memory.returncode == 3, in_memory.stdout + in_memory.stderr[-2000:]
