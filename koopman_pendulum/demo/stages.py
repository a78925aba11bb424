"""The demo's one stage: a sinusoidally excited rollout of the cart-pendulum."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

__all__ = ["collect"]


def collect(seed: int, steps: int) -> tuple[np.ndarray, np.ndarray, float]:
    """One excited rollout from hanging at rest: states (steps+1, 4), inputs (steps,), dt [s]."""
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
