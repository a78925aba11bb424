"""SB3 agents, their hyperparameters, and the real-env evaluation shared with the controllers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402

from agents.model_data import (  # noqa: E402
    collect_model_data,
    fit_koopman_model,
    open_loop_error,
)
from agents.rl.agent import (  # noqa: E402
    RLAgent,
    env_spec,
    make_agent,
    make_train_env,
    observation_features,
    vectorize_envs,
)
from agents.rl.evaluation import RealEnvEvalCallback, evaluate_agent, make_eval_env  # noqa: E402
from agents.rl.hyperparams import ALGORITHMS, HYPERPARAMS, TASKS, get_hyperparams  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def balance_model():
    """A small Koopman model around the upright (1000 real steps, one basis)."""
    data = collect_model_data("balance", 1000, seed=0)
    assert data.real_steps == 1000
    model, info = fit_koopman_model(data, {"p": (2,), "q": (1.0,)})
    assert info["status"] == "ok"
    return model


def test_hyperparams_cover_every_task_and_algorithm():
    assert set(HYPERPARAMS) == {(t, a) for t in TASKS for a in ALGORITHMS}
    params = get_hyperparams("balance", "PPO", n_envs=2)
    assert params["n_envs"] == 2 and params["features"] == "wrapped"
    assert HYPERPARAMS[("balance", "ppo")]["n_envs"] == 4  # overrides do not leak


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: get_hyperparams("cartwheel", "ppo"), "unknown task"),
        (lambda: get_hyperparams("balance", "dqn"), "unknown algorithm"),
        (lambda: get_hyperparams("balance", "ppo", features="raw"), "unknown features"),
        (lambda: make_agent("a2c", "balance"), "unknown algorithm"),
        (lambda: evaluate_agent(None, "identification"), "unknown task"),
        (lambda: observation_features(np.zeros(4), "polar"), "unknown features"),
    ],
)
def test_unknown_names_raise_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_train_envs_are_vectorized_seeded_and_normalized():
    env = make_train_env("balance", n_envs=2, seed=5, normalize={"norm_reward": False})
    assert type(env).__name__ == "VecNormalize" and env.num_envs == 2
    env.reset()
    first = env.get_original_obs()  # the raw states (the normalized ones move with the statistics)
    env.seed(5)
    env.reset()
    assert np.array_equal(env.get_original_obs(), first)  # the seed reached the copies
    assert not np.array_equal(first[0], first[1])  # seeded seed, seed + 1
    env.close()
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="n_envs"):
            vectorize_envs(lambda: None, bad)


def test_observation_features():
    s = np.array([[0.1, 0.2, 2 * np.pi + 0.3, -1.0], [0.0, 0.0, np.pi, 0.0]])
    w = observation_features(s, "wrapped")
    assert w.shape == (2, 4) and w.dtype == np.float32
    np.testing.assert_allclose(w[0], [0.1, 0.2, 0.3, -1.0], rtol=1e-6)
    t = observation_features(s[0], "trig")
    np.testing.assert_allclose(t, [0.1, 0.2, np.cos(0.3), np.sin(0.3), -1.0], rtol=1e-6)


@pytest.fixture(scope="module")
def trained_agents():
    agents = {}
    for algo in ALGORITHMS:
        for task in TASKS:
            kw = {"learning_starts": 50} if algo == "sac" else {"n_steps": 64}
            agent = make_agent(algo, task, seed=0, **kw)
            agent.learn(256)
            agents[(algo, task)] = agent
    return agents


def _controllers(model):
    from agents.lqr import KoopmanLQR, LinearizedLQR
    from agents.swingup import EnergySwingUp

    return {
        ("lqr", "balance"): LinearizedLQR(),
        ("koopman_lqr", "balance"): KoopmanLQR(model),
        ("energy_swingup", "swingup"): EnergySwingUp(),
    }


@pytest.mark.slow
def test_every_agent_runs_through_evaluate_policy(trained_agents, balance_model):
    agents = {**trained_agents, **_controllers(balance_model)}
    for (name, task), agent in agents.items():
        env = make_eval_env(task, n_envs=2, seed=3)
        returns, lengths = evaluate_policy(
            agent, env, n_eval_episodes=2, return_episode_rewards=True
        )
        assert len(returns) == 2 and all(np.isfinite(returns)), name
        assert all(1 <= n <= 1000 for n in lengths), name
        env.close()


def test_classical_success_rates(balance_model):
    ctl = _controllers(balance_model)
    res = evaluate_agent(ctl[("lqr", "balance")], "balance", n_episodes=2)
    assert res.success_rate == 1.0 and res.returns == [1000.0, 1000.0]
    res = evaluate_agent(ctl[("energy_swingup", "swingup")], "swingup", n_episodes=2)
    assert res.success_rate == 1.0 and res.mean_return > 500
    stressed = evaluate_agent(ctl[("lqr", "balance")], "balance", n_episodes=2, stress=True)
    assert stressed.success_rate == 1.0


def test_save_load_round_trip(trained_agents, tmp_path):
    obs = np.array([[0.01, -0.02, 0.03, 0.1], [0.0, 0.1, np.pi - 0.2, -0.5]])
    for (algo, task), agent in trained_agents.items():
        path = agent.save(tmp_path / f"{algo}_{task}")
        loaded = RLAgent.load(path)
        assert (loaded.algorithm, loaded.task, loaded.features) == (algo, task, agent.features)
        a1, _ = agent.predict(obs)
        a2, _ = loaded.predict(obs)
        assert a1.shape == (2, 1)
        np.testing.assert_allclose(a1, a2, rtol=1e-6, atol=1e-7)
        single, _ = loaded.predict(obs[0])
        assert single.shape == (1,)
    with pytest.raises(ValueError, match="not a saved RLAgent"):
        RLAgent.load(tmp_path)


def test_eval_callback_records_real_steps(balance_model):
    agent = make_agent("ppo", "balance", seed=1, n_steps=32, n_envs=2)
    cb = RealEnvEvalCallback(agent, "balance", eval_freq=64, n_episodes=1)
    agent.learn(128, callback=cb)
    steps = [r["train_steps"] for r in cb.records]
    assert steps[0] == 0 and steps[-1] == 128 and steps == sorted(set(steps))
    assert [r["real_steps"] for r in cb.records] == steps

    surrogate = make_agent(
        "ppo", "balance", seed=1, n_steps=32, n_envs=2, surrogate_model=balance_model
    )
    assert surrogate.trained_on == "surrogate_lifted"
    cb = RealEnvEvalCallback(surrogate, "balance", 64, n_episodes=1, real_steps=lambda t: 1000)
    surrogate.learn(64, callback=cb)
    assert {r["real_steps"] for r in cb.records} == {1000}
    assert all(0 <= r["success_rate"] <= 1 for r in cb.records)


def test_open_loop_error_of_a_good_model_is_small(balance_model):
    from agents.lqr import LinearizedLQR

    err = open_loop_error(balance_model, LinearizedLQR(), "balance")
    assert err["episode_length"] == 200
    assert err["H50"] < 0.1  # 0.5 s open loop around the upright


def test_an_interrupted_save_keeps_the_previous_files(trained_agents, tmp_path, monkeypatch):
    agent = next(iter(trained_agents.values()))
    path = agent.save(tmp_path / "agent")
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    def half_written(target, *args, **kwargs):  # a full disk: some bytes, then an error
        Path(str(target)).write_bytes(b"PK\x03\x04 truncated")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(agent.model, "save", half_written)
    with pytest.raises(OSError, match="No space"):
        agent.save(path)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before  # no temporary left either


@pytest.mark.parametrize("mode", ["lifted", "relift"])
def test_evaluation_on_the_surrogate_equals_stepping_it_by_hand(balance_model, mode):
    """evaluate_agent(surrogate_model=...) runs the policy on the surrogate env as training
    does: the same return as an episode stepped here, on the surrogate's own state."""
    import gymnasium as gym

    import pendulum_env
    from agents.lqr import LinearizedLQR

    policy = LinearizedLQR()
    res = evaluate_agent(
        policy, "balance", n_episodes=1, seed=77, surrogate_model=balance_model, surrogate_mode=mode
    )
    kw = {"relift": True} if mode == "relift" else {}
    env = gym.make(pendulum_env.SURROGATE_ENV_ID, model=balance_model, task="balance", **kw)
    obs, _ = env.reset(seed=77)
    total, done, xs = 0.0, False, []
    while not done:
        action, _ = policy.predict(obs[None], deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action[0])
        total, done = total + float(reward), terminated or truncated
        xs.append(info["state"][0])
    assert res.returns == [pytest.approx(total)] and res.lengths == [len(xs)]
    assert res.max_abs_x == [pytest.approx(np.max(np.abs(xs)), rel=1e-12)]
    real = evaluate_agent(policy, "balance", n_episodes=1, seed=77)  # the same start, the plant
    assert abs(real.max_abs_x[0] - res.max_abs_x[0]) > 1e-9  # a model is not the plant
    with pytest.raises(ValueError, match="unknown surrogate_mode"):
        evaluate_agent(policy, "balance", surrogate_model=balance_model, surrogate_mode="x")


