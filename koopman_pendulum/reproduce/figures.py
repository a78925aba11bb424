"""The selected models of a protocol saved in ``models/``, and its test / long-term figures."""

from __future__ import annotations

from typing import Any

import numpy as np

from koopman_pendulum.reporting import atomic_path
from koopman_pendulum.reproduce.config import Protocol
from koopman_pendulum.reproduce.context import Context

__all__ = ["figures_protocol", "predict_all", "save_model"]


def save_model(ctx: Context, name: str, cfg: dict[str, Any], train: list[Any]) -> Any:
    """Refit a configuration on ``train`` and save it in models/ (returns the model)."""
    from koopman_models.model_factory import make_model

    with np.errstate(all="ignore"):
        model = make_model(cfg).fit(train)
    path = ctx.out / "models" / f"{name}.npz"
    with atomic_path(path) as tmp:
        model.save(tmp)
    ctx.models[name] = str(path.relative_to(ctx.out))
    return model


def predict_all(model: Any, trajs: list[Any]) -> list[Any]:
    """The open-loop prediction of ``model`` along each (states, inputs, dt) trajectory."""
    with np.errstate(all="ignore"):
        return [model.predict(t[0][0], t[1]) for t in trajs]


def figures_protocol(
    ctx: Context, protocol: Protocol, data: dict[str, list[Any]], res: dict[str, Any]
) -> dict[str, Any]:
    """Save the selected models and draw the test / long-term figures of a protocol."""
    from koopman_pendulum.reproduce import paper_figures as pf
    from pendulum_env.datasets import as_tuples

    name = protocol.name
    short = protocol.title.split(":")[0]
    train = as_tuples(data["train"])
    models: dict[str, Any] = {}
    if not res["edmd"][1].get("error"):
        models["EDMD p=1"] = save_model(ctx, f"{name}_edmd_p1", res["edmd"][1]["config"], train)
    if res["pq"].honest is not None:
        models["p-q-EDMD"] = save_model(ctx, f"{name}_pq_edmd", res["pq"].honest["config"], train)
    if res["trig"].honest is not None:
        models["trig p-q-EDMD"] = save_model(
            ctx, f"{name}_trig_pq_edmd", res["trig"].honest["config"], train
        )
    if res["trig"].paper_style is not None:
        models["trig (test-selected)"] = save_model(
            ctx, f"{name}_trig_pq_edmd_test_selected", res["trig"].paper_style["config"], train
        )
    dt = data["train"][0].dt
    prefix = "" if name == "paper" else f"{name}_"
    ctx.figures.append(
        pf.plot_rollouts(
            as_tuples(data["train"] + data["test"]),
            ctx.out / f"{prefix}fig2_excitation_rollouts.png",
            labels=[f"train {i}" for i in range(len(data["train"]))]
            + [f"test {i}" for i in range(len(data["test"]))],
            title=f"{short}: training and test rollouts with their inputs",
        ).name
    )
    # The test figure shows every validation-selected model, the longer rollouts the two p-q ones.
    selected = {k: v for k, v in models.items() if k != "trig (test-selected)"}
    pq_models = {k: models[k] for k in ("p-q-EDMD", "trig p-q-EDMD") if k in models}
    longer = f"{short}: rollout {{}}× longer than the test rollouts"
    for split, fig, shown, title in (
        (
            "test",
            "fig3_4_5_test_predictions",
            selected,
            f"{short}: test rollouts, true (solid) vs models (validation-selected)",
        ),
        ("long", "fig9_long_term", pq_models, longer.format(protocol.long_factor)),
        ("stability", "stability_10x", pq_models, longer.format(protocol.stability_factor)),
    ):
        trajs = as_tuples(data[split])
        ctx.figures.append(
            pf.plot_predictions(
                [t[0] for t in trajs],
                {k: predict_all(m, trajs) for k, m in shown.items()},
                dt,
                ctx.out / f"{prefix}{fig}.png",
                title=title,
            ).name
        )
    return models
