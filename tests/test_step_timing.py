"""The step-timing harness measures what it says: known step durations on a fake clock."""

from __future__ import annotations

import numpy as np
import pytest

from agents.step_timing import step_time_stats, time_steps


class FakeClock:
    """Advances only inside a step, by the step's own duration."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_time_steps_reads_each_step_on_the_clock() -> None:
    clock = FakeClock()
    durations = np.random.default_rng(0).permutation(np.arange(1, 101) * 1e-3)  # 1 … 100 ms

    def step(k: int) -> None:
        clock.now += durations[k]

    measured = time_steps(step, 100, clock=clock)
    np.testing.assert_allclose(measured, durations, rtol=0, atol=1e-12)
    stats = step_time_stats(measured)
    assert stats["n"] == 100
    assert stats["median"] == pytest.approx(50.5e-3)
    assert stats["p99"] == pytest.approx(99e-3)  # an observed step: 99 of 100 are <= 99 ms
    assert stats["max"] == pytest.approx(100e-3)


def test_one_slow_step_in_a_hundred_is_the_p99_only_beyond_it() -> None:
    times = np.full(200, 1e-3)
    times[[5, 77]] = 9e-3  # 2 of 200 slow: 1 %, so p99 is still a fast step
    assert step_time_stats(times)["p99"] == pytest.approx(1e-3)
    times[150] = 9e-3  # 3 of 200: more than 1 % are slow
    assert step_time_stats(times)["p99"] == pytest.approx(9e-3)


def test_the_default_clock_is_cpu_time_not_sleep() -> None:
    import time

    t = time_steps(lambda k: time.sleep(0.02), 3)
    assert t.max() < 0.01  # sleeping costs no CPU
    busy = time_steps(lambda k: sum(range(200_000)), 3)
    assert busy.min() > 0


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="no step times"):
        step_time_stats([])
    with pytest.raises(ValueError, match="finite"):
        step_time_stats([1e-3, np.nan])
    with pytest.raises(ValueError, match="n_steps"):
        time_steps(lambda k: None, 0)
