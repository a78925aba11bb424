"""KoopmanSurrogateEnv: steps equal the model's predictor, shared task code, checkers, guard."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pendulum_env
from koopman_models import PQEDMD
from pendulum_env.control_data import collect_upright_rollouts
from pendulum_env.surrogate import KoopmanSurrogateEnv


@pytest.fixture(scope="module")
def data():
    return collect_upright_rollouts(60, seed=1)


@pytest.fixture(scope="module", params=["append", "replace"])
def model(request, data):
    kw = {"trig": [2], "trig_mode": "replace"} if request.param == "replace" else {}
    return PQEDMD(family="legendre", p=3, q=1.0, **kw).fit(data)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory, data):
    model = PQEDMD(family="legendre", p=3, q=1.0).fit(data)
    return model.save(tmp_path_factory.mktemp("surrogate") / "model.npz")


def test_steps_equal_model_predict(model):
    env = KoopmanSurrogateEnv(model, task="balance")
    obs, _ = env.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(60, 1)).astype(np.float32)
    observed = [obs]
    for a in actions:
        obs, _, terminated, truncated, _ = env.step(a)
        assert not truncated
        observed.append(obs)
        if terminated:
            break
    observed = np.array(observed)
    # Same start as the real env with the same seed (the task draws it in both).
    real_start, _ = pendulum_env.CartPendulumEnv(task="balance").reset(seed=3)
    pred = model.predict(real_start, actions[: len(observed) - 1].astype(float))
    np.testing.assert_allclose(observed, pred, rtol=0, atol=1e-12)
    assert len(observed) > 10


def test_relift_is_the_models_relifted_step(model):
    env = KoopmanSurrogateEnv(model, relift=True)
    obs, _ = env.reset(seed=2)
    for u in (0.25, -0.5, 0.125):  # exact in float32
        expected = model.predict(obs, [[u]], predictor="relifted")[1]
        obs, *_ = env.step(np.array([u], dtype=np.float32))
        np.testing.assert_allclose(obs, expected, atol=1e-12)


def _kinds():
    out = []
    for mode in ("append", "replace"):
        for kind in ("linear", "bilinear-lifted", "bilinear-relifted", "linear-relifted"):
            out.append((mode, kind))
    return out


@pytest.fixture(scope="module", params=_kinds(), ids=lambda p: f"{p[0]}-{p[1]}")
def any_model(request, data):
    mode, kind = request.param
    kw = {"trig": [2], "trig_mode": "replace"} if mode == "replace" else {}
    if kind.startswith("bilinear"):
        kw["inputs"] = "bilinear"
    if kind.endswith("relifted"):
        kw["predictor"] = "relifted"
    return PQEDMD(family="legendre", p=3, q=1.0, **kw).fit(data), mode


def test_env_equals_predict_for_linear_and_bilinear_lifted_and_relifted(any_model):
    model, mode = any_model
    env = KoopmanSurrogateEnv(model, task="balance")  # relift=None: the model's predictor
    assert env.relift == (model.predictor == "relifted")
    obs, _ = env.reset(options={"state": [0.01, -0.02, 0.05, 0.1]})
    actions = np.random.default_rng(5).uniform(-1, 1, size=(80, 1)).astype(np.float32)
    observed = [obs]
    for a in actions:
        obs, _, terminated, truncated, info = env.step(a)
        assert not info.get("diverged"), info
        observed.append(obs)
        if terminated or truncated:
            break
    observed = np.array(observed)
    assert len(observed) > 20
    pred = model.predict([0.01, -0.02, 0.05, 0.1], actions[: len(observed) - 1].astype(float))
    if mode == "append" and model.predictor == "relifted":  # same operations: bit for bit
        np.testing.assert_array_equal(observed, pred)
    np.testing.assert_allclose(observed, pred, rtol=0, atol=1e-12)
    if model.inputs == "bilinear" and model.predictor == "lifted":
        # the bilinear term matters here: dropping N changes the observations
        lin = KoopmanSurrogateEnv(model)
        lin._N = np.zeros_like(lin._N)
        o, _ = lin.reset(options={"state": [0.01, -0.02, 0.05, 0.1]})
        for a in actions[:20]:
            o, *_ = lin.step(a)
        assert np.abs(o - observed[20]).max() > 1e-6


def test_relifted_env_clips_with_the_models_margin(data):
    model = PQEDMD(family="legendre", p=3, q=1.0, inputs="bilinear", predictor="relifted").fit(data)
    start = [0.0, 0.0, 0.1, 0.0]
    u = np.full((40, 1), 1.0)  # pushes the state out of the training box
    runs = []
    for margin in ("model", 0.0, None):
        env = KoopmanSurrogateEnv(model, task="identification", relift_margin=margin)
        obs, _ = env.reset(options={"state": start})
        observed = [obs]
        for a in u:
            obs, _, terminated, truncated, _ = env.step(a.astype(np.float32))
            if terminated or truncated:
                break
            observed.append(obs)
        observed = np.array(observed)
        m = model.relift_margin if margin == "model" else margin
        ref = PQEDMD.from_state(model.get_state()).set_params(relift_margin=m)
        pred = ref.predict(start, u[: len(observed) - 1], predictor="relifted")
        np.testing.assert_allclose(observed, pred, rtol=0, atol=1e-12)
        runs.append(observed)
    k = min(len(r) for r in runs)
    assert np.abs(runs[1][:k] - runs[2][:k]).max() > 1e-9  # the clipping is active here


def test_reward_and_termination_come_from_the_task(model):
    env = KoopmanSurrogateEnv(model, task="balance")
    env.reset(seed=0, options={"state": [0.49, 0.0, 0.0, 0.0]})
    task = env.task
    for _ in range(200):
        before = env.state
        obs, reward, terminated, _, info = env.step(np.array([1.0], dtype=np.float32))
        assert reward == pytest.approx(float(task.reward(before, 1.0, obs)))
        term, _ = task.termination(obs)
        assert terminated == bool(term)
        if terminated:
            break
    assert terminated and info["termination"] in ("track", "angle")
    assert not info.get("diverged", False)
    swing = KoopmanSurrogateEnv(model, task="swingup")
    obs, _ = swing.reset(seed=1, options={"state": [0.1, 0.0, 0.2, 0.0]})
    obs, reward, *_ = swing.step(np.array([0.0], dtype=np.float32))
    assert reward == pytest.approx(float(swing.task.reward(None, 0.0, obs)))


def test_spaces_match_the_real_task(model):
    ids = {"identification": "", "balance": "Balance", "swingup": "SwingUp"}
    for task, suffix in ids.items():
        real = gym.make(f"pendulum_env/CartPendulum{suffix}-v0")
        sur = KoopmanSurrogateEnv(model, task=task)
        assert sur.observation_space == real.observation_space
        assert sur.action_space == real.action_space


def test_registered_env_and_both_checkers(model_path):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("pendulum_env/CartPendulumSurrogate-v0", model=model_path)
    assert env.unwrapped.task.name == "balance"
    check_env(env.unwrapped)  # with a spec: the render mode is re-made from the path too
    sb3_check_env(env.unwrapped, warn=True)
    other = gym.make(
        "pendulum_env/CartPendulumSurrogate-v0", model=PQEDMD.load(model_path), task="swingup"
    )
    assert other.unwrapped.task.name == "swingup"
    check_env(other.unwrapped)  # the checker re-makes the env from its spec: the model deep-copies
    check_env(KoopmanSurrogateEnv(PQEDMD.load(model_path)), skip_render_check=True)
    frame = KoopmanSurrogateEnv(model_path, render_mode="rgb_array")
    frame.reset(seed=0)
    assert frame.render().ndim == 3
    with pytest.raises(ValueError, match="render_mode must be one of"):
        KoopmanSurrogateEnv(model_path, render_mode="human")


def _with_matrices(data, A, B):
    """A real fitted model (constant + the four states, d = 5) with its A and B replaced."""
    model = PQEDMD(family="legendre", p=2, q=1.0).fit(data)
    assert model.A.shape == (5, 5)
    model.A_, model.B_ = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    return model


@pytest.fixture
def exploding(data):
    """The lifted state grows by 10x per step."""
    return _with_matrices(data, 10.0 * np.eye(5), np.ones((5, 1)))


@pytest.fixture
def still(data):
    """The lifted state never moves: episodes can only end by truncation."""
    return _with_matrices(data, np.eye(5), np.zeros((5, 1)))


def test_divergence_guard(exploding):
    env = KoopmanSurrogateEnv(exploding, task="identification", max_lifted_norm=1e3)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        new, reward, terminated, _, info = env.step(np.array([0.0], dtype=np.float32))
        if terminated:
            break
        obs = new
    assert terminated and info["diverged"] and info["termination"] == "diverged"
    assert env.observation_space.contains(new) and np.isfinite(reward)
    np.testing.assert_array_equal(new, obs)  # the diverging step is not taken


def test_bad_models_and_actions(model):
    with pytest.raises(ValueError, match="fitted PQEDMD"):
        KoopmanSurrogateEnv(PQEDMD())
    with pytest.raises(ValueError, match="fitted PQEDMD"):
        KoopmanSurrogateEnv(object())
    env = KoopmanSurrogateEnv(model)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError):
        env.step(np.zeros(2))


def test_registration_does_not_import_koopman_models():
    code = (
        "import sys, gymnasium as gym, pendulum_env\n"
        "assert 'pendulum_env/CartPendulumSurrogate-v0' in gym.registry\n"
        "assert 'koopman_models' not in sys.modules\n"
        "assert pendulum_env.KoopmanSurrogateEnv.__name__ == 'KoopmanSurrogateEnv'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(
    ("task", "real_id", "start"),
    [
        ("identification", "pendulum_env/CartPendulum-v0", [0.0, 0.0, np.pi, 0.0]),
        ("balance", "pendulum_env/CartPendulumBalance-v0", [0.0, 0.0, 0.0, 0.0]),
    ],
)
def test_truncation_length_is_the_real_tasks(task, real_id, start, still):
    """One registered surrogate id serves every task: its episodes last as long as the real ones."""
    env = gym.make("pendulum_env/CartPendulumSurrogate-v0", model=still, task=task)
    steps = gym.spec(real_id).max_episode_steps
    assert env.unwrapped.max_episode_steps == steps
    env.reset(seed=0, options={"state": start})
    ends = []
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        ends.append((terminated, truncated))
    assert ends[:-1] == [(False, False)] * (steps - 1) and ends[-1] == (False, True)
    with pytest.raises(ValueError, match="max_episode_steps"):
        KoopmanSurrogateEnv(still, max_episode_steps=0)


def test_data_margin_ends_an_episode_that_leaves_the_data(data):
    """data_margin: the episode ends (``"outside_data"``) at the first state whose scaled
    embedded variables leave the widened data box, checked here from the model's own range."""
    model = PQEDMD(family="legendre", p=3, q=1.0, inputs="bilinear", predictor="relifted").fit(data)
    lo, hi = model.t_range_
    start = [0.0, 0.0, 0.1, 0.0]
    for margin in (0.0, 0.25):
        env = KoopmanSurrogateEnv(model, task="identification", data_margin=margin)
        env.reset(options={"state": start})
        k, terminated, truncated = 0, False, False
        while not (terminated or truncated) and k < 400:
            _, _, terminated, truncated, info = env.step(np.array([1.0], np.float32))
            k += 1
        assert terminated and info["termination"] == "outside_data", (margin, k, info)
        t = model.scaling_.transform(model.embedding_.transform(info["state"][None]))[0]
        w = hi - lo
        assert np.any((t < lo - margin * w) | (t > hi + margin * w))  # outside now
        assert k > 1  # the start and the first step were inside
    never = KoopmanSurrogateEnv(model, task="identification")
    never.reset(options={"state": start})
    ends = set()
    for _ in range(400):
        _, _, terminated, truncated, info = never.step(np.array([1.0], np.float32))
        ends.add(info.get("termination", ""))
        if terminated or truncated:
            break
    assert "outside_data" not in ends
    for bad in (-0.1, float("nan"), "x", True):
        with pytest.raises(ValueError, match="data_margin must be None or a finite number"):
            KoopmanSurrogateEnv(model, data_margin=bad)
