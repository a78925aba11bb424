"""One configuration style: frozen FULL / QUICK per job; the options build every job's parser."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from koopman_models.bases.polynomials import FAMILIES
from koopman_pendulum.demo import config as demo
from koopman_pendulum.fit import config as fit
from koopman_pendulum.lqr import config as lqr
from koopman_pendulum.lqr import options as lqr_options
from koopman_pendulum.reproduce import config as reproduce
from koopman_pendulum.rl import config as rl
from koopman_pendulum.rl import options as rl_options
from koopman_pendulum.swingup import config as swingup

#: Every family list a job sweeps (written out by hand in the configurations).
SWEPT_FAMILIES = {
    "reproduce.FULL.trig": reproduce.FULL.trig.families,
    "reproduce.FULL.encoder": reproduce.FULL.encoder.families,
    "reproduce.QUICK.trig": reproduce.QUICK.trig.families,
    "reproduce.QUICK.encoder": reproduce.QUICK.encoder.families,
    "reproduce.QUICK.resonant": reproduce.QUICK.resonant.families,
    "lqr.FULL": lqr.FULL.families,
    "lqr.QUICK": lqr.QUICK.families,
    "fit.DEFAULT": fit.DEFAULT.families,
}


@pytest.mark.parametrize("name", sorted(SWEPT_FAMILIES))
def test_swept_families_are_known_polynomial_families(name):
    families = SWEPT_FAMILIES[name]
    assert families and len(set(families)) == len(families), families
    assert set(families) <= set(FAMILIES), sorted(set(families) - set(FAMILIES))


@pytest.mark.parametrize(
    "config",
    [
        reproduce.FULL,
        reproduce.QUICK,
        lqr.FULL,
        lqr.QUICK,
        rl.FULL,
        rl.QUICK,
        demo.FULL,
        fit.DEFAULT,
        swingup.FULL,
        swingup.QUICK,
    ],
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
    rl_options.add_arguments(parser)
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
    lqr_options.add_arguments(parser)
    assert lqr.config_for(parser.parse_args(["--quick"])) is lqr.QUICK
    assert lqr.config_for(parser.parse_args([])) is lqr.FULL
    assert lqr.QUICK.sweep_grid() == {
        "families": ["legendre", "chebyshev_t"],
        "p": [2, 3],
        "q": [1.0, 1.3],
    }
