"""Reproduce the paper's study end to end: data, EDMD, p-q-EDMD, trig p-q-EDMD, encoders, figures.

Run as ``koopman-pendulum reproduce`` or ``python scripts/reproduce_paper.py`` (``--help`` for
the options). Everything lands in ``--out`` (default ``results/paper``): ``results.md`` and
``results.csv`` (every table, the paper's numbers beside ours), ``results.json`` (machine-readable
figures and timings), ``sweeps/`` (one CSV per sweep, one row per distinct basis), ``models/``
(the selected models, :meth:`koopman_models.PQEDMD.save` files) and the PNG figures.

Protocols
---------
``paper``
    section 2 of the paper: from hanging at rest, ``u = A sin(ωt + φ)``, ``A ∈ (0.1, 1)``,
    ``ω ∈ (π, 3π)``, ``φ ∈ (0, 2π)``; 5 training rollouts of 222 samples (1110), 2 test rollouts
    of 245 (490), a long test rollout 3× longer (735) and a stability rollout 10× longer (2450),
    plus 3 validation rollouts of 245 drawn the same way. Also run through the simulated encoders
    and Kalman filters (section 4) with the same excitations.
``resonant`` (ours, harder)
    ω near the hanging pendulum's natural frequency ``√(g/l) ≈ 5.18 rad/s`` (4.5 … 6.0 rad/s),
    ``A ∈ (0.3, 0.8)``, rollouts of 500 samples (5 s), the other splits in proportion. Chosen
    (before fitting any model) so that the rod swings beyond horizontal without turning over and
    the cart stays on the track: over 12 draws of seed 11, median swing 1.4 rad, largest 2.6 rad
    from hanging, largest |x| 0.33 m (A up to 1 made some rollouts turn over).

Selection
---------
Every selection uses the validation rollouts only (the sweep's rule: stable models only, smallest
validation ε). The *paper-style* numbers pick, among the same bases, the one with the smallest
*test* ε, as the paper does (it has no validation split); they are labelled as such and are not an
honest estimate of the error on new data.

Modules: :mod:`~koopman_pendulum.reproduce.config` (protocols, grids, ``FULL`` / ``QUICK``),
:mod:`~koopman_pendulum.reproduce.data`, :mod:`~koopman_pendulum.reproduce.selection` (the sweeps
and both selections), :mod:`~koopman_pendulum.reproduce.stages` (EDMD, p-q-EDMD, trig),
:mod:`~koopman_pendulum.reproduce.encoder` (simulated rig),
:mod:`~koopman_pendulum.reproduce.variants` (bilinear re-lifted variants, section 8),
:mod:`~koopman_pendulum.reproduce.figures`, :mod:`~koopman_pendulum.reproduce.report` (outputs,
with :mod:`~koopman_pendulum.reproduce.tables` and :mod:`~koopman_pendulum.reproduce.markdown`);
this one puts the stages in order. The data collection itself is
:func:`pendulum_env.datasets.collect_excitation_rollouts` and the models are
:mod:`koopman_models`'s public API.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from koopman_pendulum.reproduce.config import FULL, PAPER, QUICK, RESONANT
from koopman_pendulum.reproduce.context import Context, timed
from koopman_pendulum.reproduce.options import add_arguments
from koopman_pendulum.threads import limit_blas_threads

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    """Run the whole reproduction and write every output into ``args.out``."""
    # One BLAS thread, as in the joblib workers: the numbers then do not depend on --n-jobs.
    limit_blas_threads()
    # Heavy imports after the thread limit (numpy reads it when it loads).
    import numpy as np

    from koopman_pendulum.reproduce import paper_figures as pf
    from koopman_pendulum.reproduce.data import collect_protocol
    from koopman_pendulum.reproduce.encoder import run_encoder
    from koopman_pendulum.reproduce.figures import figures_protocol
    from koopman_pendulum.reproduce.report import print_summary, write_outputs
    from koopman_pendulum.reproduce.stages import run_protocol

    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grids = QUICK if args.quick else FULL
    ctx = Context(
        out=out,
        seed=int(args.seed),
        grids=grids,
        n_jobs=int(args.n_jobs),
        progress=not getattr(args, "no_progress", False),
    )
    print(f"reproduce: seed {ctx.seed}, {'quick' if grids.quick else 'full'} grids, out {out}")

    # --- data ---------------------------------------------------------------------------
    with timed(ctx, "paper.data"):
        paper_data = collect_protocol(PAPER, ctx.seed)
    with timed(ctx, "resonant.data"):
        res_data = collect_protocol(RESONANT, ctx.seed)

    # --- simulation, paper protocol -----------------------------------------------------
    paper_res = run_protocol(ctx, PAPER, paper_data, grids.trig)
    with timed(ctx, "paper.figures"):
        paper_models = figures_protocol(ctx, PAPER, paper_data, paper_res)

    # --- simulated rig --------------------------------------------------------------------
    enc = run_encoder(ctx, paper_data)

    # --- harder protocol ------------------------------------------------------------------
    res_res = run_protocol(ctx, RESONANT, res_data, grids.resonant)
    with timed(ctx, "resonant.figures"):
        res_models = figures_protocol(ctx, RESONANT, res_data, res_res)

    # --- bilinear re-lifted variants (section 8; their rows after all the others) -----------
    from koopman_pendulum.reproduce.variants import run_variants

    paper_res["variants"] = run_variants(ctx, PAPER, paper_data, paper_res, grids.trig)
    res_res["variants"] = run_variants(ctx, RESONANT, res_data, res_res, grids.resonant)

    # --- eigenvalues ----------------------------------------------------------------------
    eig = {f"paper: {k}": m.eigenvalues() for k, m in paper_models.items()}
    eig.update({f"encoder: {k}": m.eigenvalues() for k, m in enc["models"].items() if "trig" in k})
    eig.update({f"resonant: {k}": m.eigenvalues() for k, m in res_models.items() if "trig" in k})
    ctx.figures.append(pf.plot_eigenvalues(eig, out / "eigenvalues.png").name)
    radii = {k: float(np.max(np.abs(v))) if len(v) else 0.0 for k, v in eig.items()}

    ctx.timings["total"] = round(time.perf_counter() - t_start, 3)

    # --- outputs --------------------------------------------------------------------------
    write_outputs(ctx, paper_data, res_data, paper_res, enc, res_res, radii)
    print_summary(ctx, paper_res, enc, res_res)
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
