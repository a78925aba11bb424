"""Model selection: a grid of candidates, their fits and scores, the selection rule, sweeps, CV.

=================  =======================================================================
:mod:`.grid`       the candidate grid of a sweep (bases × variants × margins)
:mod:`.candidate`  one candidate: its fit, scores and stability checks
:mod:`.rule`       the selection rule (:func:`select_best`)
:mod:`.result`     :class:`SweepResult`, the table of a sweep
:mod:`.sweep`      :func:`sweep`: grid construction, then the run
:mod:`.cv`         cross-validated sweeps and re-selection
=================  =======================================================================

The names of :mod:`.rule` are re-exported here (``from koopman_models.selection import
select_best`` keeps working).
"""

from koopman_models.selection.rule import CRITERIA, select_best, select_least_diverging

__all__ = ["CRITERIA", "select_best", "select_least_diverging"]