def test_surrogate_gap_evaluates_the_units_policy_on_its_surrogate_and_the_plant(
    balance_model, tmp_path
):
    import json

    from koopman_pendulum.rl.surrogate_gap import gap_markdown, plot_gap, surrogate_gap

    agent = make_agent(
        "ppo", "balance", seed=3, n_steps=32, n_envs=2, surrogate_model=balance_model,
        surrogate_mode="relift",
    )  # fmt: skip
    agent.learn(64)
    name = "balance__koopman_relift_ppo__seed3__N1000"
    agent.save(tmp_path / "policies" / name)
    (tmp_path / "models").mkdir()
    balance_model.save(tmp_path / "models" / "balance_seed3_N1000.npz")
    (tmp_path / "units").mkdir()
    unit = {"final": {"mean_return": 5.0}, "signature": {"surrogate_env": {"data_margin": 0.0}}}
    (tmp_path / "units" / f"{name}.json").write_text(json.dumps(unit))
    # a unit without its policy is skipped
    (tmp_path / "units" / "balance__koopman_ppo__seed4__N1000.json").write_text("{}")
    rows = surrogate_gap(tmp_path, "balance", episodes=2, seed=5)
    assert [r["unit"] for r in rows] == [name]
    # rows come by seed, then N as a number: N200 before N1000
    small = "balance__koopman_relift_ppo__seed3__N200"
    agent.save(tmp_path / "policies" / small)
    balance_model.save(tmp_path / "models" / "balance_seed3_N200.npz")
    (tmp_path / "units" / f"{small}.json").write_text(json.dumps(unit))
    order = [r["unit"] for r in surrogate_gap(tmp_path, "balance", episodes=1, seed=5)]
    assert order == [small, name]
    (tmp_path / "units" / f"{small}.json").unlink()
    loaded = RLAgent.load(tmp_path / "policies" / name)
    halt = {"data_margin": 0.0}
    sur = evaluate_agent(loaded, "balance", 2, 5, surrogate_model=balance_model,
                         surrogate_mode="relift", surrogate_kwargs=halt)  # fmt: skip
    real = evaluate_agent(loaded, "balance", 2, 5)
    assert rows[0]["surrogate_return"] == pytest.approx(sur.mean_return)
    assert rows[0]["real_return"] == pytest.approx(real.mean_return)
    assert len(rows[0]["real_terminations"]) == 2 and rows[0]["unit_final_return"] == 5.0
    assert rows[0]["surrogate_env"] == {"data_margin": 0.0}  # evaluated as it was trained
    assert rows[0]["surrogate_terminations"] == sur.terminations
    # the classical reference on the same surrogate (LQR: it balances the plant)
    from koopman_pendulum.rl.units import classical_policy

    ref = evaluate_agent(classical_policy("lqr", None), "balance", 2, 5,
                         surrogate_model=balance_model, surrogate_mode="relift",
                         surrogate_kwargs=halt)  # fmt: skip
    assert rows[0]["reference"] == "lqr"
    assert rows[0]["reference_surrogate_return"] == pytest.approx(ref.mean_return)
    assert rows[0]["reference_surrogate_terminations"] == ref.terminations
    md = gap_markdown(rows)
    assert "| koopman_relift_ppo seed 3 N 1000 |" in md
    assert f"| lqr {ref.mean_return:.1f} |" in md
    ends = sur.terminations
    if len(set(ends)) == 1:  # counted: "outside_data ×2" or "time limit ×2"
        assert f"{ends[0] or 'time limit'} ×2" in md
    assert plot_gap(rows, tmp_path / "gap.png", task="balance").stat().st_size > 0
    with pytest.raises(ValueError, match="not surrogate methods"):
        surrogate_gap(tmp_path, "balance", ["ppo"])
    with pytest.raises(ValueError, match="has no units folder"):
        surrogate_gap(tmp_path / "policies", "balance")


