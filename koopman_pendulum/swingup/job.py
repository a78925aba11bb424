"""Learn a swing-up from data only and report it (``koopman-pendulum swingup``).

Steps (:func:`agents.learn_swingup`): excitation with the paper's sinusoids on the swing-up env,
then fit (sweep) → one constrained Koopman MPC episode → refit, until an episode swings up and
holds the rod within 0.2 rad for 5 s inside the track, or the budget of real steps is spent.
``--encoder`` learns through ``KalmanVelocityEstimator(EncoderNoise(env))``; ``--env-kwargs``
changes the rig (e.g. a shorter, lighter pole and more friction).

Outputs in ``--out``: ``results.json`` (success, real_steps, history), ``summary.md``,
``episode.png`` (x, θ, u of the final episode with the constraint lines), ``learning_curve.png``
(largest swing and return against real steps), ``recovery.png`` (the final controller from rest
at each start angle: time to catch and largest |x| against θ0; per angle in results.json and
summary.md), ``episode.gif`` (the final episode, rendered from its recorded true states by a twin
env), ``model.npz`` (the final model) and ``controller.npz`` (its controller,
:func:`agents.load_controller`), both written as soon as learning ends. Heavy imports stay in
:func:`run` so that the CLI's ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import time

from koopman_pendulum.swingup.config import config_for
from koopman_pendulum.swingup.options import add_arguments

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    """Run the swingup job with ``args`` of :func:`add_arguments`; returns the exit code."""
    from koopman_pendulum.swingup import figures, stages
    from koopman_pendulum.swingup.report import write_outputs

    t0 = time.perf_counter()
    cfg = config_for(args)
    from pendulum_env.env import CartPendulumEnv

    rig = dict(args.env_kwargs)  # parsed by the option's type
    keywords = [  # the rig keywords of gym.make, from the env's own signature
        k
        for k, prm in inspect.signature(CartPendulumEnv).parameters.items()
        if prm.kind is prm.KEYWORD_ONLY and k != "render_mode"
    ]
    unknown = sorted(set(rig) - set(keywords))
    if unknown:
        print(
            f"koopman-pendulum swingup: error: argument --env-kwargs: unknown keyword "
            f"{unknown[0]!r}; choose among {', '.join(keywords)}",
            file=sys.stderr,
        )
        return 2
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    result = stages.learn(cfg, seed=args.seed, encoder=args.encoder, env_kwargs=rig, log=print)
    if result.controller is not None:
        # Real interaction time is in these two files: write them before the recovery sweep, so
        # that a run stopped during the sweep keeps them.
        from agents.controller_files import save_controller

        result.model.save(out / "model.npz")
        save_controller(result.controller, out / "controller.npz")
    settings = {
        "seed": args.seed, "quick": cfg.quick, "encoder": bool(args.encoder), "env_kwargs": rig,
        **cfg.learn_options(),
    }  # fmt: skip
    rec = None
    if result.controller is not None:
        rec = stages.recovery(
            cfg, result.controller, dt=result.dt, seed=args.seed, encoder=args.encoder,
            env_kwargs=rig,
        )  # fmt: skip
        figures.plot_recovery(rec, result.track_limit, out / "recovery.png")
        print(f"recovery from rest: {rec.n_success} of {rec.thetas.size} start angles")
    write_outputs(out, result, settings, rec)
    ep = result.final_episode
    if ep is not None:
        margin = result.controller.margin
        figures.plot_episode(ep, result.dt, result.track_limit, margin, 0.2, out / "episode.png")
        frames = stages.replay_frames(ep.true_states, stride=cfg.gif_stride, env_kwargs=rig)
        figures.write_gif(frames, 1.0 / (result.dt * cfg.gif_stride), out / "episode.gif")
    figures.plot_learning_curve(result.history, out / "learning_curve.png")
    verdict = "success" if result.success else "no success"
    print(
        f"swingup: {verdict} after {result.real_steps} real steps "
        f"({time.perf_counter() - t0:.0f} s); outputs in {out}"
    )
    return 0
