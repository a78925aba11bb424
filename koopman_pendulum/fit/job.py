"""A rig's log (CSV or Parquet) or a Minari dataset to a Koopman model, in one command.

Run as ``koopman-pendulum fit LOG --time t --episode ep --states x,theta --inputs u --angles
theta [--estimate-velocities] [--dt DT] [--counts-per-meter C] [--counts-per-rev R] --out DIR``
or ``koopman-pendulum fit minari:DATASET_ID --out DIR``. ``LOG`` may be a folder of Parquet
files (one log, in name order); ``--scheduler ADDRESS`` reduces the blocked fits' blocks on a
Dask cluster.

The log is read and checked completely before anything is written (:mod:`.log`,
:mod:`.prepare`): a bad log exits with code 2 and one line naming the row and column, and
``--out`` is not created. Then rollouts are split into train / validation / test, the sweep of
:data:`koopman_pendulum.fit.config.DEFAULT` selects a basis on validation (trigonometric
embedding on the ``--angles``), and the selected model is scored on the test windows.

A log longer than the in-memory limit keeps its readings and rollouts in temporary files
while the job runs, read a window at a time (:mod:`koopman_pendulum.fit.episodes`,
:mod:`koopman_models.io.store`); they are removed when it ends, on success, error or Ctrl-C.

Outputs in ``--out``: ``model.npz`` (:meth:`koopman_models.PQEDMD.save`), ``report.md`` (data
summary, selected basis, test ε / ε_M, the 10× check), ``test_predictions.png``, ``sweep.csv``
(every candidate) and ``fit.json`` (everything of the report).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from koopman_pendulum.fit.config import DEFAULT
from koopman_pendulum.fit.options import add_arguments
from koopman_pendulum.threads import limit_blas_threads

__all__ = ["EXIT_BAD_INPUT", "add_arguments", "run"]

#: Exit code of a log or dataset that cannot be fitted (as argparse's usage errors).
EXIT_BAD_INPUT = 2


def run(args: argparse.Namespace) -> int:
    """Fit a model on ``args.log`` and write the outputs to ``args.out``.

    A long log's rollouts are kept in temporary files while the job runs
    (:func:`koopman_pendulum.fit.stages.load_data`); they are removed when it ends, whether it
    succeeds, fails or is interrupted.
    """
    limit_blas_threads()
    with contextlib.ExitStack() as scratch:
        return _fit_and_write(args, scratch)


def _fit_and_write(args: argparse.Namespace, scratch: contextlib.ExitStack) -> int:
    from koopman_pendulum.fit.log import LogError
    from koopman_pendulum.fit.report import basis_values, markdown, plot_test_predictions
    from koopman_pendulum.fit.stages import load_data, select_model
    from koopman_pendulum.reporting import atomic_path, write_json, write_text

    t0 = time.perf_counter()
    try:
        data = load_data(args, DEFAULT, scratch)
        model, result, test = select_model(data, args, DEFAULT)
    except LogError as exc:
        print(f"koopman-pendulum fit: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for warning in data.summary.get("warnings", []):
        print(f"koopman-pendulum fit: warning: {warning}", file=sys.stderr)
    row = result.best_row
    settings = {
        "families": list(args.families),
        "p": list(args.p),
        "q": list(args.q),
        "stabilize": list(DEFAULT.stabilize),
        "trig": [data.state_names[i] for i in data.angle_indices],
        "n_fits": result.n_fits,
        "elapsed": result.elapsed,
        "mirror": bool(args.mirror),
        "linear": list(getattr(args, "linear", []) or []),
        "trig_mode": getattr(args, "trig_mode", None),
    }
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.npz")
    with atomic_path(out / "sweep.csv") as tmp:
        result.to_csv(tmp)
    figure = plot_test_predictions(model, data, out / "test_predictions.png", DEFAULT.n_plotted)
    write_text(out / "report.md", markdown(data, row, test, settings, figure.name))
    test_scores = {k: test[k] for k in ("mean_abs", "max_abs", "per_state_mean", "per_state_max")}
    write_json(
        out / "fit.json",
        {
            "data": data.summary,
            "state_names": data.state_names,
            "input_names": data.input_names,
            "angle_states": data.angle_indices,
            "sweep": settings,
            "selected": row,
            "test": test_scores,
            "wall_time": time.perf_counter() - t0,
        },
    )
    print(
        f"selected {row['family']} p={basis_values(row['p'])} q={basis_values(row['q'])} "
        f"({row['n_final']} observables); "
        f"test ε = {test['mean_abs']:.4g}, ε_M = {test['max_abs']:.4g}; "
        f"{time.perf_counter() - t0:.1f} s; outputs in {out}"
    )
    return 0


if __name__ == "__main__":
    # Through the console entry point, for its one-line usage errors and Ctrl-C handling.
    from koopman_pendulum.cli import main

    raise SystemExit(main(["fit", *sys.argv[1:]]))
