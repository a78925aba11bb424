"""Collect sinusoidally excited rollouts of the cart-pendulum, print a summary and plot them.

Run as ``koopman-pendulum demo`` or ``python -m scripts.demo``. Heavy imports stay inside
:func:`run` so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/demo"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first rollout")
    parser.add_argument("--rollouts", type=int, default=3, help="number of rollouts")
    parser.add_argument("--steps", type=int, default=245, help="samples per rollout (dt = 0.01 s)")


def collect(seed: int, steps: int):
    """One excited rollout from hanging at rest: states (steps+1, 4), inputs (steps,), dt."""
    import gymnasium as gym
    import numpy as np

    import pendulum_env  # noqa: F401  (registers the ids)
    from pendulum_env.wrappers import SinusoidalExcitation

    env = SinusoidalExcitation(gym.make("pendulum_env/CartPendulum-v0", max_episode_steps=steps))
    _, info = env.reset(seed=seed)
    states, inputs = [info["state"]], []
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        states.append(info["state"])
        inputs.append(info["excitation_input"])
        if terminated or truncated:
            break
    dt = env.unwrapped.dt
    env.close()
    return np.asarray(states), np.asarray(inputs), dt


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    args.out.mkdir(parents=True, exist_ok=True)
    labels = ["x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]", "u [-]"]
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), sharex=True)
    print(f"{'rollout':>7} {'samples':>7} {'max|x| m':>9} {'θ range rad':>16} {'max|u|':>7}")
    for i in range(args.rollouts):
        states, inputs, dt = collect(args.seed + i, args.steps)
        t = dt * np.arange(len(states))
        for j in range(4):
            axes[j].plot(t, states[:, j], lw=1)
        axes[4].step(t[:-1], inputs, where="post", lw=1)
        lo, hi = states[:, 2].min(), states[:, 2].max()
        print(
            f"{i:>7} {len(inputs):>7} {np.abs(states[:, 0]).max():>9.3f} "
            f"{lo:>7.3f}..{hi:<7.3f} {np.abs(inputs).max():>7.3f}"
        )
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Sinusoidally excited rollouts from hanging at rest")
    fig.tight_layout()
    path = args.out / "excited_rollouts.png"
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    raise SystemExit(run(parser.parse_args()))