def test_surrogate_gap_script_refuses_a_folder_without_units(tmp_path, capsys):
    from _scripts import load_script

    with pytest.raises(SystemExit) as exc:
        load_script("rl_surrogate_gap").main(["--out", str(tmp_path)])
    assert exc.value.code == 2 and "has no units folder" in capsys.readouterr().err


def test_surrogate_kwargs_reach_the_training_env(balance_model):
    agent = make_agent(
        "ppo", "balance", seed=0, n_steps=32, n_envs=2, surrogate_model=balance_model,
        surrogate_mode="relift", surrogate_kwargs={"data_margin": 0.25},
    )  # fmt: skip
    envs = agent.model.get_env().envs
    assert [e.unwrapped.data_margin for e in envs] == [0.25, 0.25]
    assert all(e.unwrapped.relift for e in envs)
    with pytest.raises(ValueError, match="surrogate_kwargs need a surrogate_model"):
        make_agent("ppo", "balance", surrogate_kwargs={"data_margin": 0.25})
    with pytest.raises(ValueError, match="not relift="):
        make_agent("ppo", "balance", surrogate_model=balance_model, surrogate_kwargs={"relift": 1})


def test_the_surrogate_mode_decides_the_step_whatever_the_models_predictor():
    """A re-lifted model in "lifted" mode steps z+ = A z + B u + u N z (before, the env
    followed the model's predictor and re-lifted it), in "relift" mode it re-lifts."""
    import gymnasium as gym

    from koopman_models import PQEDMD
    from pendulum_env.control_data import collect_upright_rollouts

    model = PQEDMD(family="legendre", p=3, q=1.0, inputs="bilinear", predictor="relifted")
    model.fit(collect_upright_rollouts(60, seed=1))
    start, actions = [0.01, -0.02, 0.05, 0.1], np.array([[0.25], [-0.5], [0.125]])
    for mode, predictor, other in (
        ("lifted", "lifted", "relifted"),
        ("relift", "relifted", "lifted"),
    ):
        env_id, kwargs = env_spec("balance", model, mode)
        env = gym.make(env_id, **kwargs)
        assert env.unwrapped.relift is (mode == "relift")
        observed = [env.reset(options={"state": start})[0]]
        observed += [env.step(a.astype(np.float32))[0] for a in actions]
        expected = model.predict(start, actions, predictor=predictor)
        np.testing.assert_allclose(observed, expected, rtol=0, atol=1e-12)
        not_this = model.predict(start, actions, predictor=other)
        assert np.abs(np.array(observed) - not_this).max() > 1e-9  # the two steps differ here
        env.close()
