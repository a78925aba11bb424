"""pendulum_env.datasets: the paper's excitation rollouts (sample counts, seeds, start, track)."""

from __future__ import annotations

import numpy as np
import pytest

from pendulum_env.datasets import ExcitationRollout, as_tuples, collect_excitation_rollouts

HANGING = np.array([0.0, 0.0, np.pi, 0.0])


def test_sample_counts_match_the_paper():
    train = collect_excitation_rollouts(5, 222, seed=0)
    test = collect_excitation_rollouts(2, 245, seed=1)
    assert len(train) == 5 and len(test) == 2
    assert sum(r.n_samples for r in train) == 1110
    assert sum(r.n_samples for r in test) == 490
    for r in train:
        assert isinstance(r, ExcitationRollout)
        assert r.states.shape == (223, 4) and r.inputs.shape == (222, 1) and r.dt == 0.01
        assert r.measurements is None
        assert np.array_equal(r.states, r.true_states)


def test_starts_hanging_at_rest_and_follows_the_excitation():
    for r in collect_excitation_rollouts(3, 100, seed=4):
        assert np.array_equal(r.states[0], HANGING)
        e = r.excitation
        assert 0.1 <= e["amplitude"] <= 1.0
        assert np.pi <= e["omega"] <= 3 * np.pi
        assert 0.0 <= e["phase"] <= 2 * np.pi
        k = np.arange(r.n_samples)
        expected = e["amplitude"] * np.sin(e["omega"] * k * r.dt + e["phase"])
        np.testing.assert_allclose(r.inputs[:, 0], expected, atol=1e-12)
        assert np.ptp(r.states[:, 2]) > 0  # the excitation moves the rod


def test_deterministic_per_seed_and_different_across_seeds():
    a = collect_excitation_rollouts(2, 80, seed=7)
    b = collect_excitation_rollouts(2, 80, seed=7)
    c = collect_excitation_rollouts(2, 80, seed=8)
    for ra, rb in zip(a, b, strict=True):
        assert np.array_equal(ra.states, rb.states)
        assert np.array_equal(ra.inputs, rb.inputs)
        assert ra.excitation == rb.excitation
    assert not np.array_equal(a[0].inputs, c[0].inputs)


def test_stays_in_the_track_even_for_aggressive_draws():
    # Slow, strong excitation drives the cart far: draws that leave the track are redrawn.
    rolls = collect_excitation_rollouts(10, 245, seed=3, amplitude=1.0, omega=(3.14, 3.5))
    assert len(rolls) == 10
    for r in rolls:
        assert r.n_samples == 245
        assert np.abs(r.true_states[:, 0]).max() <= 0.5
    assert sum(r.rejected for r in rolls) > 0  # this range does leave the track sometimes


def test_encoder_mode_filters_the_readings_of_the_same_trajectories():
    sim = collect_excitation_rollouts(2, 150, seed=5)
    enc = collect_excitation_rollouts(2, 150, seed=5, measurement="encoder")
    for rs, re in zip(sim, enc, strict=True):
        assert np.array_equal(rs.true_states, re.true_states)
        assert re.measurements.shape == (151, 2)
        assert re.states.shape == (151, 4)
        # readings are quantized noisy positions; estimates are close to the truth, not equal
        assert np.abs(re.measurements - re.true_states[:, [0, 2]]).max() < 0.01
        assert not np.array_equal(re.states, re.true_states)
        assert np.sqrt(np.mean((re.states[:, 1] - re.true_states[:, 1]) ** 2)) < 0.1


def test_tuples_are_trajectories():
    from koopman_models import Trajectory

    rolls = collect_excitation_rollouts(2, 30, seed=0, measurement="encoder")
    for t in as_tuples(rolls) + as_tuples(rolls, true=True):
        traj = Trajectory(*t)
        assert traj.n_steps == 30 and traj.n_states == 4 and traj.n_inputs == 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_rollouts": 0}, "n_rollouts"),
        ({"n_samples": 0}, "n_samples"),
        ({"measurement": "camera"}, "measurement"),
        ({"amplitude": (1.0, 0.5)}, "amplitude"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = {"n_rollouts": 1, "n_samples": 10, "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        collect_excitation_rollouts(**args)


def test_gives_up_when_every_draw_leaves_the_track():
    with pytest.raises(RuntimeError, match="left the track"):
        collect_excitation_rollouts(
            1, 300, seed=0, amplitude=1.0, omega=1.0, phase=np.pi / 2, max_rejections=3
        )
