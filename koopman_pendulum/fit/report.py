"""The fit job's outputs: ``report.md`` and the figure of the test predictions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from koopman_pendulum.fit.prepare import FitData
from koopman_pendulum.reporting import atomic_path, markdown_table

__all__ = ["basis_values", "markdown", "plot_test_predictions"]


def _g(value: Any, spec: str = ".4g") -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    return format(value, spec)


def basis_values(value: Any) -> str:
    """A p or q of a table row: one value, or the values that give the same basis (``0.7/1``)."""
    if isinstance(value, (list, tuple)):
        return "/".join(f"{v:g}" for v in value)
    return f"{value:g}"


def _fit_name(stabilize: str | None) -> str:
    return "plain least squares" if stabilize is None else f"stabilize={stabilize}"


def markdown(
    data: FitData,
    row: dict[str, Any],
    test: dict[str, Any],
    settings: dict[str, Any],
    figure: str,
) -> str:
    """``report.md``: data summary, selected basis, validation / test ε and ε_M, the 10× check."""
    s = data.summary
    n_train = sum(len(u) for _, u, _ in data.train)
    lines = [
        "# Koopman model of a logged cart-pendulum",
        "",
        "## Data",
        "",
        markdown_table(
            ("", ""),
            [
                ("source", s["source"]),
                (
                    "rows / episodes / rollouts",
                    f"{s.get('rows', '–')} / {s['episodes']} / {s['rollouts']}",
                ),
                ("time gaps that split an episode", s.get("time_gaps_split", 0)),
                ("dt [s]", f"{s['dt']:.6g} ({s['dt_source']})"),
                ("duration [s]", f"{s['duration_s']:.2f} ({s['snapshot_pairs']} snapshot pairs)"),
                ("states", ", ".join(data.state_names)),
                ("inputs", ", ".join(data.input_names)),
                (
                    "angles (trig embedding)",
                    ", ".join(data.state_names[i] for i in data.angle_indices) or "none",
                ),
                ("velocities", s.get("velocities", "from the data")),
                (
                    "encoder units",
                    ", ".join(
                        f"{k} = {v:g}" for k, v in s.get("units", {}).items() if v is not None
                    )
                    or "none (SI units)",
                ),
                (
                    "column units",
                    "; ".join(f"{k}: {v}" for k, v in s.get("column_units", {}).items())
                    or "as in the dataset",
                ),
                (
                    "split",
                    f"{s['split']}: {len(data.train)} train rollouts ({n_train} pairs), "
                    f"{len(data.validation)} validation and {len(data.test)} test windows",
                ),
            ],
        ),
        "",
        *(f"**Warning:** {w}\n" for w in s.get("warnings", [])),
        "## Selected model",
        "",
        f"Sweep: families {settings['families']}, p {settings['p']}, q {settings['q']}, fits "
        f"{[_fit_name(v) for v in settings['stabilize']]}, "
        f"trig on {settings['trig'] or 'none'}; {settings['n_fits']} distinct bases fitted in "
        f"{settings['elapsed']:.1f} s; selection: the smallest validation ε among the stable "
        "candidates."
        + (
            " Every training rollout fitted with its mirror image (`--mirror`)."
            if settings.get("mirror")
            else ""
        ),
        "",
        markdown_table(
            (
                "family",
                "p",
                "q",
                "fit",
                "observables",
                "spectral radius",
                "validation ε",
                "validation ε_M",
            ),
            [
                (
                    row["family"],
                    basis_values(row["p"]),
                    basis_values(row["q"]),
                    row.get("stabilize") or "plain LS",
                    row["n_final"],
                    _g(row["spectral_radius"]),
                    _g(row["val_mean_abs"]),
                    _g(row["val_max_abs"]),
                )
            ],
        ),
        "",
        "## Test (held out, never seen by the selection)",
        "",
        "Open-loop predictions of each test window from its first state with the logged inputs; "
        "ε = mean |x − x̂| and ε_M = max |x − x̂| over every state of every sample.",
        "",
        markdown_table(
            ("", "ε", "ε_M", *(f"ε {n}" for n in data.state_names)),
            [
                (
                    "test",
                    _g(test["mean_abs"]),
                    _g(test["max_abs"]),
                    *(_g(v) for v in test["per_state_mean"]),
                )
            ],
        ),
        "",
        f"10× check: the validation rollouts extended to 10× their length (inputs repeated) stay "
        f"within {_g(row['long_max_dev'], '.3g')} state widths of the data's centre "
        f"(limit 10): **{'passed' if row['stable'] else 'failed'}**.",
        "",
        f"![test predictions]({figure})",
        "",
    ]
    return "\n".join(lines)


def state_unit(data: FitData, name: str) -> str:
    """The unit of state ``name``: rad for the ``--angles`` and rad/s for their estimated rates;
    m and m/s for the positions when the job put them in metres (encoder counts converted, or
    velocities estimated from cart positions); else the log's own units."""
    angles = {data.state_names[i] for i in data.angle_indices}
    if name in angles:
        return "rad"
    rate_of = name[1:-3] if name.startswith("d") and name.endswith("/dt") else None
    if rate_of is not None:
        return "rad/s" if rate_of in angles else "m/s"
    converted = data.summary.get("units", {}).get("counts_per_meter") is not None
    estimated = any(n.startswith("d") and n.endswith("/dt") for n in data.state_names)
    return "m" if converted or estimated else "log units"


def plot_test_predictions(model: Any, data: FitData, path: Path, n_plotted: int) -> Path:
    """States of the first ``n_plotted`` test windows, logged against predicted."""
    # The object API without pyplot: no backend or GUI machinery to import (fit's time budget).
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    windows = data.test[:n_plotted]
    n = len(data.state_names)
    fig = Figure(figsize=(4 * len(windows), 1.8 * n + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, len(windows), squeeze=False, sharex="col")
    for j, (stored_states, inputs, dt) in enumerate(windows):
        states = np.asarray(stored_states)  # a window of the test set, read once
        pred = model.predict(states[0], np.asarray(inputs))
        t = np.arange(len(states)) * dt
        for i, name in enumerate(data.state_names):
            ax = axes[i, j]
            ax.plot(t, states[:, i], "k-", lw=1.2, label="log")
            ax.plot(t, pred[:, i], "C1--", lw=1.2, label="model")
            if j == 0:
                ax.set_ylabel(f"{name} [{state_unit(data, name)}]")
        axes[0, j].set_title(f"test window {j}")
        axes[-1, j].set_xlabel("t [s]")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle("test windows: logged states and the model's open-loop prediction from each start")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return path
