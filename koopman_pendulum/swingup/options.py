"""Options of ``koopman-pendulum swingup`` (standard library only, for a fast ``--help``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from koopman_pendulum.arguments import add_force, nonnegative_int, positive_int

__all__ = ["EnvKwargsError", "add_arguments", "env_kwargs"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``swingup`` subcommand."""
    parser.add_argument("--out", type=Path, default=Path("results/swingup"), help="output folder")
    add_force(parser)
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of excitation and resets"
    )
    parser.add_argument("--quick", action="store_true", help="small budget (about a minute)")
    parser.add_argument(
        "--encoder", action="store_true",
        help="learn through KalmanVelocityEstimator(EncoderNoise(env))",
    )  # fmt: skip
    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="budget of env steps (default 8000, quick 1800)",
    )
    parser.add_argument(
        "--env-kwargs", type=env_kwargs, default={}, metavar="K=V,...",
        help="rig keywords of gym.make, e.g. pole_length=0.25,pole_mass=0.06,cart_friction=9",
    )  # fmt: skip


class EnvKwargsError(argparse.ArgumentTypeError, ValueError):
    """A malformed ``--env-kwargs`` item (argparse reports its message; a ValueError in code)."""


def env_kwargs(text: str) -> dict[str, float]:
    """``"a=1,b=2"`` as ``{"a": 1.0, "b": 2.0}`` (the ``--env-kwargs`` option, checked when the
    options are parsed: a malformed item is an argparse error, one line and exit code 2)."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise EnvKwargsError(f"item {item!r} is not KEY=VALUE")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise EnvKwargsError(f"item {item!r}: {value!r} is not a number") from None
    return out
