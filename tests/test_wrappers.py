"""Tests of the excitation, encoder and Kalman wrappers on the registered envs."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # check_env renders every declared mode

import pendulum_env  # noqa: F401  (registers the ids)
from pendulum_env.estimation import kalman_velocity
from pendulum_env.wrappers import (
    EncoderNoise,
    KalmanVelocityEstimator,
    SinusoidalExcitation,
)

IDS = [
    "pendulum_env/CartPendulum-v0",
    "pendulum_env/CartPendulumBalance-v0",
    "pendulum_env/CartPendulumSwingUp-v0",
]
STACKS: dict[str, Callable[[gym.Env], gym.Env]] = {
    "excitation": lambda e: SinusoidalExcitation(e),
    "excitation-additive": lambda e: SinusoidalExcitation(e, additive=True),
    "encoder": lambda e: EncoderNoise(e),
    "kalman": lambda e: KalmanVelocityEstimator(EncoderNoise(e)),
    "all": lambda e: KalmanVelocityEstimator(EncoderNoise(SinusoidalExcitation(e))),
}
ID = IDS[0]


def _rollout(env: gym.Env, seed: int, n: int, actions: np.ndarray | None = None) -> dict:
    """Observations, rewards, infos of one episode (stops at its end)."""
    obs, info = env.reset(seed=seed)
    out: dict[str, list] = {"obs": [obs], "reward": [], "info": [info], "done": []}
    for k in range(n):
        a = env.action_space.sample() if actions is None else actions[k]
        obs, r, term, trunc, info = env.step(a)
        out["obs"].append(obs)
        out["reward"].append(r)
        out["info"].append(info)
        out["done"].append((term, trunc))
        if term or trunc:
            break
    return out


def test_kalman_beats_finite_differences_on_excited_rollouts() -> None:
    # Noisy excited rollouts as in the paper's section 4; true velocities from info["state"].
    env = EncoderNoise(SinusoidalExcitation(gym.make(ID, max_episode_steps=300)))
    err: dict[str, list[np.ndarray]] = {"kalman": [], "central": [], "backward": []}
    for seed in range(6):
        ro = _rollout(env, seed, 300, actions=np.zeros((300, 1), np.float32))
        y = np.array(ro["obs"])
        true = np.array([i["state"] for i in ro["info"]])[:, [1, 3]]
        est = kalman_velocity(y, env.unwrapped.dt)[:, [1, 3]]
        err["kalman"].append(est[1:-1] - true[1:-1])
        err["central"].append(np.gradient(y, env.unwrapped.dt, axis=0)[1:-1] - true[1:-1])
        err["backward"].append((np.diff(y, axis=0) / env.unwrapped.dt)[:-1] - true[1:-1])
    rms = {k: np.sqrt(np.mean(np.concatenate(v) ** 2, axis=0)) for k, v in err.items()}
    print("\nvelocity RMS error [v m/s, ω rad/s] on 6 excited noisy rollouts:")
    for k, v in rms.items():
        print(f"  {k:9s} {v[0]:.4f}  {v[1]:.4f}")
    assert np.all(rms["kalman"] < 0.9 * rms["central"]), rms
    assert np.all(rms["kalman"] < 0.5 * rms["backward"]), rms


@pytest.mark.parametrize("steady", [True, False])
def test_offline_function_equals_online_wrapper(steady: bool) -> None:
    env = gym.make(ID)
    env = KalmanVelocityEstimator(EncoderNoise(SinusoidalExcitation(env)), steady_state=steady)
    ro = _rollout(env, 5, 250)
    online = np.array(ro["obs"])
    y = np.array([i["measurement"] for i in ro["info"]])
    offline = kalman_velocity(y, env.unwrapped.dt, steady_state=steady)
    np.testing.assert_allclose(offline, online, rtol=0, atol=1e-9)
    np.testing.assert_allclose(online[0], [y[0, 0], 0.0, y[0, 1], 0.0])
    np.testing.assert_array_equal(online, np.array([i["estimate"] for i in ro["info"]]))


def test_kalman_noise_defaults_follow_the_encoder() -> None:
    env = KalmanVelocityEstimator(EncoderNoise(gym.make(ID), position_std=2e-3, angle_std=0.0))
    res = 2 * np.pi / 4096
    np.testing.assert_allclose(
        env.kalman.measurement_std, [np.sqrt(4e-6 + 1e-8 / 12), res / np.sqrt(12)]
    )
    exact = KalmanVelocityEstimator(EncoderNoise(gym.make(ID), 0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(exact.kalman.measurement_std, 1e-6)
    given = KalmanVelocityEstimator(EncoderNoise(gym.make(ID)), measurement_std=(1e-3, 2e-3))
    np.testing.assert_allclose(given.kalman.measurement_std, [1e-3, 2e-3])


def test_quantization_puts_readings_on_the_grid() -> None:
    res = np.array([1e-3, 2 * np.pi / 1024])
    env = EncoderNoise(SinusoidalExcitation(gym.make(ID)), res[0], res[1], 0.0, 0.0)
    ro = _rollout(env, 0, 200)
    y = np.array(ro["obs"])
    true = np.array([i["state"] for i in ro["info"]])[:, [0, 2]]
    counts = y / res
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    assert np.all(np.abs(y - true) <= res / 2 + 1e-12)
    assert len(np.unique(y[:, 0])) > 10  # the cart did move across many counts
    # Everything off: the reading is the true [x, θ].
    raw = EncoderNoise(SinusoidalExcitation(gym.make(ID)), 0.0, 0.0, 0.0, 0.0)
    ro = _rollout(raw, 0, 50)
    np.testing.assert_array_equal(
        np.array(ro["obs"]), np.array([i["state"] for i in ro["info"]])[:, [0, 2]]
    )


def test_noise_std_matches_configuration() -> None:
    std = np.array([2e-3, 5e-3])
    env = EncoderNoise(gym.make(ID), 0.0, 0.0, std[0], std[1])
    errors = []
    for seed in range(4):  # the identification task starts at rest: 4 × 500 samples
        ro = _rollout(env, seed, 500, actions=np.zeros((500, 1), np.float32))
        y = np.array(ro["obs"])
        errors.append(y - np.array([i["state"] for i in ro["info"]])[:, [0, 2]])
    e = np.concatenate(errors)
    assert e.shape[0] > 1500
    np.testing.assert_allclose(e.std(axis=0), std, rtol=0.05)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * std / np.sqrt(e.shape[0]))
    assert abs(np.corrcoef(e.T)[0, 1]) < 0.1  # independent channels


def test_excitation_input_is_the_sinusoid_and_is_applied() -> None:
    env = SinusoidalExcitation(gym.make(ID))
    ro = _rollout(env, 11, 150)
    exc = ro["info"][0]["excitation"]
    assert 0.1 <= exc["amplitude"] <= 1.0
    assert np.pi <= exc["omega"] <= 3 * np.pi
    assert 0.0 <= exc["phase"] <= 2 * np.pi
    steps = ro["info"][1:]
    k = np.arange(len(steps))
    u = np.array([i["excitation_input"] for i in steps])
    expected = exc["amplitude"] * np.sin(exc["omega"] * k * env.unwrapped.dt + exc["phase"])
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.input_at(k), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose([i["excitation_time"] for i in steps], k * env.unwrapped.dt)
    assert all(i["excitation"] == exc for i in steps)
    # The same inputs given to a bare env reproduce the states: the input really was applied.
    bare = gym.make(ID)
    bare.reset(seed=11)
    for i, uk in zip(steps, u, strict=True):
        _, _, _, _, info = bare.step(np.array([uk]))
        np.testing.assert_array_equal(info["state"], i["state"])


def test_additive_excitation_adds_and_clips() -> None:
    env = SinusoidalExcitation(gym.make(ID), amplitude=0.8, omega=2.0, phase=0.5, additive=True)
    env.reset(seed=0)
    assert env.excitation == {"amplitude": 0.8, "omega": 2.0, "phase": 0.5}
    for k, a in enumerate([0.1, -0.3, 0.9, -1.0]):
        _, _, _, _, info = env.step(np.array([a], np.float32))
        raw = 0.8 * math.sin(2.0 * k * env.dt + 0.5) + float(np.float32(a))
        assert info["excitation_input"] == pytest.approx(min(max(raw, -1.0), 1.0), abs=1e-12)
    # Non-additive mode ignores the agent.
    quiet = SinusoidalExcitation(gym.make(ID), amplitude=0.5, omega=3.0, phase=0.0)
    quiet.reset(seed=0)
    _, _, _, _, i1 = quiet.step(np.array([1.0], np.float32))
    _, _, _, _, i2 = quiet.step(np.array([-1.0], np.float32))
    assert i1["excitation_input"] == 0.0
    assert i2["excitation_input"] == pytest.approx(0.5 * math.sin(3.0 * 0.01))


def test_excitation_replay_through_options() -> None:
    env = SinusoidalExcitation(gym.make(ID))
    _, info = env.reset(seed=0, options={"excitation": {"amplitude": 0.3, "omega": 5.0}})
    assert info["excitation"]["amplitude"] == 0.3 and info["excitation"]["omega"] == 5.0
    _, drawn = env.reset(seed=0)
    assert info["excitation"]["phase"] == drawn["excitation"]["phase"]  # same stream
    with pytest.raises(ValueError, match=r"unknown keys \['freq'\]"):
        env.reset(options={"excitation": {"freq": 1.0}})


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("stack", list(STACKS))
def test_seeds_make_rollouts_identical_and_distinct(env_id: str, stack: str) -> None:
    def run(seed: int) -> dict:
        env = STACKS[stack](gym.make(env_id))
        env.action_space.seed(seed)
        return _rollout(env, seed, 40)

    a, b, c = run(3), run(3), run(4)
    assert len(a["obs"]) == len(b["obs"])
    np.testing.assert_array_equal(np.array(a["obs"]), np.array(b["obs"]))
    np.testing.assert_array_equal(a["reward"], b["reward"])
    for ia, ib in zip(a["info"], b["info"], strict=True):
        np.testing.assert_array_equal(ia["state"], ib["state"])
        assert ia.get("excitation") == ib.get("excitation")
    n = min(len(a["obs"]), len(c["obs"]))
    assert not np.array_equal(np.array(a["obs"][:n]), np.array(c["obs"][:n]))


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("stack", list(STACKS))
def test_env_checkers_pass_through_wrappers(env_id: str, stack: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = STACKS[stack](gym.make(env_id))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "wrapped env" and the unbounded-θ notices
        check_env(env)
        sb3_check_env(env, warn=False)
    env.close()


def test_bad_inputs() -> None:
    base = gym.make(ID)
    with pytest.raises(ValueError, match=r"amplitude range must satisfy low <= high"):
        SinusoidalExcitation(base, amplitude=(1.0, 0.5))
    with pytest.raises(ValueError, match=r"amplitude must be >= 0\.0"):
        SinusoidalExcitation(base, amplitude=(-0.5, 0.5))
    with pytest.raises(ValueError, match=r"omega must be >= 0\.0"):
        SinusoidalExcitation(base, omega=-1.0)
    with pytest.raises(ValueError, match="phase must be finite"):
        SinusoidalExcitation(base, phase=(0.0, np.inf))
    with pytest.raises(ValueError, match=r"omega must be a float or a \(low, high\) pair"):
        SinusoidalExcitation(base, omega=(1.0, 2.0, 3.0))
    exc = SinusoidalExcitation(base)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        exc.step(np.zeros(1, np.float32))
    exc.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        exc.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match=r"action must have shape \(1,\), got shape \(2,\)"):
        exc.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="position_resolution must be finite and >= 0"):
        EncoderNoise(base, position_resolution=-1e-4)
    with pytest.raises(ValueError, match="angle_std must be finite and >= 0"):
        EncoderNoise(base, angle_std=np.nan)
    with pytest.raises(ValueError, match="needs a 2-d measurement observation"):
        KalmanVelocityEstimator(base)
    with pytest.raises(ValueError, match="needs a 2-d measurement observation"):
        KalmanVelocityEstimator(SinusoidalExcitation(base))
    with pytest.raises(ValueError, match="jerk_intensity must be finite and > 0"):
        KalmanVelocityEstimator(EncoderNoise(base), jerk_intensity=0.0)
