"""Progress bars only on a terminal; a redirected log gets one summary line per stage."""

from __future__ import annotations

import argparse
import io

import numpy as np

from koopman_pendulum.numbers import basis_label
from koopman_pendulum.terminal import show_progress
from tests._pendulum_data import excited_rollout


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_show_progress_is_tqdms_disable_none_rule():
    assert show_progress(True, _Terminal()) and not show_progress(False, _Terminal())
    assert not show_progress(True, io.StringIO())  # a file: no bar
    assert not show_progress(True, _Terminal(), None)  # a closed / missing stream: no bar


def test_a_redirected_sweep_stage_prints_one_line_and_no_carriage_return(tmp_path, capsys):
    from koopman_pendulum.reproduce.config import QUICK
    from koopman_pendulum.reproduce.context import Context
    from koopman_pendulum.reproduce.selection import heldout_sweep

    rng = np.random.default_rng(0)
    rollouts = [excited_rollout(rng, 120) for _ in range(4)]
    ctx = Context(out=tmp_path, seed=0, grids=QUICK, n_jobs=1, progress=True)  # bars asked for
    grid = {"families": ["legendre"], "p": [2, 3], "q": [1.0]}
    outcome = heldout_sweep(
        ctx, "paper.pq", rollouts[:2], rollouts[2:3], {"test": rollouts[3:]}, **grid
    )
    captured = capsys.readouterr()
    assert "\r" not in captured.out and "\r" not in captured.err
    line = f"paper.pq: {len(outcome.rows)} bases, best {basis_label(outcome.honest)}, "
    assert [ln for ln in captured.out.splitlines() if ln.startswith(line)], captured.out
    assert line.startswith("paper.pq: 6 bases, best legendre p")  # 2 p x 3 fits (stabilize)


def test_the_rl_training_bar_is_off_when_redirected(tmp_path):
    from koopman_pendulum.rl.config import budget_for
    from koopman_pendulum.rl.options import add_arguments
    from koopman_pendulum.rl.units import Runner

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--quick", "--out", str(tmp_path)])  # no --no-progress
    assert Runner(args, budget_for(args)).progress is False  # pytest's captured streams


def test_basis_label_names_several_values():
    assert basis_label({"family": "legendre", "p": 4, "q": 0.7}) == "legendre p4 q0.7"
    assert basis_label({"family": "jacobi", "p": [2, 3], "q": [1.0]}) == "jacobi p2/3 q1"
