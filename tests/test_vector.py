"""CartPendulumVectorEnv: agreement with the single env and its kernel, autoreset, bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import pendulum_env
from pendulum_env import CartPendulumEnv, CartPendulumVectorEnv, compiled_kernel
from pendulum_env.batch_kernel import POLY_TRIG_MIN_BATCH, BatchRK4
from pendulum_env.compiled_kernel import CompiledRK4, compiled_kernel_available
from pendulum_env.dynamics import motion_constants, rk4_components

needs_numba = pytest.mark.skipif(not compiled_kernel_available(), reason="numba not installed")
#: every vector-env test runs on both RK4 kernels
KERNELS = ["numpy", pytest.param("numba", marks=needs_numba)]
with_kernels = pytest.mark.parametrize("kernel", KERNELS)


@with_kernels
def test_each_env_agrees_with_a_single_env(kernel):
    """Env i of the vector env and a single env from the same state, same actions: 1e-12."""
    n, steps = 8, 150
    rng = np.random.default_rng(0)
    starts = np.column_stack(
        [
            rng.uniform(-0.2, 0.2, n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-4.0, 4.0, n),
            rng.uniform(-3.0, 3.0, n),
        ]
    )
    actions = rng.uniform(-1.2, 1.2, size=(steps, n, 1)).astype(np.float32)  # some get clipped
    venv = CartPendulumVectorEnv(
        n, task="swingup", params=pendulum_env.CartPendulumParams(), kernel=kernel
    )
    obs, _ = venv.reset(seed=0, options={"state": starts})
    vec_obs, vec_rew = [obs], []
    for a in actions:
        obs, rew, term, trunc, _ = venv.step(a)
        assert not (term.any() or trunc.any())
        vec_obs.append(obs)
        vec_rew.append(rew)
    vec_obs, vec_rew = np.array(vec_obs), np.array(vec_rew)
    for i in range(n):
        env = CartPendulumEnv(task="swingup")
        o, _ = env.reset(options={"state": starts[i]})
        single_obs, single_rew = [o], []
        for a in actions[:, i]:
            o, r, *_ = env.step(a)
            single_obs.append(o)
            single_rew.append(r)
        np.testing.assert_allclose(vec_obs[:, i], np.array(single_obs), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(vec_rew[:, i], single_rew, rtol=1e-12, atol=1e-12)


def test_make_vec_with_vector_entry_point_at_1024_envs():
    for env_id, (_, steps) in pendulum_env.ENV_IDS.items():
        envs = gym.make_vec(env_id, num_envs=1024, vectorization_mode="vector_entry_point")
        assert isinstance(envs, CartPendulumVectorEnv)
        assert envs.max_episode_steps == steps
        assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (1024, 4) and obs.dtype == np.float64
        envs.action_space.seed(0)
        for _ in range(5):
            obs, rew, term, trunc, info = envs.step(envs.action_space.sample())
            assert envs.observation_space.contains(obs)
            assert rew.shape == term.shape == trunc.shape == (1024,)
            assert rew.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_
            assert info["termination"].shape == (1024,)
        envs.close()
    balance = gym.make_vec(
        "pendulum_env/CartPendulumBalance-v0", num_envs=4, angle_limit=0.2, max_episode_steps=9
    )
    assert balance.unwrapped.task.angle_limit == 0.2 and balance.max_episode_steps == 9


@with_kernels
def test_next_step_autoreset_after_termination(kernel):
    venv = CartPendulumVectorEnv(3, task="identification", kernel=kernel)
    starts = np.array([[0.499, 1.0, math.pi, 0.0], [0.0, 0.0, math.pi, 0.0], [0.0, 0.0, 3.0, 0.0]])
    venv.reset(seed=0, options={"state": starts})
    obs, rew, term, trunc, info = venv.step(np.ones((3, 1)))
    np.testing.assert_array_equal(term, [True, False, False])
    assert list(info["termination"]) == ["track", "", ""]
    np.testing.assert_array_equal(info["_termination"], term)
    assert obs[0, 0] > 0.5  # the terminal observation is returned on the terminating step
    before = obs.copy()
    obs, rew, term, trunc, info = venv.step(np.ones((3, 1)))
    # env 0 is reset (its action ignored): the task's start, reward 0, no flags
    np.testing.assert_array_equal(obs[0], [0.0, 0.0, math.pi, 0.0])
    assert rew[0] == 0.0 and not term[0] and not trunc[0]
    assert venv.time[0] == 0.0 and venv.time[1] == pytest.approx(0.02)
    assert np.all(obs[1:] != before[1:])  # the others kept going
    obs, *_ = venv.step(np.ones((3, 1)))
    assert obs[0, 1] > 0.0  # and env 0 runs again


@with_kernels
def test_truncation_is_counted_inside(kernel):
    venv = CartPendulumVectorEnv(2, task="swingup", max_episode_steps=3, kernel=kernel)
    venv.reset(seed=1)
    flags = [venv.step(np.zeros((2, 1)))[3].copy() for _ in range(4)]
    np.testing.assert_array_equal(flags, [[False] * 2, [False] * 2, [True] * 2, [False] * 2])
    # step 4 was the reset step: back to a fresh start and counting from zero
    assert np.all(venv.time == 0.0)


@with_kernels
def test_seeding_is_deterministic(kernel):
    def run(seed):
        venv = CartPendulumVectorEnv(16, task="balance", kernel=kernel)
        obs, _ = venv.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(100):  # long enough for several balance episodes to end and restart
            out.append(venv.step(rng.uniform(-1, 1, (16, 1)))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.allclose(run(3), run(4))


@with_kernels
def test_action_shapes_clipping_and_errors(kernel):
    venv = CartPendulumVectorEnv(4, kernel=kernel)
    venv.reset(seed=0)
    a = np.array([0.5, -0.5, 2.0, -7.0])
    o1 = venv.step(a)[0]
    venv.reset(seed=0)
    o2 = venv.step(np.clip(a, -1, 1)[:, None])[0]
    np.testing.assert_array_equal(o1, o2)  # (N,) == (N, 1), and clipped
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="inf"):
        venv.step(np.array([[0.0], [0.0], [np.inf], [0.0]]))
    with pytest.raises(ValueError, match=r"shape \(4, 1\) or \(4,\)"):
        venv.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"shape \(4, 1\) or \(4,\)"):
        venv.step(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="numeric"):
        venv.step(["a", "b", "c", "d"])
    with pytest.raises(ValueError, match="num_envs"):
        CartPendulumVectorEnv(0)


def test_reset_options_state():
    venv = CartPendulumVectorEnv(3, task="balance")
    obs, _ = venv.reset(options={"state": [0.1, 0.0, 0.2, 0.0]})
    np.testing.assert_array_equal(obs, np.tile([0.1, 0.0, 0.2, 0.0], (3, 1)))
    with pytest.raises(ValueError, match=r"\(3, 4\)"):
        venv.reset(options={"state": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="finite"):
        venv.reset(options={"state": [np.nan, 0, 0, 0]})
    with pytest.raises(ValueError, match="outside"):
        venv.reset(options={"state": [0, 0, 0, 1e3]})


@with_kernels
def test_nonfinite_and_out_of_bounds_envs_terminate_alone(kernel):
    venv = CartPendulumVectorEnv(3, force_gain=1e300, kernel=kernel)
    obs0, _ = venv.reset(seed=0)
    obs, rew, term, _, info = venv.step(np.array([1.0, 0.0, 0.0]))
    assert list(info["termination"]) == ["nonfinite", "", ""]
    np.testing.assert_array_equal(obs[0], obs0[0])
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    venv = CartPendulumVectorEnv(2, force_gain=1e4, kernel=kernel)
    obs0, _ = venv.reset(seed=0)
    obs, _, term, _, info = venv.step(np.array([0.0, 1.0]))
    assert list(info["termination"]) == ["", "bounds"]
    np.testing.assert_array_equal(term, [False, True])
    np.testing.assert_array_equal(obs[1], obs0[1])
    assert venv.observation_space.contains(obs)


def test_render_returns_one_frame_per_env():
    venv = CartPendulumVectorEnv(2, render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and frames[0].shape[2] == 3 and frames[0].dtype == np.uint8
    assert CartPendulumVectorEnv(2).render() is None
    with pytest.raises(ValueError, match="render_mode must be one of"):
        CartPendulumVectorEnv(2, render_mode="human")  # the batch draws frames only
    assert CartPendulumVectorEnv(2, dt=0.02).metadata["render_fps"] == 50


@pytest.mark.parametrize("n", [8, 600])  # 600 >= POLY_TRIG_MIN_BATCH: stage angles by polynomials
@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("kernel_type", [BatchRK4, pytest.param(CompiledRK4, marks=needs_numba)])
def test_batch_kernel_agrees_with_rk4_components(n, substeps, kernel_type):
    """The in-place kernel against the plain one to 1e-12, from slow to fast swings (the fastest
    batch needs every polynomial degree or, beyond them, libm)."""
    assert (n >= POLY_TRIG_MIN_BATCH) == (n == 600)
    k = motion_constants(pendulum_env.CartPendulumParams())
    h = 0.01 / substeps
    rng = np.random.default_rng(1)
    for omega_scale in (0.2, 3.0, 12.0, 40.0, 95.0):
        start = np.array(
            [
                rng.uniform(-0.4, 0.4, n),
                rng.uniform(-1.0, 1.0, n),
                rng.uniform(-4.0, 4.0, n),
                rng.uniform(-omega_scale, omega_scale, n),
            ]
        )
        kernel = kernel_type(k, n, h, substeps)
        kernel.set_state(start)
        x, v, th, w = start
        for _ in range(40):
            gu = k.force_gain * rng.uniform(-1.0, 1.0, n)
            x, v, th, w = rk4_components(x, v, th, w, gu, h, substeps, k, np.sin, np.cos)
            got = kernel.step(gu)  # rows [x, θ, v, ω]
            for row, want in zip(got, (x, th, v, w), strict=True):
                np.testing.assert_allclose(row, want, rtol=1e-12, atol=1e-12)


@with_kernels
def test_failed_step_with_substeps_keeps_the_start_state(kernel):
    venv = CartPendulumVectorEnv(2, force_gain=1e4, substeps=3, kernel=kernel)
    obs0, _ = venv.reset(seed=0)
    obs, _, term, _, info = venv.step(np.array([0.0, 1.0]))
    assert list(info["termination"]) == ["", "bounds"]
    np.testing.assert_array_equal(obs[1], obs0[1])
    np.testing.assert_array_equal(term, [False, True])


@needs_numba
def test_compiled_sincos_is_within_two_ulp_of_libm():
    """The branch-free sin/cos of the compiled kernel over the whole observation range of θ."""
    import numba

    kernel = numba.njit(compiled_kernel._sincos)
    rng = np.random.default_rng(3)
    angles = np.concatenate(
        [
            rng.uniform(-1e4, 1e4, 20_000),
            rng.uniform(-4.0, 4.0, 20_000),
            np.arange(-40, 41) * (math.pi / 4),  # quadrant edges and their neighbours
            np.nextafter(np.arange(-8, 9) * (math.pi / 2), np.inf),
            [0.0, -0.0, 1e-300, 5e-324],
        ]
    )
    got = np.array([kernel(t) for t in angles])
    for column, libm in ((0, np.sin), (1, np.cos)):
        want = libm(angles)
        # ulps of the larger of the two magnitudes: near a zero of sin/cos, |error| ≲ 2⁻⁵³
        scale = np.spacing(np.maximum(np.abs(want), 0.5))
        assert np.max(np.abs(got[:, column] - want) / scale) <= 2.0
    for bad in (np.nan, np.inf, -np.inf):
        assert all(math.isnan(v) for v in kernel(bad))


@needs_numba
def test_kernels_give_the_same_episodes():
    """numba and numpy vector envs, same seed and actions, through terminations and resets."""
    n = 700  # numpy's kernel takes its polynomial stage angles from POLY_TRIG_MIN_BATCH envs on
    assert n >= POLY_TRIG_MIN_BATCH
    runs = []
    for kernel in ("numpy", "numba"):
        venv = CartPendulumVectorEnv(n, task="balance", kernel=kernel, force_gain=40.0)
        assert venv.kernel == kernel
        obs, _ = venv.reset(seed=5)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(120):
            obs, rew, term, trunc, info = venv.step(rng.uniform(-1.5, 1.5, (n, 1)))
            out.append(np.column_stack([obs, rew, term, trunc, info["termination"] != ""]))
        runs.append(np.array(out[1:]))
    np.testing.assert_allclose(runs[1], runs[0], rtol=1e-11, atol=1e-11)
    assert runs[0][..., 5].sum() > 0  # some episodes terminated and restarted


@needs_numba
def test_a_stale_compiled_kernel_is_detected():
    def wrong(old, new, u, gain, h, substeps, k, high, obs, outcome):
        new[...] = old  # does not move: not the equations of pendulum_env.dynamics
        return 0

    assert compiled_kernel._agrees_with_dynamics(compiled_kernel.checked_advance())
    assert not compiled_kernel._agrees_with_dynamics(wrong)


def test_unknown_kernel_is_refused():
    with pytest.raises(ValueError, match="kernel must be one of"):
        CartPendulumVectorEnv(2, kernel="cuda")
