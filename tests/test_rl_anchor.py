"""The RL sanity anchor on MuJoCo InvertedPendulum-v5 (tiny budgets: plumbing, not scores)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")

from _scripts import load_script

from koopman_pendulum.rl import anchor


def test_the_anchor_env_is_the_mujoco_pendulum_with_the_agents_normalization():
    env = anchor.make_anchor_env(n_envs=2, normalize={"norm_obs": True, "norm_reward": False})
    assert env.num_envs == 2 and env.observation_space.shape == (4,)
    assert type(env).__name__ == "VecNormalize"
    env.close()
    with pytest.raises(ValueError, match="surrogate"):
        anchor.make_anchor_env(surrogate_model=object())
    # the factory keywords it ignores are accepted, a misspelt one is not
    anchor.make_anchor_env(features="trig", surrogate_mode="relift").close()
    with pytest.raises(TypeError, match="featurs"):
        anchor.make_anchor_env(featurs="trig")


def test_steps_to_threshold_stops_at_the_first_checkpoint_that_reaches_it():
    res = anchor.steps_to_threshold("ppo", 0, max_steps=4096, eval_freq=512, threshold=0.0)
    assert res["steps_to_threshold"] == res["curve"][0]["steps"] <= 1024
    assert res["train_steps"] < 4096  # stopped early
    assert res["hyperparams"]["normalize"] == {"norm_obs": True, "norm_reward": False}


def test_an_unreached_threshold_is_none_with_the_final_policy_evaluated():
    res = anchor.steps_to_threshold(
        "ppo", 1, max_steps=1024, eval_freq=10_000, eval_episodes=2, threshold=1e9, n_envs=2
    )
    assert res["steps_to_threshold"] is None
    assert [c["steps"] for c in res["curve"]] == [res["train_steps"]] and res["train_steps"] >= 1024
    assert res["hyperparams"]["n_envs"] == 2  # overrides reach the factory


def test_the_script_resumes_per_seed(tmp_path, capsys):
    script = load_script("bench_rl_anchor")
    out = tmp_path / "anchor.json"
    argv = [
        "--algos",
        "ppo",
        "--seeds",
        "0",
        "--max-steps",
        "512",
        "--eval-freq",
        "512",
        "--eval-episodes",
        "1",
        "--out",
        str(out),
    ]
    assert script.main(argv) == 0
    first = json.loads(out.read_text())
    assert list(first["runs"]["ppo"]) == ["0"]
    assert script.main(argv) == 0
    assert "[cached] ppo seed 0" in capsys.readouterr().out
    assert json.loads(out.read_text()) == first
    table = script.table(first["runs"], ["ppo"], [0, 1])
    assert "| ppo | " in table and "0/2" in table
