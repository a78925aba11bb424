"""Minari datasets in (``as_trajectories``, ``fit minari:ID``) and out (``minari_export``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from koopman_models import as_trajectories, load_model  # noqa: E402
from koopman_pendulum.cli import main  # noqa: E402
from pendulum_env.datasets import collect_excitation_rollouts  # noqa: E402
from pendulum_env.minari_export import record_excitation_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATASET = "cartpendulum/excitation-v0"


@pytest.fixture
def datasets_path(tmp_path, monkeypatch):
    """A temporary ``MINARI_DATASETS_PATH`` (never the user's ~/.minari)."""
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def _record(n_rollouts=5, n_samples=150):
    return record_excitation_dataset(DATASET, n_rollouts, n_samples, seed=2)


def test_recorded_dataset_loads_with_minari_and_matches_the_rollouts(datasets_path):
    _record(3, 60)
    dataset = minari.load_dataset(DATASET)
    assert dataset.total_episodes == 3
    assert dataset.spec.env_spec.id == "pendulum_env/CartPendulum-v0"
    assert dataset.storage.metadata["dt"] == 0.01
    expected = collect_excitation_rollouts(3, 60, seed=2)
    for episode, r in zip(dataset.iterate_episodes(), expected, strict=True):
        np.testing.assert_array_equal(episode.observations, r.states)
        np.testing.assert_array_equal(episode.actions, r.inputs.astype(np.float32))
        assert len(episode.rewards) == 60 and not episode.terminations.any()
    env = dataset.recover_environment()
    assert env.unwrapped.task.name == "identification"
    env.close()


def test_as_trajectories_reads_episodes_and_dt_from_metadata(datasets_path):
    dataset = _record(3, 60)
    trajs = as_trajectories(dataset)
    assert [t.n_steps for t in trajs] == [60, 60, 60]
    assert trajs[0].dt == 0.01 and trajs[0].n_states == 4 and trajs[0].n_inputs == 1
    assert as_trajectories(dataset, dt=0.02)[0].dt == 0.02


def test_as_trajectories_needs_dt_when_the_metadata_has_none(datasets_path):
    from minari.data_collector import EpisodeBuffer

    env_id = "pendulum_env/CartPendulum-v0"
    buffers = [
        EpisodeBuffer(
            id=0,
            observations=np.zeros((11, 4)),
            actions=np.zeros((10, 1), dtype=np.float32),
            rewards=[0.0] * 10,
            terminations=[False] * 10,
            truncations=[False] * 9 + [True],
            infos={},
        )
    ]
    import gymnasium as gym

    with pytest.warns(UserWarning):
        dataset = minari.create_dataset_from_buffers(
            "other/nodt-v0", buffers, env=gym.spec(env_id), eval_env=gym.spec(env_id)
        )
    with pytest.raises(ValueError, match="give dt="):
        as_trajectories(dataset)
    assert as_trajectories(dataset, dt=0.05)[0].dt == 0.05


def test_fit_minari_dataset(datasets_path, tmp_path, capsys):
    _record(5, 150)
    out = tmp_path / "fit"
    argv = ["fit", f"minari:{DATASET}", "--out", str(out), "--p", "2", "--q", "1.0"]
    assert main([*argv, "--window", "50"]) == 0
    model = load_model(out / "model.npz")
    assert model.n_states_ == 4 and model.dt_ == 0.01
    report = (out / "report.md").read_text(encoding="utf-8")
    assert f"minari:{DATASET}" in report and "theta" in report  # state names, angle from metadata


def test_fit_unknown_minari_dataset_is_one_line(datasets_path, tmp_path, capsys):
    assert main(["fit", "minari:nobody/nothing-v0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "minari:nobody/nothing-v0" in err
    assert not (tmp_path / "o").exists()


def test_koopman_models_does_not_import_minari():
    code = "import sys, koopman_models, koopman_models.data; print('minari' in sys.modules)"
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert proc.stdout.strip() == "False"
