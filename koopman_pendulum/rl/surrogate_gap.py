"""The gap between a surrogate-trained policy's return on its surrogate and on the real env.

A policy trained on the Koopman surrogate that balances there but falls on the plant has learnt
to exploit where the model is wrong. :func:`surrogate_gap` evaluates the final policy of every
finished surrogate unit of an ``rl`` output folder on both, from the same seeded starts: the
surrogate that trained it (the unit's model of budget N, stepped in the unit's mode with the
surrogate keywords its signature records, such as the data margin) and the real env. Beside it,
the task's classical reference (:data:`~koopman_pendulum.rl.config.REFERENCE_METHODS`: the
analytic LQR for balance, energy pumping
with an LQR catch for swing-up), which succeeds on the real env, is run on the same surrogate: a
surrogate on which the reference fails (e.g. its episodes end outside the model's data) cannot
teach the task either. :func:`plot_gap` draws real against surrogate return per unit.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import agg_pyplot, save_figure
from koopman_pendulum.rl.config import REFERENCE_METHODS, SURROGATE_METHODS, SWING_METHODS

__all__ = ["gap_markdown", "plot_gap", "surrogate_gap"]

_UNIT = re.compile(r"^(?P<task>\w+?)__(?P<method>\w+?)__seed(?P<seed>\d+)__N(?P<n>\d+)\.json$")


def surrogate_gap(
    out: str | Path,
    task: str,
    methods: Sequence[str] = tuple(SURROGATE_METHODS),
    *,
    episodes: int = 5,
    seed: int = 10_000,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per finished surrogate unit of ``out`` (``units/``, ``policies/``, ``models/``
    as ``koopman-pendulum rl --out`` writes them) for ``task`` and ``methods``: its final
    policy's mean return on the surrogate and on the real env over ``episodes`` seeded starts,
    their success rates and the real episodes' terminations (``on_row``: called with each row
    as it is done, e.g. to print progress).

    Raises
    ------
    ValueError
        For a method that is not a surrogate method, or ``out`` without a ``units`` folder.
    """
    from agents.rl.agent import RLAgent
    from agents.rl.evaluation import evaluate_agent
    from koopman_models.io.loading import load_model
    from koopman_pendulum.rl.units import classical_policy, model_stem

    bad = [m for m in methods if m not in SURROGATE_METHODS]
    if bad:
        raise ValueError(
            f"not surrogate methods: {bad}; expected some of {list(SURROGATE_METHODS)}"
        )
    out = Path(out)
    if not (out / "units").is_dir():
        raise ValueError(f"{out} has no units folder (the --out of koopman-pendulum rl)")
    rows = []
    reference = (
        classical_policy(REFERENCE_METHODS[task], None) if task in REFERENCE_METHODS else None
    )
    found = [(p, _UNIT.match(p.name)) for p in (out / "units").glob(f"{task}__*__seed*__N*.json")]
    found = [(p, m) for p, m in found if m and m["method"] in methods and m["task"] == task]
    # by method, seed, then N as numbers (a name sort puts N20000 before N4000)
    found.sort(key=lambda pm: (pm[1]["method"], int(pm[1]["seed"]), int(pm[1]["n"])))
    for path, m in found:
        learned = m["method"] in SWING_METHODS
        unit = json.loads(path.read_text())
        policy = out / "policies" / path.stem
        stem = model_stem(out / "models", task, int(m["seed"]), int(m["n"]), learned=learned)
        model = stem.with_suffix(".npz")
        if "error" in unit or not policy.is_dir() or not model.is_file():
            continue  # unfinished, failed, or its policy / model not kept here
        agent = RLAgent.load(policy)
        _, mode = SURROGATE_METHODS[m["method"]]
        env_kw = unit.get("signature", {}).get("surrogate_env")  # e.g. its data margin
        on_surrogate = {
            "surrogate_model": load_model(model),
            "surrogate_mode": mode,
            "surrogate_kwargs": env_kw,
        }
        sur = evaluate_agent(agent, task, episodes, seed, **on_surrogate)
        real = evaluate_agent(agent, task, episodes, seed)
        rows.append(
            {
                "unit": path.stem,
                "method": m["method"],
                "seed": int(m["seed"]),
                "n_real": int(m["n"]),
                "surrogate_return": sur.mean_return,
                "real_return": real.mean_return,
                "surrogate_success": sur.success_rate,
                "real_success": real.success_rate,
                "surrogate_terminations": sur.terminations,
                "real_terminations": real.terminations,
                "unit_final_return": unit.get("final", {}).get("mean_return"),
                "surrogate_env": env_kw,
            }
        )
        if reference is not None:
            ref = evaluate_agent(reference, task, episodes, seed, **on_surrogate)
            rows[-1].update(
                reference=REFERENCE_METHODS[task],
                reference_surrogate_return=ref.mean_return,
                reference_surrogate_terminations=ref.terminations,
            )
        if on_row is not None:
            on_row(rows[-1])
    return rows


def gap_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a markdown table."""
    lines = [
        "| unit | return on its surrogate | surrogate terminations | return on the real env "
        "| real terminations | reference on the surrogate | its terminations |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ref = r.get("reference_surrogate_return")
        lines.append(
            f"| {r['method']} seed {r['seed']} N {r['n_real']} | {r['surrogate_return']:.1f} | "
            f"{_ends(r.get('surrogate_terminations'))} | {r['real_return']:.1f} | "
            f"{_ends(r['real_terminations'])} | "
            + ("–" if ref is None else f"{r['reference']} {ref:.1f}")
            + f" | {_ends(r.get('reference_surrogate_terminations'))} |"
        )
    return "\n".join(lines) + "\n"


def _ends(terminations: Sequence[str] | None) -> str:
    """Episode ends, counted: ``"outside_data ×3, time limit ×2"`` (– when not recorded)."""
    if not terminations:
        return "–"
    counts = Counter(t or "time limit" for t in terminations)  # in order of first appearance
    return ", ".join(f"{k} ×{n}" for k, n in counts.items())


def plot_gap(rows: Sequence[dict[str, Any]], path: str | Path, *, task: str) -> Path:
    """Real-env return against surrogate return, one marker per unit (colour: method, marker:
    N); the diagonal is no gap."""
    plt = agg_pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    methods = sorted({r["method"] for r in rows})
    budgets = sorted({r["n_real"] for r in rows})
    markers = "os^Dv"
    for i, method in enumerate(methods):
        for j, n in enumerate(budgets):
            pts = [r for r in rows if r["method"] == method and r["n_real"] == n]
            if pts:
                ax.scatter(
                    [r["surrogate_return"] for r in pts],
                    [r["real_return"] for r in pts],
                    color=f"C{i}",
                    marker=markers[j % len(markers)],
                    label=f"{method}, N = {n}",
                    alpha=0.8,
                )
    values = [v for r in rows for v in (r["surrogate_return"], r["real_return"])]
    lim = max([1.0, *values]) * 1.05
    low = min([0.0, *values]) * 1.05  # swing-up returns can be negative (the cart's travel)
    ax.plot([low, lim], [low, lim], "k:", lw=1, label="no gap")
    ax.set(
        xlim=(low, lim),
        ylim=(low, lim),
        xlabel="return on its surrogate",
        ylabel="return on the real env",
        title=f"{task}: surrogate-trained final policies",
    )
    ax.legend(fontsize=8, loc="center left")  # the corners hold the points
    return save_figure(fig, path, dpi=110)
