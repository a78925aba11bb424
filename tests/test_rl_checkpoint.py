"""Training checkpoints (agents.rl.checkpoint) and the rl job's resumption of an interrupted unit:
the restored agent acts and counts as the saved one, its replay buffer and normalization come
back, incomplete or foreign checkpoints are never used, and a unit interrupted mid-training goes
on from its last checkpoint to the same curve grid and budget."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from agents.rl.agent import make_agent
from agents.rl.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    load_state,
    remove_checkpoints,
    save_checkpoint,
)
from koopman_pendulum.cli import main

STATES = np.random.default_rng(0).normal(scale=0.1, size=(7, 4))


def small_sac(seed: int):
    return make_agent("sac", "balance", seed=seed, learning_starts=40, buffer_size=5000)


@pytest.mark.slow
def test_sac_round_trip_restores_policy_counters_and_replay_buffer(tmp_path):
    agent = small_sac(0)
    agent.learn(100)
    folder = save_checkpoint(agent, tmp_path, {"note": "x"})
    steps = agent.num_timesteps  # 104: SAC collects 8 steps at a time (train_freq)
    assert folder.name == f"step_{steps}" and load_state(folder) == {"note": "x"}
    other = small_sac(3)  # other seed: other weights until restored
    assert not np.allclose(
        other.predict(STATES, deterministic=True)[0], agent.predict(STATES, deterministic=True)[0]
    )
    assert load_checkpoint(other, folder) == {"note": "x"}
    assert other.num_timesteps == steps
    assert other.model.replay_buffer.size() == agent.model.replay_buffer.size() == steps
    np.testing.assert_array_equal(
        other.model.replay_buffer.observations, agent.model.replay_buffer.observations
    )
    np.testing.assert_allclose(
        other.predict(STATES, deterministic=True)[0], agent.predict(STATES, deterministic=True)[0]
    )
    assert float(other.model.log_ent_coef.detach().exp()) == pytest.approx(
        float(agent.model.log_ent_coef.detach().exp())
    )
    other.learn(16)  # trains on from there (the envs start from a reset)
    assert other.num_timesteps == steps + 16


def test_ppo_round_trip_restores_the_observation_statistics(tmp_path):
    agent = make_agent("ppo", "balance", seed=0, n_steps=64, batch_size=64, n_envs=1)
    agent.learn(128)
    stats = agent.normalization()
    assert stats is not None
    folder = save_checkpoint(agent, tmp_path, {})
    other = make_agent("ppo", "balance", seed=1, n_steps=64, batch_size=64, n_envs=1)
    load_checkpoint(other, folder)
    restored = other.normalization()
    np.testing.assert_allclose(restored["mean"], stats["mean"])
    np.testing.assert_allclose(restored["var"], stats["var"])
    np.testing.assert_allclose(
        other.predict(STATES, deterministic=True)[0], agent.predict(STATES, deterministic=True)[0]
    )


def test_only_the_newest_complete_checkpoint_is_kept_and_found(tmp_path):
    agent = small_sac(0)
    agent.learn(50)
    first = save_checkpoint(agent, tmp_path, {"at": 50})
    agent.learn(30)
    second = save_checkpoint(agent, tmp_path, {"at": agent.num_timesteps})
    assert not first.exists() and latest_checkpoint(tmp_path) == second
    (tmp_path / "step_999").mkdir()  # an interrupted save: no state.json
    (tmp_path / "step_999" / "model.zip").write_bytes(b"partial")
    assert latest_checkpoint(tmp_path) == second
    remove_checkpoints(tmp_path)
    assert latest_checkpoint(tmp_path) is None


def test_damaged_or_foreign_checkpoints_are_refused(tmp_path):
    agent = small_sac(0)
    agent.learn(50)
    folder = save_checkpoint(agent, tmp_path / "a", {})
    ppo = make_agent("ppo", "balance", seed=0, n_steps=64, batch_size=64, n_envs=1)
    with pytest.raises(ValueError, match="SAC model, not PPO"):
        load_checkpoint(ppo, folder)
    (folder / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot be loaded"):
        load_checkpoint(small_sac(1), folder)
    with pytest.raises(ValueError, match="not a complete checkpoint"):
        load_checkpoint(small_sac(1), tmp_path / "nothing")
    assert zipfile.is_zipfile(folder / "model.zip") is False


class Interrupt(Exception):
    pass


@pytest.mark.slow
def test_an_interrupted_unit_resumes_from_its_last_checkpoint(tmp_path, monkeypatch, capsys):
    """Kill the run after the second mid-training checkpoint; the rerun goes on from it: the
    curve has one record per checkpoint of the uninterrupted grid, the unit says where it was
    resumed, and the checkpoints are gone once the unit is stored."""
    import agents.rl.evaluation as ev

    out = tmp_path / "out"
    argv = ["rl", "--quick", "--task", "balance", "--method", "sac", "--eval-points", "4"]
    argv += ["--steps-scale", "0.4", "--no-progress", "--out", str(out)]  # 400 SAC steps
    calls = {"n": 0}
    original = ev.RealEnvEvalCallback._on_step

    def dying(self):
        keep_going = original(self)
        if self.on_checkpoint is not None and len(self.records) == 3:  # 0, 100, 200
            calls["n"] += 1
            raise Interrupt
        return keep_going

    monkeypatch.setattr(ev.RealEnvEvalCallback, "_on_step", dying)
    with pytest.raises(Interrupt):
        main(argv)
    ckpt = out / "checkpoints" / "balance__sac__seed0"
    folder = latest_checkpoint(ckpt)
    assert folder is not None and folder.name == "step_200"
    assert not (out / "units" / "balance__sac__seed0.json").exists()
    monkeypatch.setattr(ev.RealEnvEvalCallback, "_on_step", original)
    assert main(argv) == 0
    assert "[resume] from step 200" in capsys.readouterr().out
    unit = json.loads((out / "units" / "balance__sac__seed0.json").read_text())
    assert [r["train_steps"] for r in unit["curve"]] == [0, 100, 200, 300, 400]
    assert unit["resumed_at"] == [200] and unit["train_steps"] == 400
    assert not ckpt.exists()
    walls = [r["wall_time"] for r in unit["curve"]]
    assert walls == sorted(walls)  # the clock goes on across the interruption


@pytest.mark.slow
def test_a_checkpoint_of_another_budget_is_discarded(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["rl", "--quick", "--task", "balance", "--method", "sac", "--eval-points", "2"]
    argv += ["--steps-scale", "0.3", "--no-progress", "--out", str(out)]
    stale = small_sac(0)
    stale.learn(60)
    save_checkpoint(stale, out / "checkpoints" / "balance__sac__seed0", {"signature": {"x": 1}})
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "[resume]" not in text
    unit = json.loads((out / "units" / "balance__sac__seed0.json").read_text())
    assert "resumed_at" not in unit and unit["curve"][0]["train_steps"] == 0


@pytest.mark.slow
def test_a_unit_on_a_worker_resumes_in_the_next_job_run(tmp_path, monkeypatch):
    """On a cluster the job's scratch folder goes with the job run; the checkpoints do not: a
    unit stopped with one job run goes on in the next (a new job id) from its checkpoint."""
    import argparse

    import agents.rl.evaluation as ev
    from koopman_pendulum.rl.config import budget_for
    from koopman_pendulum.rl.distributed import rl_unit_specs, run_rl_unit, worker_checkpoints
    from koopman_pendulum.rl.options import add_arguments

    monkeypatch.setenv("KOOPMAN_PENDULUM_SCRATCH", str(tmp_path / "scratch"))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    out = tmp_path / "out"
    argv = ["--quick", "--eval-points", "4", "--steps-scale", "0.4", "--out", str(out)]
    args = parser.parse_args(argv)
    (spec,) = rl_unit_specs(args, budget_for(args), ["balance"], ["sac"])
    other = parser.parse_args([*argv[:-1], str(tmp_path / "other")])
    assert (
        rl_unit_specs(other, budget_for(other), ["balance"], ["sac"])[0]["checkpoints"]
        != (spec["checkpoints"])
    )  # another output folder, other checkpoints
    original = ev.RealEnvEvalCallback._on_step

    def dying(self):
        keep_going = original(self)
        if self.on_checkpoint is not None and len(self.records) == 3:
            raise Interrupt
        return keep_going

    monkeypatch.setattr(ev.RealEnvEvalCallback, "_on_step", dying)
    with pytest.raises(Interrupt):
        run_rl_unit({**spec, "job": "first"})
    root = worker_checkpoints(spec["checkpoints"]) / "balance__sac__seed0"
    assert latest_checkpoint(root).name == "step_200"
    monkeypatch.setattr(ev.RealEnvEvalCallback, "_on_step", original)
    unit = run_rl_unit({**spec, "job": "second"})
    assert unit["resumed_at"] == [200] and unit["train_steps"] == 400
    assert [r["train_steps"] for r in unit["curve"]] == [0, 100, 200, 300, 400]
    assert not root.exists()  # removed once the unit is done
