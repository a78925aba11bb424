"""The swingup job writes its files; its options parse; the encoder env has the task's spaces."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.swingup.config import QUICK, config_for, env_kwargs

FILES = ("results.json", "summary.md", "episode.png", "learning_curve.png", "episode.gif",
         "model.npz")  # fmt: skip


@pytest.mark.slow
def test_job_writes_its_files(tmp_path: Path) -> None:
    out = tmp_path / "swing"
    assert main(["swingup", "--quick", "--max-steps", "650", "--seed", "1", "--out", str(out)]) == 0
    for name in FILES:
        assert (out / name).stat().st_size > 0, name
    res = json.loads((out / "results.json").read_text())
    assert set(res) >= {"success", "real_steps", "history", "median_control_step_cpu_time"}
    assert res["real_steps"] <= 650 and res["history"]
    assert {"data_steps", "val_error", "episode_return", "max_abs_theta", "success"} <= set(
        res["history"][0]
    )
    from PIL import Image

    with Image.open(out / "episode.gif") as gif:
        assert gif.n_frames > 1
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporary file


def test_options_parse() -> None:
    args = build_parser().parse_args(
        ["swingup", "--quick", "--encoder", "--env-kwargs", "pole_length=0.25,cart_friction=9"]
    )
    assert args.encoder and config_for(args) == QUICK
    assert env_kwargs(args.env_kwargs) == {"pole_length": 0.25, "cart_friction": 9.0}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        env_kwargs("pole_length")


def test_encoder_env_has_the_swingup_spaces() -> None:
    from agents.swingup_learning import check_swingup_env
    from koopman_pendulum.swingup.stages import make_env

    env = make_env(encoder=True)
    check_swingup_env(env)
    assert env.observation_space.shape == (4,)
