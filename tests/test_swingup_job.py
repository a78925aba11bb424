"""The swingup job writes its files; its options parse; the encoder env has the task's spaces."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from koopman_pendulum.cli import build_parser, main
from koopman_pendulum.swingup.config import QUICK, config_for
from koopman_pendulum.swingup.options import env_kwargs

FILES = ("results.json", "summary.md", "episode.png", "learning_curve.png", "recovery.png",
         "episode.gif", "model.npz")  # fmt: skip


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
    rec = res["recovery"]  # the quick sweep: three starts of 8 s
    assert rec["n_starts"] == len(QUICK.recovery_thetas) == len(rec["starts"])
    assert [r["theta0"] for r in rec["starts"]] == pytest.approx(list(QUICK.recovery_thetas))
    assert rec["n_success"] == sum(r["success"] for r in rec["starts"])
    for r in rec["starts"]:
        assert (r["time_to_catch"] is None) == (not r["success"])
        assert r["steps"] <= 800 and 0 <= r["max_abs_x"]
    assert f"from **{rec['n_success']} of 3** start angles" in (out / "summary.md").read_text()
    assert res["final_fit"]["data_steps"] > res["history"][-1]["data_steps"]
    from PIL import Image

    with Image.open(out / "episode.gif") as gif:
        assert gif.n_frames > 1
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporary file
    from agents.controller_files import load_controller

    loaded = load_controller(out / "controller.npz")  # the learned controller, reloaded
    obs = np.array([[0.0, 0.0, np.pi, 0.0], [0.1, -0.2, 0.3, 1.0]])
    actions = [loaded.predict(o[None], None, np.array([True]))[0] for o in obs]
    assert np.all(np.isfinite(actions))


def test_options_parse() -> None:
    args = build_parser().parse_args(
        ["swingup", "--quick", "--encoder", "--env-kwargs", "pole_length=0.25,cart_friction=9"]
    )
    assert args.encoder and config_for(args) == QUICK
    assert args.env_kwargs == {"pole_length": 0.25, "cart_friction": 9.0}  # parsed by the type
    with pytest.raises(ValueError, match="KEY=VALUE"):
        env_kwargs("pole_length")


def test_encoder_env_has_the_swingup_spaces() -> None:
    from agents.swingup_learning import check_swingup_env
    from koopman_pendulum.swingup.stages import make_env

    env = make_env(encoder=True)
    check_swingup_env(env)
    assert env.observation_space.shape == (4,)


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--max-steps", "-1"], "argument --max-steps: must be a positive integer"),
        (["--env-kwargs", "foo"], "argument --env-kwargs: item 'foo' is not KEY=VALUE"),
        (["--env-kwargs", "pole_length=abc"], "'abc' is not a number"),
        (["--env-kwargs", "polelength=0.2"], "unknown keyword 'polelength'"),
    ],
)
def test_bad_options_are_one_line_and_exit_code_2(option, message, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "koopman_pendulum.cli", "swingup", "--out", str(out), *option]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists()  # nothing written
