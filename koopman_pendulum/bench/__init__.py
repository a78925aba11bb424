"""Benchmarks: against other libraries (``scripts/bench_vs_pykoop.py``; pykoop is lazy) and the
surrogate-band check (``scripts/bench_surrogate_band.py``)."""
