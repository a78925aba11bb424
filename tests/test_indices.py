"""Tests of the multi-index sets (DESIGN.md test vectors, brute force, ordering, guards)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from koopman_models.bases.indices import (
    count_full_tensor_indices,
    count_pq_indices,
    full_tensor_indices,
    pq_indices,
)

PAPER_P = (2, 3, 5)
PAPER_Q = (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)


def brute_force(n: int, p: float, q: float, tol: float = 1e-9) -> set[tuple[int, ...]]:
    """Every candidate of {0..ceil(p)}^n, filtered with the quasi-norm itself."""
    top = math.ceil(p)
    keep = set()
    for alpha in itertools.product(range(top + 1), repeat=n):
        norm = sum(a**q for a in alpha) ** (1.0 / q)
        if norm < p * (1 - tol) ** (1.0 / q):
            keep.add(alpha)
    return keep


def as_set(alpha: np.ndarray) -> set[tuple[int, ...]]:
    return {tuple(int(v) for v in row) for row in alpha}


def test_paper_grid_gives_twelve_distinct_sets_with_the_paper_sizes():
    sets = {frozenset(as_set(pq_indices(4, p, q))) for p in PAPER_P for q in PAPER_Q}
    assert len(sets) == 12
    assert sorted(len(s) for s in sets) == [5, 9, 11, 15, 17, 23, 31, 32, 39, 70, 122, 172]


@pytest.mark.parametrize(
    ("n", "p", "q", "size"),
    [(4, 3, 1.3, 32), (6, 4, 0.7, 64), (6, 4, 0.9, 84), (4, 2, 0.3, 5), (4, 5, 1.3, 172)],
)
def test_paper_sizes(n, p, q, size):
    alpha = pq_indices(n, p, q)
    assert alpha.shape == (size, n)
    assert alpha.dtype == np.int64
    assert count_pq_indices(n, p, q) == size


def test_full_tensor_sizes_and_paper_table2_order():
    assert full_tensor_indices(4, 1).shape == (16, 4)
    assert full_tensor_indices(4, 2).shape == (81, 4)
    assert count_full_tensor_indices(4, 2) == 81
    table2 = full_tensor_indices(4, 1, order="paper")
    # Table 2: column l is the base-2 digits of l - 1, x the least significant digit.
    expected = [[(k >> j) & 1 for j in range(4)] for k in range(16)]
    assert table2.tolist() == expected
    assert as_set(full_tensor_indices(3, 2)) == set(itertools.product(range(3), repeat=3))


@pytest.mark.parametrize("seed", range(6))
def test_agrees_with_brute_force_on_random_small_cases(seed):
    rng = np.random.default_rng(seed)
    for _ in range(8):
        n = int(rng.integers(1, 5))
        p = float(rng.choice([1, 2, 3, 4, 5, rng.uniform(1, 5.5)]))
        q = float(rng.choice([0.3, 0.5, 0.7, 1.0, 1.5, 2.0, rng.uniform(0.2, 3.0)]))
        alpha = pq_indices(n, p, q)
        assert as_set(alpha) == brute_force(n, p, q), (n, p, q)
        assert len(as_set(alpha)) == alpha.shape[0] == count_pq_indices(n, p, q)


def test_strict_boundary_with_tolerance():
    # ||(3, 0)||_q == 3 exactly for every q: excluded from the p = 3 set.
    for q in (0.3, 0.7, 1.0, 1.3, 2.0):
        assert (3, 0) not in as_set(pq_indices(2, 3, q))
        assert (2, 0) in as_set(pq_indices(2, 3, q))
    # q = 1: the total-degree set |alpha| < p; (1, 1) has norm exactly 2.
    assert as_set(pq_indices(2, 2, 1.0)) == {(0, 0), (1, 0), (0, 1)}
    # q = 0.5, p = 4: (1, 1) has ||.||_0.5 = 4 exactly, up to rounding -> excluded.
    assert (1, 1) not in as_set(pq_indices(2, 4, 0.5))
    # A larger tolerance removes near-boundary points: ||(1,1)||_1.1 = 1.878 < 1.9.
    assert (1, 1) in as_set(pq_indices(2, 1.9, 1.1))
    assert (1, 1) not in as_set(pq_indices(2, 1.9, 1.1, tol=0.1))


def test_p_one_gives_the_constant_only():
    assert pq_indices(3, 1, 0.5).tolist() == [[0, 0, 0]]


@pytest.mark.parametrize(("n", "p", "q"), [(4, 5, 1.3), (6, 4, 0.9), (3, 6, 0.6)])
def test_downward_closed_constant_first_and_graded_order(n, p, q):
    alpha = pq_indices(n, p, q)
    members = as_set(alpha)
    for row in members:
        for j in range(n):
            if row[j] > 0:
                lower = list(row)
                lower[j] -= 1
                assert tuple(lower) in members
    assert alpha[0].tolist() == [0] * n
    deg = alpha.sum(axis=1)
    assert np.all(np.diff(deg) >= 0)
    # The order-one elements are rows 1..n, in variable order.
    assert np.array_equal(alpha[1 : n + 1], np.eye(n, dtype=np.int64))
    # Within one degree: descending lexicographic.
    for k in np.unique(deg):
        block = [tuple(r) for r in alpha[deg == k]]
        assert block == sorted(block, reverse=True)


def test_paper_order():
    alpha = pq_indices(3, 3, 0.7, order="paper")
    assert alpha[0].tolist() == [0, 0, 0]
    keys = [tuple(r[::-1]) for r in alpha.tolist()]
    assert keys == sorted(keys)
    assert as_set(alpha) == as_set(pq_indices(3, 3, 0.7))


def test_size_guard_states_the_size_before_allocating():
    big = count_pq_indices(30, 6, 1.0)
    assert big == math.comb(35, 5)  # |alpha| <= 5 in 30 variables
    with pytest.raises(ValueError, match=str(big)):
        pq_indices(30, 6, 1.0, max_size=1000)
    with pytest.raises(ValueError, match=str(6**10)):
        full_tensor_indices(10, 5, max_size=1000)
    # Counting a set far too large to build is instant and exact.
    assert count_pq_indices(200, 8, 1.0) == math.comb(207, 7)
    exact = count_pq_indices(12, 6, 1.0)
    assert exact == math.comb(17, 5)
    assert pq_indices(12, 6, 1.0, max_size=exact).shape == (exact, 12)  # the limit is inclusive
    assert pq_indices(30, 3, 1.0, max_size=None).shape == (1 + 30 + 465, 30)


def test_generation_does_not_enumerate_the_tensor_candidates():
    # 7**20 ≈ 8e16 candidates: only a construction that never forms them can run.
    alpha = pq_indices(20, 6, 0.9)
    assert alpha.shape[0] == count_pq_indices(20, 6, 0.9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0, "p": 3, "q": 1}, "n .*0"),
        ({"n": 2.5, "p": 3, "q": 1}, "n .*2.5"),
        ({"n": True, "p": 3, "q": 1}, "n .*True"),
        ({"n": 2, "p": 0.5, "q": 1}, "p=0.5"),
        ({"n": 2, "p": 3, "q": 0}, "q=0"),
        ({"n": 2, "p": 3, "q": -1.0}, "q=-1.0"),
        ({"n": 2, "p": 3, "q": float("nan")}, "q"),
        ({"n": 2, "p": float("inf"), "q": 1}, "p"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pq_indices(**kwargs)
    with pytest.raises(ValueError, match=match):
        count_pq_indices(**kwargs)


def test_bad_full_tensor_and_order_arguments():
    with pytest.raises(ValueError, match=r"p=1\.5"):
        full_tensor_indices(2, 1.5)
    with pytest.raises(ValueError, match="p=0"):
        full_tensor_indices(2, 0)
    with pytest.raises(ValueError, match="order"):
        pq_indices(2, 3, 1.0, order="lex")
    with pytest.raises(ValueError, match="tol"):
        pq_indices(2, 3, 1.0, tol=-1.0)


def test_count_with_limit_stops_early_and_the_refusal_says_so():
    exact = count_pq_indices(50, 5, 1.0)
    assert count_pq_indices(50, 5, 1.0, limit=exact) == exact
    assert exact >= count_pq_indices(50, 5, 1.0, limit=10) > 10
    # A set far too large to count exactly (its count would take tens of seconds) is refused.
    with pytest.raises(ValueError, match=r"has more than 1000000000 multi-indices"):
        pq_indices(50, 20, 2.0)
    with pytest.raises(ValueError, match=r"has 316251 multi-indices, more than max_size=1000"):
        pq_indices(50, 5, 1.0, max_size=1000)


# --------------------------------------------------------------------------------------------
# huge p is bounded and refused without materialising p numbers
# --------------------------------------------------------------------------------------------
def _run_isolated(code: str, timeout: float = 20.0) -> dict:
    """Run ``code`` (which prints one JSON line) in a fresh interpreter of this worktree.

    A subprocess so that today's behaviour (minutes of counting, gigabytes of memory) makes the
    test fail on its timeout instead of hanging or killing the suite; the address space is
    capped at 2 GB.
    """
    import json
    import subprocess
    import sys
    from pathlib import Path

    prelude = (
        "import resource, json, time, tracemalloc\n"
        "resource.setrlimit(resource.RLIMIT_AS, (2 * 1024**3, 2 * 1024**3))\n"
    )
    root = Path(__file__).resolve().parents[1]
    try:
        out = subprocess.run(
            [sys.executable, "-c", prelude + code],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=True,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"did not finish in {timeout} s")
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_huge_p_count_is_instant_and_exact_for_q_one():
    res = _run_isolated(
        "from koopman_models.bases.indices import count_pq_indices\n"
        "t0 = time.perf_counter(); c = count_pq_indices(6, 10**6, 1.0)\n"
        "print(json.dumps({'c': str(c), 't': time.perf_counter() - t0}))\n"
    )
    assert int(res["c"]) == math.comb(10**6 - 1 + 6, 6)
    assert res["t"] < 1.0


@pytest.mark.slow
def test_huge_p_count_without_limit_is_refused_quickly():
    res = _run_isolated(
        "from koopman_models.bases.indices import count_pq_indices\n"
        "out = {}\n"
        "for args in [(6, 10**6, 0.7), (5, 10**9, 0.1)]:\n"
        "    t0 = time.perf_counter()\n"
        "    try:\n"
        "        count_pq_indices(*args); msg = None\n"
        "    except ValueError as exc:\n"
        "        msg = str(exc)\n"
        "    out[str(args)] = [msg, time.perf_counter() - t0]\n"
        "print(json.dumps(out))\n"
    )
    for msg, elapsed in res.values():
        assert msg is not None and "refusing to count it exactly" in msg
        assert "pass limit=" in msg
        assert elapsed < 1.0


def test_huge_p_with_a_limit_is_answered_by_the_lower_bound_without_memory():
    res = _run_isolated(
        "from koopman_models.bases.indices import count_pq_indices, pq_indices\n"
        "tracemalloc.start(); t0 = time.perf_counter()\n"
        "c = count_pq_indices(5, 10**9, 0.1, limit=5 * 10**6)\n"
        "try:\n"
        "    pq_indices(5, 10**9, 0.1); msg = None\n"
        "except ValueError as exc:\n"
        "    msg = str(exc)\n"
        "peak = tracemalloc.get_traced_memory()[1]\n"
        "print(json.dumps({'c': c, 'msg': msg, 't': time.perf_counter() - t0, 'peak': peak}))\n"
    )
    assert res["c"] > 5 * 10**6
    assert "more than max_size=1000000" in res["msg"]
    assert res["t"] < 1.0
    assert res["peak"] < 10 * 1024**2  # bytes: no array of p numbers


def test_pqedmd_with_huge_p_is_refused_in_well_under_a_second():
    res = _run_isolated(
        "import numpy as np\n"
        "from koopman_models import PQEDMD\n"
        "rng = np.random.default_rng(0)\n"
        "data = [(rng.normal(size=(60, 4)), rng.normal(size=(59, 1)), 0.01) for _ in range(2)]\n"
        "tracemalloc.start(); t0 = time.perf_counter()\n"
        "try:\n"
        "    PQEDMD(p=10**9, q=0.1, trig=[2]).fit(data); msg = None\n"
        "except ValueError as exc:\n"
        "    msg = str(exc)\n"
        "peak = tracemalloc.get_traced_memory()[1]\n"
        "print(json.dumps({'msg': msg, 't': time.perf_counter() - t0, 'peak': peak}))\n"
    )
    assert res["msg"] is not None and "max_observables=5000" in res["msg"]
    assert res["t"] < 1.0
    assert res["peak"] < 10 * 1024**2


@pytest.mark.parametrize("seed", range(4))
def test_count_agrees_with_brute_force_in_more_variables(seed):
    # Exercises the closed-form last level (runs of equal degrees, n up to 6).
    rng = np.random.default_rng(100 + seed)
    for _ in range(6):
        n = int(rng.integers(2, 7))
        p = float(rng.choice([2, 3, 4, rng.uniform(1.5, 4.5)]))
        q = float(rng.choice([0.4, 0.8, 1.0, 1.7, rng.uniform(0.3, 2.5)]))
        assert count_pq_indices(n, p, q) == len(brute_force(n, p, q)), (n, p, q)


def test_bad_limit():
    with pytest.raises(ValueError, match="limit"):
        count_pq_indices(3, 3, 0.5, limit=-1)
    with pytest.raises(ValueError, match="limit"):
        count_pq_indices(3, 3, 0.5, limit=2.5)
