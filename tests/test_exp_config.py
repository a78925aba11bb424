"""One configuration style: frozen FULL / QUICK per job; shared constants agree with their homes."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from koopman_pendulum import constants
from koopman_pendulum.demo import config as demo
from koopman_pendulum.lqr import config as lqr
from koopman_pendulum.reproduce import config as reproduce
from koopman_pendulum.rl import config as rl


def test_families_and_excitation_ranges_equal_their_library_definitions():
    from koopman_models.polynomials import FAMILIES
    from pendulum_env import datasets

    assert constants.FAMILIES == FAMILIES
    assert constants.PAPER_AMPLITUDE == datasets.PAPER_AMPLITUDE
    assert constants.PAPER_OMEGA == datasets.PAPER_OMEGA
    assert constants.PAPER_PHASE == datasets.PAPER_PHASE
    assert reproduce.PAPER.omega == constants.PAPER_OMEGA


@pytest.mark.parametrize(
    "config", [reproduce.FULL, reproduce.QUICK, lqr.FULL, lqr.QUICK, rl.FULL, rl.QUICK, demo.FULL]
)
def test_configurations_are_frozen_dataclasses(config):
    assert dataclasses.is_dataclass(config)
    field = dataclasses.fields(config)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, field, None)


def test_quick_is_smaller_than_full():
    assert reproduce.QUICK.quick and not reproduce.FULL.quick
    assert len(reproduce.QUICK.trig.families) < len(reproduce.FULL.trig.families)
    assert lqr.QUICK.n_rollouts < lqr.FULL.n_rollouts and lqr.QUICK.quick
    assert rl.QUICK.seeds == (0,) and rl.FULL.seeds == (0, 1, 2, 3, 4)


def _rl_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    rl.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_rl_budget_overrides_leave_the_presets_untouched():
    b = rl.budget_for(_rl_args("--quick", "--seeds", "3", "4", "--steps-scale", "0.5"))
    assert b.seeds == (3, 4) and b.timesteps["balance"]["ppo"] == 1024
    assert rl.QUICK.seeds == (0,) and rl.QUICK.timesteps["balance"]["ppo"] == 2048
    assert rl.budget_for(_rl_args()) == rl.FULL
    with pytest.raises(SystemExit):  # refused when the options are parsed
        _rl_args("--steps-scale", "0")


def test_lqr_config_follows_quick():
    parser = argparse.ArgumentParser()
    lqr.add_arguments(parser)
    assert lqr.config_for(parser.parse_args(["--quick"])) is lqr.QUICK
    assert lqr.config_for(parser.parse_args([])) is lqr.FULL
    assert lqr.QUICK.sweep_grid() == {
        "families": ["legendre", "chebyshev_t"],
        "p": [2, 3],
        "q": [1.0, 1.3],
    }
