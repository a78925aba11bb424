"""Benchmark: CartPendulum-v0 against gymnasium's CartPole-v1, single and vectorized.

Single env: steps/s through ``gym.make`` (same wrapper stack for both), random actions, resets
included. Vector env: env-steps/s of CartPendulumVectorEnv against CartPoleVectorEnv at
``--num-envs`` envs, actions sampled once beforehand so both time only ``step``. Prints both ratios
(targets: single >= 0.5, vector >= 1.0; the vector env steps RK4, four derivative evaluations a
step, where CartPoleVectorEnv steps Euler: docs/benchmarks.md, "Vector env"). The vector ratio is
printed for the kernel the env picks (numba's when installed) and for its numpy kernel.

    python scripts/bench_env.py --seconds 3 --num-envs 1024
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym

import pendulum_env  # noqa: F401  (registers the ids)


def single_rate(env_id: str, seconds: float, seed: int = 0, presampled: bool = False) -> float:
    """Steps per second of ``gym.make(env_id)`` under random actions, resets included.

    With ``presampled``, 1000 actions are drawn beforehand and cycled, so that the time of
    ``action_space.sample()`` is left out.
    """
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    sample = env.action_space.sample
    step, reset = env.step, env.reset
    drawn = [sample() for _ in range(1000)]
    n = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for k in range(1000):
            _, _, terminated, truncated, _ = step(drawn[k] if presampled else sample())
            if terminated or truncated:
                reset()
        n += 1000
        if time.perf_counter() >= deadline:
            break
    rate = n / (time.perf_counter() - t0)
    env.close()
    return rate


def vector_rate(env_id: str, num_envs: int, seconds: float, seed: int = 0, **kwargs) -> float:
    """Env-steps per second of the id's vector_entry_point env under pre-drawn random actions.

    ``kwargs`` go to the env (e.g. ``kernel="numpy"`` for CartPendulumVectorEnv).
    """
    envs = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    envs.action_space.seed(seed)
    envs.reset(seed=seed)
    actions = [envs.action_space.sample() for _ in range(64)]
    step = envs.step
    n = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for a in actions:
            step(a)
        n += len(actions)
        if time.perf_counter() >= deadline:
            break
    rate = n * num_envs / (time.perf_counter() - t0)
    envs.close()
    return rate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each measurement")
    parser.add_argument("--num-envs", type=int, default=1024, help="envs in the vector benchmark")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many measurements")
    args = parser.parse_args(argv)

    def best(fn, *a, **kw):  # the best of several runs is the least disturbed by other load
        return max(fn(*a, **kw) for _ in range(args.repeats))

    ours = best(single_rate, "pendulum_env/CartPendulum-v0", args.seconds)
    cartpole = best(single_rate, "CartPole-v1", args.seconds)
    print(f"single  CartPendulum-v0 {ours:12,.0f} steps/s   CartPole-v1 {cartpole:12,.0f} steps/s")
    print(f"single  ratio {ours / cartpole:.2f}  (target >= 0.5)")
    ours_p = best(single_rate, "pendulum_env/CartPendulum-v0", args.seconds, 0, True)
    cartpole_p = best(single_rate, "CartPole-v1", args.seconds, 0, True)
    print(
        f"single, actions drawn beforehand: {ours_p:12,.0f} vs {cartpole_p:12,.0f} steps/s, "
        f"ratio {ours_p / cartpole_p:.2f}"
    )
    ours_id = "pendulum_env/CartPendulum-v0"
    vcart = best(vector_rate, "CartPole-v1", args.num_envs, args.seconds)
    for kernel in ("auto", "numpy"):
        if kernel == "auto":
            envs = gym.make_vec(ours_id, num_envs=2, vectorization_mode="vector_entry_point")
            kernel_used = envs.unwrapped.kernel  # numba when installed (the "fast" extra)
            envs.close()
        elif kernel_used == "numpy":
            break
        else:
            kernel_used = kernel
        vours = best(vector_rate, ours_id, args.num_envs, args.seconds, kernel=kernel)
        print(
            f"vector  CartPendulumVectorEnv ({kernel_used} kernel) {vours:14,.0f} env-steps/s   "
            f"CartPoleVectorEnv {vcart:14,.0f} env-steps/s  ({args.num_envs} envs)"
        )
        verdict = "met" if vours >= vcart else "not met"
        print(
            f"vector  ratio ({kernel_used} kernel) {vours / vcart:.2f}  (target >= 1.0: {verdict})"
        )


if __name__ == "__main__":
    main()
