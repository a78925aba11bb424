"""The data of each protocol: seeded excited rollouts per split, and their summary."""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_pendulum.reproduce.config import THETA, Protocol

__all__ = ["collect_protocol", "data_summary", "split_seed"]


def split_seed(seed: int, protocol: str, split: str) -> int:
    """A seed per (root seed, protocol, split), independent of everything else."""
    words = [seed & 0xFFFFFFFF, *(ord(c) for c in protocol), 0, *(ord(c) for c in split)]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


def collect_protocol(
    protocol: Protocol, seed: int, measurement: str | None = None
) -> dict[str, list[Any]]:
    """Rollouts of every split of ``protocol``: train, val, test, long (3×), stability (10×)."""
    from pendulum_env.datasets import collect_excitation_rollouts

    splits = {
        "train": (protocol.n_train, protocol.train_samples),
        "val": (protocol.n_val, protocol.val_samples),
        "test": (protocol.n_test, protocol.test_samples),
        "long": (1, protocol.long_factor * protocol.test_samples),
        "stability": (1, protocol.stability_factor * protocol.test_samples),
    }
    return {
        split: collect_excitation_rollouts(
            n,
            samples,
            seed=split_seed(seed, protocol.name, split),
            measurement=measurement,
            amplitude=protocol.amplitude,
            omega=protocol.omega,
            phase=protocol.phase,
        )
        for split, (n, samples) in splits.items()
    }


def data_summary(data: dict[str, list[Any]]) -> dict[str, Any]:
    """Per split: rollouts, samples, rejected draws, largest |x| [m] and |θ − π| [rad]."""
    out: dict[str, Any] = {}
    for split, rolls in data.items():
        states = np.concatenate([r.true_states for r in rolls])
        out[split] = {
            "n_rollouts": len(rolls),
            "samples": int(sum(r.n_samples for r in rolls)),
            "samples_each": [r.n_samples for r in rolls],
            "rejected_draws": int(sum(r.rejected for r in rolls)),
            "max_abs_x": float(np.abs(states[:, 0]).max()),
            "max_abs_theta_from_hanging": float(np.abs(states[:, THETA] - np.pi).max()),
            "excitations": [r.excitation for r in rolls],
        }
    return out
