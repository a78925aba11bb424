"""Section 4 of the paper on the simulated rig: encoders + Kalman filters, same excitations."""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_pendulum.reproduce.config import (
    JACOBI_PARAMS,
    NO_SELECTION,
    PAPER,
    THETA,
)
from koopman_pendulum.reproduce.context import Context, timed
from koopman_pendulum.reproduce.data import collect_protocol
from koopman_pendulum.reproduce.figures import predict_all, save_model
from koopman_pendulum.reproduce.formatting import fit_options
from koopman_pendulum.reproduce.selection import fit_and_score, flatten_scores
from koopman_pendulum.reproduce.stages import add_model_rows, trig_sweep, write_sweep_csv

__all__ = ["rms", "run_encoder"]


def run_encoder(ctx: Context, sim: dict[str, list[Any]]) -> dict[str, Any]:
    """Section 4 on the simulated rig: encoders + Kalman filters, same excitations as ``sim``."""
    from koopman_pendulum.reproduce import paper_figures as pf
    from koopman_pendulum.reproduce import paper_reference as ref
    from pendulum_env.datasets import as_tuples

    g = ctx.grids
    with timed(ctx, "encoder.data"):
        data = collect_protocol(PAPER, ctx.seed, measurement="encoder")
    # Same seeds, same excitations: the true states must be the simulated ones.
    same = all(
        (a.true_states == b.true_states).all()
        for split in sim
        for a, b in zip(sim[split], data[split], strict=True)
    )
    train, val = as_tuples(data["train"]), as_tuples(data["val"])
    evalsets = {
        "test": as_tuples(data["test"]),
        "test_true": as_tuples(data["test"], true=True),
        "long": as_tuples(data["long"]),
        "long_true": as_tuples(data["long"], true=True),
        "stability_true": as_tuples(data["stability"], true=True),
    }
    with timed(ctx, "encoder.edmd"):
        cfg = {"family": "jacobi", "p": 1, "family_params": JACOBI_PARAMS, "full_tensor": True}
        edmd = flatten_scores(fit_and_score(cfg, train, evalsets))
        edmd.update(family="jacobi", p=1, q=None, config=cfg, status="fixed")
    if not edmd.get("error"):
        add_model_rows(
            ctx, "paper_encoder", "edmd", "EDMD Jacobi(5,3) p=1", NO_SELECTION, edmd, ("test",)
        )
    with timed(ctx, "encoder.trig"):
        oc = trig_sweep(ctx, "trig", train, val, evalsets, g.encoder)
    write_sweep_csv(ctx, "paper_encoder", oc)
    for sel, r in oc.selections():
        if r is None:
            continue
        add_model_rows(
            ctx,
            "paper_encoder",
            "encoder",
            "trig p-q-EDMD on Kalman estimates",
            sel,
            r,
            ("test", "test_true"),
            ref.EXPERIMENT["selected"],
            note=fit_options(r),
        )
        add_model_rows(
            ctx,
            "paper_encoder",
            "long_term",
            "trig p-q-EDMD on Kalman estimates",
            sel,
            r,
            ("long", "long_true", "stability_true"),
            ref.LONG_TERM["experiment"],
            paper_eval="long",
            note=fit_options(r),
        )
    # Figures 7 and 8 and the long-term figure of the measured data.
    dt = data["train"][0].dt
    # The test rollout that swings most, as the paper's Figure 7 shows a lively one.
    r0 = max(data["test"], key=lambda r: float(np.ptp(r.true_states[:, THETA])))
    ctx.figures.append(
        pf.plot_kalman(
            r0.true_states, r0.measurements, r0.states, dt, ctx.out / "fig7_kalman.png"
        ).name
    )
    models: dict[str, Any] = {}
    if not edmd.get("error"):
        models["EDMD p=1"] = save_model(ctx, "paper_encoder_edmd_p1", cfg, train)
    if oc.honest is not None:
        models["trig p-q-EDMD"] = save_model(
            ctx, "paper_encoder_trig_pq_edmd", oc.honest["config"], train
        )
    test = evalsets["test"]
    ctx.figures.append(
        pf.plot_predictions(
            [t[0] for t in test],
            {k: predict_all(m, test) for k, m in models.items()},
            dt,
            ctx.out / "fig8_encoder_test_predictions.png",
            title="Simulated rig (encoders + Kalman): filtered test rollouts (solid) vs models",
            truth_label="Kalman estimate",
        ).name
    )
    long = evalsets["long"]
    if "trig p-q-EDMD" in models:
        ctx.figures.append(
            pf.plot_predictions(
                [t[0] for t in long],
                {"trig p-q-EDMD": predict_all(models["trig p-q-EDMD"], long)},
                dt,
                ctx.out / "fig9_long_term_encoder.png",
                title="Simulated rig: 3× longer rollout, Kalman estimate (solid) vs model",
                truth_label="Kalman estimate",
            ).name
        )
    kal_err = {
        "v_rms": rms([r.states[:, 1] - r.true_states[:, 1] for r in data["test"]]),
        "omega_rms": rms([r.states[:, 3] - r.true_states[:, 3] for r in data["test"]]),
        "x_rms": rms([r.states[:, 0] - r.true_states[:, 0] for r in data["test"]]),
        "theta_rms": rms([r.states[:, 2] - r.true_states[:, 2] for r in data["test"]]),
    }
    return {
        "sweep": oc,
        "edmd": edmd,
        "models": models,
        "same_true_states": same,
        "kalman_test_rms": kal_err,
    }


def rms(parts: list[Any]) -> float:
    """Root mean square of the concatenated arrays (same unit as they are)."""
    d = np.concatenate(parts)
    return float(np.sqrt(np.mean(d**2)))
