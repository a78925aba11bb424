"""Configuration of ``koopman-pendulum fit``: a rig's log (or a Minari dataset) to a model.

Standard library only: :mod:`koopman_pendulum.fit.options` (the CLI's parser) takes the default
sweep grid from here.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT", "MINARI_PREFIX", "FitConfig"]

#: ``LOG`` of the form ``minari:DATASET_ID`` reads a Minari dataset instead of a file.
MINARI_PREFIX = "minari:"


@dataclass(frozen=True)
class FitConfig:
    """The fixed choices of the fit job (the options cover the log's layout)."""

    #: train / validation / test fractions (of the episodes, or of each episode's samples when
    #: the log has fewer than 3 episodes)
    fractions: tuple[float, float, float] = (0.6, 0.2, 0.2)
    #: the sweep grid. The library's default (7 families × 4 p × 6 q, × 2 fits) takes minutes on
    #: a 10,000-row log, and even 2 families × 3 p × 3 q about 6 s; this grid keeps ``fit``
    #: within seconds (``--families`` / ``--p`` / ``--q`` widen it). On trig bases the families
    #: differ little (legendre and chebyshev_t gave the same errors within 1e-4 on the
    #: benchmark log), q = 1.3 at p = 4 reaches 250 observables and diverged
    families: tuple[str, ...] = ("legendre",)
    p: tuple[int, ...] = (2, 3, 4)
    q: tuple[float, ...] = (0.7, 1.0)
    #: plain least squares and the stability-constrained fit, as the paper reproduction's trig
    #: sweeps: trig bases are nearly rank-deficient and the plain fit on noisy encoder data
    #: often has spurious eigenvalues just above 1; validation (with the 10× test) chooses
    stabilize: tuple[str | None, ...] = (None, "clip")
    #: relative tolerance of the sampling period: every time step within ``dt (1 ± tol)``
    dt_tolerance: float = 0.05
    #: a time step longer than this many ``dt`` splits an episode (when there is no episode
    #: column, or inside an episode)
    gap_factor: float = 1.5
    #: the fewest samples of an episode, and the fewest snapshot pairs in all
    min_episode_samples: int = 10
    min_total_samples: int = 100
    #: test predictions plotted
    n_plotted: int = 3
    #: bytes of the largest candidate's lifted regressors (pairs × columns × 8) above which
    #: the sweep fits blocked: the in-memory fit holds about 6 copies of them (measured,
    #: docs/benchmarks.md "Fits that scale"), so its peak stays under about 0.8 GB
    in_memory_lifted_bytes: int = 128 * 2**20
    #: rows of a log above which its readings and rollouts are kept in temporary files and the
    #: sweep reads them a window at a time (memory per episode, not per row); None: the rows
    #: whose largest candidate's lifted pairs would fill ``in_memory_lifted_bytes``
    #: (``koopman_pendulum.fit.stages.store_threshold``), so that a log fitted in memory is
    #: held in memory
    store_above_rows: int | None = None


DEFAULT = FitConfig()
