"""Configuration of ``koopman-pendulum reproduce``: protocols, sweep grids, ``FULL`` / ``QUICK``.

The excitation ranges and polynomial families are the libraries' own
(:mod:`pendulum_env.constants`, :data:`koopman_models.bases.polynomials.FAMILIES`); the options are
in
:mod:`koopman_pendulum.reproduce.options`, so that the CLI builds its parser without this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from koopman_models.bases.polynomials import FAMILIES
from pendulum_env.constants import PAPER_AMPLITUDE, PAPER_OMEGA, PAPER_PHASE, THETA

__all__ = [
    "CSV_COLUMNS",
    "ENCODER_Q",
    "FULL",
    "HONEST",
    "JACOBI_PARAMS",
    "NO_SELECTION",
    "PAPER",
    "PAPER_Q",
    "PAPER_STYLE",
    "QUICK",
    "RESONANT",
    "THETA",
    "Grids",
    "Protocol",
    "TrigGrid",
]

PAPER_Q: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9, 1.1, 1.3)
ENCODER_Q: tuple[float, ...] = (0.1, *PAPER_Q)
#: The paper's Jacobi parameters (a, b) = (5, 3), used wherever Jacobi appears.
JACOBI_PARAMS: dict[str, float] = {"a": 5.0, "b": 3.0}

#: Columns of results.csv (one row per model × selection × evaluation set).
CSV_COLUMNS: tuple[str, ...] = (
    "protocol",
    "table",
    "model",
    "selection",
    "family",
    "p",
    "q",
    "basis",
    "basis_with_input",
    "eval",
    "mean_abs",
    "max_abs",
    "val_mean_abs",
    "spectral_radius",
    "status",
    "paper_basis",
    "paper_mean_abs",
    "paper_max_abs",
    "note",
)

HONEST = "validation (honest)"
PAPER_STYLE = "test (paper-style)"
NO_SELECTION = "none (fixed basis)"


@dataclass(frozen=True)
class Protocol:
    """A data protocol: excitation ranges and the number and length of the rollouts."""

    name: str
    title: str
    n_train: int = 5
    train_samples: int = 222
    n_val: int = 3
    val_samples: int = 245
    n_test: int = 2
    test_samples: int = 245
    long_factor: int = 3
    stability_factor: int = 10
    amplitude: tuple[float, float] = PAPER_AMPLITUDE
    omega: tuple[float, float] = PAPER_OMEGA
    phase: tuple[float, float] = PAPER_PHASE


PAPER = Protocol("paper", "Paper protocol (section 2)")
RESONANT = Protocol(
    "resonant",
    "Resonant protocol (ours): ω near √(g/l), longer rollouts",
    train_samples=500,
    val_samples=500,
    test_samples=500,
    amplitude=(0.3, 0.8),
    omega=(4.5, 6.0),
)


@dataclass(frozen=True)
class TrigGrid:
    """One trig p-q-EDMD sweep: families × p × q × fit options."""

    families: tuple[str, ...] = FAMILIES
    p: tuple[int, ...] = (2, 3, 4, 5)
    q: tuple[float, ...] = PAPER_Q
    # The paper's plain least squares (None) and koopman_models' stability-constrained fit in
    # whitened coordinates ("clip"): trig bases are nearly rank-deficient (cos² + sin² = 1, and
    # sin θ ≈ π − θ near hanging), so the plain fit often has spurious eigenvalues > 1 (DESIGN.md).
    # The validation set (with the sweep's 10× stability test) chooses between them.
    stabilize: tuple[str | None, ...] = (None, "clip")
    prune: tuple[str | None, ...] = (None,)
    # Optional cap on the basis size (larger bases get an error row, refused before allocation);
    # None: the model's default. The paper's grid goes up to 903 observables for n = 6.
    max_observables: int | None = None

    def sweep_keywords(self) -> dict[str, Any]:
        """Sweep keywords of the grid's bases: trig on θ, Jacobi with the paper's (a, b); the fit
        options (``stabilize``, ``prune``) are the caller's."""
        return {
            "families": list(self.families),
            "p": list(self.p),
            "q": list(self.q),
            "trig": [THETA],
            "family_params": {"jacobi": JACOBI_PARAMS} if "jacobi" in self.families else None,
            "max_observables": self.max_observables,
        }


@dataclass(frozen=True)
class Grids:
    """Sweep grids (the paper's by default; ``--quick`` shrinks them, same code path)."""

    pq_p: tuple[int, ...] = (2, 3, 5)
    pq_q: tuple[float, ...] = PAPER_Q
    trig: TrigGrid = TrigGrid()
    encoder: TrigGrid = TrigGrid(p=(2, 3, 4), q=ENCODER_Q)
    # The resonant protocol has 2.25× more data per fit; p ≤ 4 halves the run (p = 5 added
    # about 40 s on 2 cores in a trial run).
    resonant: TrigGrid = TrigGrid(p=(2, 3, 4))
    # Clipping margins of the bilinear re-lifted variants (section 8): the default sweep's.
    relift_margins: tuple[float, ...] = (0.25, 1.0, 3.0)
    quick: bool = False

    def pq_sweep_keywords(self) -> dict[str, Any]:
        """Sweep keywords of the p-q-EDMD grid (sections 2 and 8): Jacobi(5, 3), ``pq_p`` ×
        ``pq_q``, robust pruning."""
        return {
            "families": ["jacobi"],
            "p": list(self.pq_p),
            "q": list(self.pq_q),
            "prune": ["robust"],
            "family_params": {"jacobi": JACOBI_PARAMS},
        }


#: The paper's grids.
FULL = Grids()
#: ``--quick``: smaller grids and fewer families, same code path.
QUICK = Grids(
    pq_p=(2, 3),
    pq_q=(0.5, 0.9, 1.3),
    trig=TrigGrid(families=("laguerre", "chebyshev_t"), p=(2, 3), q=(0.5, 0.9, 1.3)),
    encoder=TrigGrid(families=("chebyshev_t",), p=(2, 3), q=(0.1, 0.7, 1.3)),
    resonant=TrigGrid(families=("laguerre",), p=(2, 3), q=(0.5, 1.3)),
    relift_margins=(0.25,),
    quick=True,
)
