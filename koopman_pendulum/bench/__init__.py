"""Benchmarks against other libraries (``scripts/bench_vs_pykoop.py``); pykoop is lazy."""
