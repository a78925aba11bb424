r"""p-q-EDMD with inputs: the estimator :class:`PQEDMD`.

Pipeline (every step fitted on the training data and stored in the model):

.. math::

    x \;\xrightarrow{\ E\ }\; e = E(x) \in \mathbb R^m \;\xrightarrow{\ S\ }\;
    t = s \odot e + o \;\xrightarrow{\ \Psi\ }\;
    \Psi(t) = \Big[\prod_{j=1}^m \pi_{\alpha_j}(t_j)\Big]_{\alpha \in \mathcal A} \in \mathbb R^d

with :math:`E` the (trigonometric / function) embedding, :math:`S` the affine scaling into the
family's domain and :math:`\mathcal A` the p-q index set :math:`\{\alpha : \|\alpha\|_q < p\}`
(or the full tensor set :math:`\alpha_j \le p`) of the ``m`` embedded variables. The lifted
predictor is

.. math::

    z_{k+1} = A z_k + B u_k + \sum_i u_{k,i} N_i z_k, \qquad z_0 = \Psi(x_0), \qquad
    \hat x_k = C z_k

(``N = 0`` for ``inputs="linear"``); the re-lifted predictor (``predictor="relifted"``,
:mod:`koopman_models.predict.relift`) retracts to the state and re-lifts every step.

Each step of :meth:`PQEDMD.fit` lives in a module of its own, which documents it:

=============================  =============================================
parameters                     :mod:`koopman_models.params`
index set (size before alloc)  :mod:`koopman_models.bases.indices`
embedding, scaling, Ψ          :mod:`koopman_models.bases.basis`
least squares (one QR),        :mod:`koopman_models.fit.least_squares`
dependent columns dropped
pruning (eqs. 11-13)           :mod:`koopman_models.fit.pruning`
multi-step refinement          :mod:`koopman_models.fit.multistep`
stabilisation                  :mod:`koopman_models.fit.stability`
state recovery ``C``           :mod:`koopman_models.fit.state_recovery`
rollouts                       :mod:`koopman_models.predict.rollout`,
                               :mod:`koopman_models.predict.relift`
operating-point linearisation  :mod:`koopman_models.predict.statespace`
state dict / files             :mod:`koopman_models.io.model_state`,
                               :mod:`koopman_models.io.files`
=============================  =============================================

Scaling
    ``scaling="domain"`` (default) maps the training range of every embedded variable onto the
    family's domain (``[-1, 1]`` for the finite-interval families; see
    :class:`koopman_models.bases.basis.AffineScaling` for the infinite ones), ``"standard"``
    standardises (zero mean, unit variance), ``"none"`` uses the raw variables. The fitted scale
    and offset are stored in ``scaling_`` and saved with the model.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from koopman_models.bases.basis import lift_training_data, scaled_range
from koopman_models.bases.embeddings import build_embedding
from koopman_models.bases.indices import IndexSetSpec, check_custom_indices, require_enough_pairs
from koopman_models.blas_threads import single_blas_thread
from koopman_models.checks import as_float_array
from koopman_models.data import as_trajectories
from koopman_models.fit.blocked import (
    as_dask_trajectories,
    blocked_factorization,
    blocked_recovery,
    check_blocked_options,
    default_block_rows,
    is_dask_array,
    reduction_key,
)
from koopman_models.fit.least_squares import (
    DEFAULT_DEPENDENCY_TOL,
    QRFactorization,
    independent_columns,
    solve_on,
)
from koopman_models.fit.multistep import MultistepSetup, refined_multistep, relifted_criterion
from koopman_models.fit.pruning import prune_and_refit
from koopman_models.fit.stability import eigenvalues, spectral_radius, stabilized
from koopman_models.fit.state_recovery import recovery_matrix, state_rows
from koopman_models.fit.symmetry import with_mirror_images
from koopman_models.io.files import invalid_file, read_state, write_state
from koopman_models.io.model_state import model_state, restore_state
from koopman_models.io.store import TrajectoryStore, trajectory_set
from koopman_models.options import (
    DEFAULT_MAX_OBSERVABLES,
    RECOMMENDED,
    BasisOptions,
    FitOptions,
    PredictorOptions,
    flat_params,
    grouped,
)
from koopman_models.params import (
    STABLE_FIT_METHODS,
    ParamsMixin,
    check_params,
    check_predictor,
    check_relift_margin,
)
from koopman_models.predict.metrics import ErrorTotals, trajectory_errors
from koopman_models.predict.relift import StepLifter, clipping_box, relifted_rollout
from koopman_models.predict.rollout import batched_inputs, linear_rollout, prediction_batches
from koopman_models.predict.statespace import operating_point_matrices

__all__ = [
    "DEFAULT_DEPENDENCY_TOL",
    "DEFAULT_MAX_OBSERVABLES",
    "PQEDMD",
    "NotFittedError",
    "independent_columns",
]


class NotFittedError(ValueError, AttributeError):
    """Raised when a model is used before :meth:`PQEDMD.fit` (or :meth:`PQEDMD.load`)."""


def _fitted_matrix(attribute: str, doc: str) -> property:
    """A read-only property giving the fitted array ``attribute`` (NotFittedError before fit)."""

    def fitted(self: PQEDMD) -> np.ndarray:
        self._check_fitted()
        return getattr(self, attribute)

    return property(fitted, doc=doc)


class PQEDMD(ParamsMixin):
    r"""p-q-EDMD linear predictor with inputs, orthogonal-polynomial observables and embeddings.

    Parameters
    ----------
    family : str, default "legendre"
        Univariate family: "hermite", "legendre", "laguerre", "chebyshev_t", "chebyshev_u",
        "gegenbauer", "jacobi" (see :func:`koopman_models.bases.polynomials.get_family`).
    p : int, default 2
        Degree bound. p-q set :math:`\|\alpha\|_q < p` (so ``p = 1`` is the constant only); with
        ``full_tensor=True`` the traditional-EDMD set :math:`\alpha_j \le p`.
    q : float, default 1.0
        Quasi-norm exponent (> 0). Ignored with ``full_tensor=True``.
    family_params : dict, optional
        Parameters of the family (e.g. ``{"a": 5, "b": 3}`` for Jacobi).
    full_tensor : bool, default False
        Use the full tensor index set (traditional EDMD).
    indices : array_like of int, shape (d, m), optional
        A custom multi-index set on the ``m`` embedded variables (overrides ``p``, ``q`` and
        ``full_tensor``); it must contain the constant (the zero row).
    trig : sequence of int, optional
        Angle states embedded as :math:`(\cos\theta_i, \sin\theta_i)` (eqs. 14-16).
    trig_mode : {"append", "replace"}, default "append"
        ``"append"`` adds cos and sin as new variables; ``"replace"`` substitutes them for θ
        (recovered by ``atan2`` + unwrap; ``C`` then gives the embedded variables).
    linear_states : sequence of int, optional
        States in no product of the basis, only themselves: coordinates the dynamics do not
        depend on, e.g. a cart's position on its rail (``docs/benchmarks.md``, "Balance from a
        hanging-only log": its products put the model's upright off).
    functions : dict, optional
        Extra named function embeddings ``{name: (state_index, function)}``, appended as
        variables; ``function`` is a name of
        :data:`koopman_models.bases.embeddings.FUNCTION_REGISTRY` (savable) or a callable (not
        savable).
    scaling : {"domain", "standard", "none"}, default "domain"
        Affine scaling of the embedded variables, fitted on the training data.
    symmetry : (state_signs, input_signs), optional
        A mirror symmetry of the dynamics, entries ±1 (the cart-pendulum: ``((-1, -1, -1, -1),
        (-1,))``): every training rollout is fitted together with its mirror image
        (:mod:`koopman_models.fit.symmetry`; angles on the branch of the original; ``n_samples_``
        counts both).
    alpha : float, default 0.0
        Tikhonov regularisation of ``[A B N]`` (augmented least squares).
    inputs : {"linear", "bilinear"}, default "linear"
        ``"bilinear"``: :math:`z^+ = A z + B u + \sum_i u_i N_i z`, fitted in the same least
        squares (regressors :math:`[\Psi(x), u, u_i\Psi_{\ne0}(x)]`; Bruder et al., RA-L 2021).
        The cart-pendulum's force enters :math:`\dot\omega` through :math:`\cos\theta\,F`,
        which a constant ``B`` cannot represent at large swings.
    predictor : {"lifted", "relifted"}, default "lifted"
        Default predictor of :meth:`predict` and :meth:`score`: the lifted recursion, or
        re-lifting the recovered state every step (:mod:`koopman_models.predict.relift`).
    relift_margin : float or None, default 0.25
        Re-lifting clips the scaled variables to the scaling's interval widened by this fraction
        of its width on each side (None: no clipping); bounded rollouts by construction.
    prune : {None, "robust", "paper"}, default None
        Polynomial-accuracy pruning (eqs. 11-13) with the given error variant, then one refit.
    multistep : int or None, default None
        Horizon H [steps] of the multi-step refinement of ``[A B N]`` on H-step open-loop
        windows of the training rollouts (:mod:`koopman_models.fit.multistep`: cost, windows,
        stopping rule), after pruning. It refines the *lifted* recursion, also for
        ``predictor="relifted"``. Kept only if it lowers the full-length open-loop error of the
        training rollouts; otherwise (or if it diverges) the one-step solution stays, with a
        RuntimeWarning and ``fit_info_["multistep"]["accepted"] = False`` (and ``"reason"``).
    multistep_kw : dict, optional
        Options of the refinement (:data:`koopman_models.params.MULTISTEP_OPTIONS`).
    stabilize : {None, "clip", "norm", "whiten", "soc", "schur_clip", "reflect"}, default None
        Stabilisation of the final fit. ``"clip"`` / ``"norm"`` / ``"whiten"``: the final least
        squares is replaced by :func:`koopman_models.fit.stability.stable_fit` (whitened, truncated
        least squares; ``"clip"`` then clips the unstable Schur modes, ``"norm"`` bounds the
        spectral norm, ``"whiten"`` only whitens; ``"none"`` is its old name, deprecated);
        ``"soc"``: by
        :func:`koopman_models.fit.stability.stable_fit_soc` (ρ ≤ 1 by construction; measured on 12
        pendulum fits: residual and 245-step ε within ±3 % of ``"clip"``, 3-60x slower, so
        ``"clip"`` is the recommended stable fit); ``"schur_clip"`` / ``"reflect"``: the fitted
        ``A`` goes through the data-free :func:`koopman_models.fit.stability.stabilize`. Diagnostics
        are in ``fit_info_["stability"]``. A data-aware stable fit precedes ``multistep``.
    stabilize_kw : dict, optional
        Keyword arguments of the stabilisation (e.g. ``max_radius``, ``margin``, ``rtol``).
    dependency_tol : float, default 1e-6
        Relative tolerance of the dependent-column test (see :func:`independent_columns`);
        ``0`` disables dropping (only exactly zero residuals are dropped then).
    max_observables : int, default 5000
        Refuse larger index sets (checked with the size formula before anything is allocated).
    index_tol : float, default 1e-9
        Boundary tolerance of the p-q membership rule
        (see :func:`koopman_models.bases.indices.pq_indices`).

    Attributes
    ----------
    A_, B_, C_, N_ : ndarray
        The predictor (also the properties ``A``, ``B``, ``C``, ``N``); shapes ``(d, d)``,
        ``(d, r)``, ``(n, d)`` (``(m, d)`` with ``trig_mode="replace"``), ``(r, d, d)``.
    t_range_ : ndarray, shape (2, m)
        Interval of the scaled variables (the clipping box of re-lifting before the margin).
    indices_ : ndarray of int, shape (d, m)
        Multi-indices of the final observables (constant first).
    indices_initial_ : ndarray of int, shape (d0, m)
        The index set before dropping and pruning.
    dropped_ : dict
        ``{"dependent": (k, m) int array, "pruned": (j, m) int array}``.
    n_observables_initial_, n_observables_ : int
        Basis size before and after dependency dropping and pruning.
    basis_size_ : dict
        ``{"initial": d0, "independent": d1, "final": d}``.
    recovery_ : {"analytic", "projection"}
        How ``C`` was built.
    n_states_, n_inputs_, n_embedded_ : int
    dt_ : float
    n_samples_ : int
        Number of snapshot pairs used.
    fit_time_ : float
        Wall seconds of the fit.
    embedding_, scaling_, basis_, family_ : objects of the pipeline.
    constant_index_ : int
        Row of the constant observable in ``indices_``.
    fit_info_ : dict
        Diagnostics (protected-block rank, residuals of the dependency test, pruning errors).

    Examples
    --------
    >>> import numpy as np
    >>> from koopman_models import PQEDMD, Trajectory
    >>> rng = np.random.default_rng(0)
    >>> def rollout(x0, u):  # x1+ = 0.9 x1,  x2+ = 0.8 x2 + 0.5 x1² + u
    ...     xs = [np.asarray(x0, float)]
    ...     for uk in u:
    ...         x1, x2 = xs[-1]
    ...         xs.append(np.array([0.9 * x1, 0.8 * x2 + 0.5 * x1**2 + uk]))
    ...     return Trajectory(np.array(xs), u, dt=0.1)
    >>> train = [rollout(rng.uniform(-1, 1, 2), rng.uniform(-0.2, 0.2, 50)) for _ in range(4)]
    >>> model = PQEDMD(family="hermite", p=3, q=1.0).fit(train)
    >>> model.n_observables_, model.recovery_
    (6, 'analytic')
    >>> x_hat = model.predict(train[0].states[0], train[0].inputs)
    >>> x_hat.shape
    (51, 2)
    >>> bool(model.score(train)["mean_abs"] < 1e-9)  # x1² is in the basis: exact
    True
    """

    def __init__(
        self,
        family: str = "legendre",
        p: int = 2,
        q: float = 1.0,
        *,
        family_params: Mapping[str, Any] | None = None,
        full_tensor: bool = False,
        indices: Any = None,
        trig: Sequence[int] | None = None,
        trig_mode: str = "append",
        linear_states: Sequence[int] | None = None,
        functions: Mapping[str, tuple[int, str | Callable[[np.ndarray], np.ndarray]]] | None = None,
        scaling: str = "domain",
        symmetry: Any = None,
        alpha: float = 0.0,
        inputs: str = "linear",
        predictor: str = "lifted",
        relift_margin: float | None = 0.25,
        multistep: int | None = None,
        multistep_kw: Mapping[str, Any] | None = None,
        prune: str | None = None,
        stabilize: str | None = None,
        stabilize_kw: Mapping[str, Any] | None = None,
        dependency_tol: float = DEFAULT_DEPENDENCY_TOL,
        max_observables: int = DEFAULT_MAX_OBSERVABLES,
        index_tol: float = 1e-9,
    ) -> None:
        self.family = family
        self.p = p
        self.q = q
        self.family_params = family_params
        self.full_tensor = full_tensor
        self.indices = indices
        self.trig = trig
        self.trig_mode = trig_mode
        self.linear_states = linear_states
        self.functions = functions
        self.scaling = scaling
        self.symmetry = symmetry
        self.alpha = alpha
        self.inputs = inputs
        self.predictor = predictor
        self.relift_margin = relift_margin
        self.multistep = multistep
        self.multistep_kw = multistep_kw
        self.prune = prune
        self.stabilize = stabilize
        self.stabilize_kw = stabilize_kw
        self.dependency_tol = dependency_tol
        self.max_observables = max_observables
        self.index_tol = index_tol

    # -- composition ---------------------------------------------------------------------------

    @classmethod
    def compose(
        cls,
        basis: BasisOptions | None = None,
        fit: FitOptions | None = None,
        predictor: PredictorOptions | None = None,
    ) -> PQEDMD:
        """The estimator of three parameter groups (:mod:`koopman_models.options`; None: the
        group's defaults), as pykoop composes lifting functions and a regressor.

        >>> from koopman_models import BasisOptions, FitOptions, PQEDMD
        >>> PQEDMD.compose(BasisOptions("hermite", p=3), FitOptions(alpha=1e-6))
        PQEDMD(family='hermite', p=3, alpha=1e-06)
        """
        return cls(**flat_params(basis, fit, predictor))

    @classmethod
    def recommended(cls, trig: Sequence[int] | None = None, **params: Any) -> PQEDMD:
        """The recommended model, accurate and bounded over long horizons
        (:data:`koopman_models.options.RECOMMENDED`): bilinear inputs, re-lifted predictor
        clipped to the data's range + 25 %, the ``trig`` angle states replaced by
        ``(cos θ, sin θ)``, Legendre ``p = 4``, ``q = 1``. ``params`` override any constructor
        parameter (e.g. ``p=5``, ``alpha=1e-6``).

        >>> PQEDMD.recommended(trig=[2]).get_params()["predictor"]
        'relifted'
        """
        out = cls.compose(**RECOMMENDED)
        return out.set_params(trig=None if trig is None else list(trig), **params)

    def options(self) -> dict[str, Any]:
        """The parameters in their groups: ``{"basis": BasisOptions, "fit": FitOptions,
        "predictor": PredictorOptions}`` (``PQEDMD.compose(**model.options())`` is the same
        estimator)."""
        return grouped(self.get_params())

    # -- fit -----------------------------------------------------------------------------------

    @single_blas_thread
    def fit(
        self,
        trajectories: Any,
        y: None = None,
        *,
        block_rows: int | None = None,
        client: Any = None,
        reductions: dict[Any, Any] | None = None,
    ) -> PQEDMD:
        """Fit the predictor on training trajectories.

        Parameters
        ----------
        trajectories : Trajectory, (states, inputs[, dt]) tuple, a list of them, or a store
            Snapshot pairs are taken inside each trajectory only. Tuples of Dask arrays are
            fitted blocked, chunk by chunk on the cluster. A
            :class:`koopman_models.io.store.TrajectoryStore` fitted blocked is read a window at
            a time (memory of the block, not of the data); fitted in memory, it is loaded.
        y : None
            Ignored (sklearn convention).
        block_rows : int, optional
            Fit blocked (:mod:`koopman_models.fit.blocked`): lift and reduce this many snapshot
            pairs at a time, memory independent of the number of pairs; the same model as the
            in-memory fit to rounding (the stable fits too, on the reduced pairs). Not with
            ``prune``, ``multistep`` or ``scaling="standard"``. Default: in memory (numpy
            data).
        client : distributed.Client, optional
            Scheduler of a Dask-backed fit (default: Dask's current one). With numpy data and
            ``block_rows``, the blocks are sent to its cluster as Dask arrays and reduced
            there (the same model as the local blocked fit).
        reductions : dict, optional
            A cache of blocked reductions shared by fits on the same ``trajectories`` (the
            same objects), filled and read by a blocked fit: fits that differ only in
            stabilisation, ridge, dependency tolerance or predictor lift the data once (a
            sweep's variants of a basis).

        Returns
        -------
        PQEDMD
            ``self``, fitted.

        Raises
        ------
        ValueError
            On invalid parameters or data (nothing of a previous fit is changed then).
        """
        t_start = time.perf_counter()
        dask_trajs = as_dask_trajectories(trajectories)
        trajs = dask_trajs or trajectory_set(trajectories)
        n, r, dt = trajs[0].n_states, trajs[0].n_inputs, trajs[0].dt
        cfg = check_params(self.get_params(), n, r)
        blocked = block_rows is not None or dask_trajs is not None
        if blocked:
            check_blocked_options(self.get_params(), cfg, block_rows, dask_trajs is not None)
        elif isinstance(trajs, TrajectoryStore):  # the in-memory fit lifts every sample at once
            trajs = as_trajectories(trajs.load())
        if dask_trajs is None:
            trajs = with_mirror_images(trajs, cfg["symmetry"], cfg["trig"])
        functions = dict(self.functions) if self.functions else None
        embedding = build_embedding(
            n, trig=cfg["trig"] or None, trig_mode=self.trig_mode, functions=functions
        )
        n_pairs = sum(t.n_steps for t in trajs)
        alpha_set = self._index_set(embedding, n_pairs, r, cfg)
        replace = self.trig_mode == "replace" and bool(cfg["trig"])
        target_rows = None if replace else state_rows(embedding, n)
        if blocked:
            key = reduction_key(self.get_params(), trajectories, alpha_set, cfg, block_rows)
            lin, keep, basis, c_mat, recovery, scaler, t_range, fit_info = self._blocked_fit(
                trajs, embedding, alpha_set, target_rows, cfg, block_rows, client,
                reductions, key,
            )  # fmt: skip
            n_independent, pruned = int(keep.sum()), np.zeros((0, alpha_set.shape[1]), int)
        else:
            data = lift_training_data(trajs, embedding, cfg["family_obj"], alpha_set, self.scaling)
            lin, keep, n_independent, pruned, fit_info = self._one_step_fit(data, alpha_set, cfg)

            # Stabilisation and refinement keep the observables: C is known now.
            final_mask = np.zeros(alpha_set.shape[0], dtype=bool)
            final_mask[lin.kept] = True
            basis = data.basis.subset(final_mask) if not final_mask.all() else data.basis
            c_mat, recovery = recovery_matrix(
                basis, data.psi_all[:, lin.kept], data.emb, data.states, target_rows
            )
            lin = self._refined_and_stabilized(lin, data, trajs, basis, c_mat, cfg, fit_info)
            scaler, t_range = data.scaler, scaled_range(data.scaler, data.emb)

        # Everything validated and computed: set the fitted state at once.
        final_alpha = alpha_set[lin.kept]
        self.family_ = cfg["family_obj"]
        self.embedding_ = embedding
        self.scaling_ = scaler
        self.basis_ = basis
        self.indices_initial_ = alpha_set
        self.indices_ = final_alpha
        self.dropped_ = {"dependent": alpha_set[~keep], "pruned": pruned}
        self.n_observables_initial_ = int(alpha_set.shape[0])
        self.n_observables_ = int(final_alpha.shape[0])
        self.basis_size_ = {
            "initial": int(alpha_set.shape[0]),
            "independent": n_independent,
            "final": int(final_alpha.shape[0]),
        }
        self.constant_index_ = lin.constant
        self.A_ = lin.a
        self.B_ = lin.b
        self.N_ = np.ascontiguousarray(lin.n, dtype=float)
        self.C_ = c_mat
        self.t_range_ = t_range
        self.recovery_ = recovery
        self.n_states_ = n
        self.n_inputs_ = r
        self.n_embedded_ = embedding.n_outputs
        self.dt_ = float(dt)
        self.n_samples_ = int(n_pairs)
        self.fit_info_ = fit_info
        self.fit_time_ = time.perf_counter() - t_start
        return self

    # -- the steps of fit -----------------------------------------------------------------------

    def _index_set(
        self, embedding: Any, n_pairs: int, r: int, cfg: Mapping[str, Any]
    ) -> np.ndarray:
        """The multi-index set on the embedded variables; its size is checked (against the
        cap and the number of snapshot pairs) before anything is allocated."""
        cap, m = int(self.max_observables), int(embedding.n_outputs)
        custom = None if self.indices is None else check_custom_indices(self.indices, m, cap)
        columns = embedding.state_output_indices
        linear = tuple(sorted(columns[i] for i in cfg["linear_states"]))
        spec = IndexSetSpec(
            m, cfg["p"], cfg["q"], custom, bool(self.full_tensor), self.index_tol, cap, linear
        )
        require_enough_pairs(n_pairs, spec.size(), r, cfg["bilinear"])
        return spec.build()

    def _blocked_fit(
        self,
        trajs: Sequence[Any],
        embedding: Any,
        alpha_set: np.ndarray,
        target_rows: np.ndarray | None,
        cfg: Mapping[str, Any],
        block_rows: int | None,
        client: Any,
        reductions: dict[Any, Any] | None = None,
        reduction_key: Any = None,
    ) -> tuple[Any, ...]:
        """The one-step fit from blocks of lifted pairs, its recovery ``C`` and the
        stabilisation (:mod:`koopman_models.fit.blocked`)."""
        const0 = int(np.flatnonzero(~alpha_set.any(axis=1))[0])
        protected = np.abs(alpha_set).sum(axis=1) == 1
        protected[const0] = True
        qr_args = {
            "protected": protected,
            "tol": float(self.dependency_tol),
            "bilinear_constant": const0 if cfg["bilinear"] else None,
        }
        fac, lifter, e_range, reduced = blocked_factorization(
            trajs, embedding, cfg["family_obj"], alpha_set, self.scaling, qr_args, block_rows,
            client, reductions, reduction_key,
        )  # fmt: skip
        independent = np.flatnonzero(fac.keep)
        fac.project_targets(None, independent)
        lin = solve_on(fac, independent, const0, cfg["alpha"])
        fit_info: dict[str, Any] = {
            "protected_rank": fac.protected_rank,
            "n_protected": int(protected.sum()),
            "dependency_residuals": fac.residuals,
            "blocked": {"block_rows": block_rows, "dask": is_dask_array(trajs[0].states)},
        }
        mask = np.zeros(alpha_set.shape[0], dtype=bool)
        mask[lin.kept] = True
        basis = lifter.basis.subset(mask) if not mask.all() else lifter.basis
        rec = basis.recovery_matrix(to="e")
        if rec is not None:
            rec = np.asarray(rec, dtype=float)
            c_mat = np.ascontiguousarray(rec if target_rows is None else rec[target_rows])
            recovery = "analytic"
        else:
            rows = block_rows or default_block_rows(alpha_set.shape[0])
            c_mat, recovery = (
                blocked_recovery(lifter, lin.kept, trajs, target_rows, rows),
                "projection",
            )
        if cfg["stabilize"] is not None:  # the stable fits on the reduced pairs
            lin = stabilized(
                lin, None, None, None, cfg["stabilize"], self.stabilize_kw, cfg["alpha"],
                fit_info, cfg["bilinear"], reduced=reduced,
            )  # fmt: skip
        t_range = scaled_range(lifter.scaler, e_range)
        return lin, fac.keep, basis, c_mat, recovery, lifter.scaler, t_range, fit_info

    def _one_step_fit(
        self, data: Any, alpha_set: np.ndarray, cfg: Mapping[str, Any]
    ) -> tuple[Any, np.ndarray, int, np.ndarray, dict[str, Any]]:
        """One QR of the lifted data, dependent columns dropped (protected: the constant and the
        order-one elements), the least squares, then pruning if asked.

        Returns ``(fit, keep, n_independent, pruned indices, fit_info)``.
        """
        m = alpha_set.shape[1]
        const0 = int(data.basis.constant_index)
        protected = np.abs(alpha_set).sum(axis=1) == 1
        protected[const0] = True
        bilinear = cfg["bilinear"]
        fac = QRFactorization(
            data.psi_x, data.inputs, protected, float(self.dependency_tol),
            bilinear_constant=const0 if bilinear else None,
        )  # fmt: skip
        independent = np.flatnonzero(fac.keep)
        fac.project_targets(data.psi_y, independent)
        lin = solve_on(fac, independent, const0, cfg["alpha"])
        fit_info: dict[str, Any] = {
            "protected_rank": fac.protected_rank,
            "n_protected": int(protected.sum()),
            "dependency_residuals": fac.residuals,
        }
        fac.release_q()
        pruned = np.zeros((0, m), dtype=np.int64)
        if self.prune is not None:
            lin, pruned = prune_and_refit(
                lin, fac, data.psi_x, data.psi_y, data.inputs, alpha_set, const0,
                self.prune, cfg["alpha"], fit_info,
            )  # fmt: skip
        return lin, fac.keep, int(independent.size), pruned, fit_info

    def _refined_and_stabilized(
        self,
        lin: Any,
        data: Any,
        trajs: Sequence[Any],
        basis: Any,
        c_mat: np.ndarray,
        cfg: Mapping[str, Any],
        fit_info: dict[str, Any],
    ) -> Any:
        """The multi-step refinement and the stabilisation, in their order: a data-aware stable
        fit replaces the least squares, so the refinement follows it (and keeps its bound);
        otherwise the refinement comes first and a data-free stabilisation last."""
        data_aware = cfg["stabilize"] in STABLE_FIT_METHODS
        refine = cfg["multistep"] is not None
        if refine:
            setup = self._multistep_setup(data, trajs, basis, c_mat, cfg, data_aware)
        if refine and not data_aware:
            lin = refined_multistep(lin, data.psi_all, setup, fit_info)
        if cfg["stabilize"] is not None:
            lin = stabilized(
                lin, data.psi_x, data.psi_y, data.inputs, cfg["stabilize"], self.stabilize_kw,
                cfg["alpha"], fit_info, cfg["bilinear"],
            )  # fmt: skip
        if refine and data_aware:
            lin = refined_multistep(lin, data.psi_all, setup, fit_info)
        return lin

    def _multistep_setup(
        self,
        data: Any,
        trajs: Sequence[Any],
        basis: Any,
        c_mat: np.ndarray,
        cfg: Mapping[str, Any],
        data_aware: bool,
    ) -> MultistepSetup:
        """The refinement's problem; a re-lifted predictor accepts it on re-lifted rollouts."""
        replace = self.trig_mode == "replace" and bool(cfg["trig"])
        bound = dict(self.stabilize_kw or {}).get("max_radius", 1.0)
        criterion = None
        if cfg["predictor"] == "relifted":
            box = clipping_box(scaled_range(data.scaler, data.emb), cfg["relift_margin"])
            lifter = StepLifter(data.embedding, data.scaler, basis, box)
            criterion = relifted_criterion(lifter, c_mat, trajs, cfg["trig"])
        return MultistepSetup(
            outputs=data.emb if replace else data.states,
            inputs=data.inputs,
            lengths=[t.n_steps for t in trajs],
            c_mat=c_mat,
            horizon=cfg["multistep"],
            options=cfg["multistep_kw"],
            angle_outputs=[] if replace else cfg["trig"],
            bilinear=cfg["bilinear"],
            max_radius=bound if data_aware and cfg["stabilize"] != "whiten" else None,
            criterion=criterion,
        )

    # -- fitted-state helpers -------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "A_"):
            raise NotFittedError(
                "this PQEDMD is not fitted yet: call fit(trajectories) or PQEDMD.load(path) first"
            )

    # The fitted matrices, read-only (NotFittedError before fit).
    A = _fitted_matrix("A_", "State matrix of the lifted model, ``(d, d)``.")
    B = _fitted_matrix("B_", "Input matrix of the lifted model, ``(d, r)``.")
    N = _fitted_matrix("N_", "Bilinear input matrices ``(r, d, d)``, zeros for linear inputs.")
    C = _fitted_matrix(
        "C_", "Recovery matrix: states ``(n, d)``; embedded variables ``(m, d)`` in replace mode."
    )

    @property
    def replaces_angles_(self) -> bool:
        """Whether ``C`` gives embedded variables that ``predict`` maps back with ``inverse``."""
        self._check_fitted()
        return self.embedding_.trig_mode == "replace" and bool(self.embedding_.angle_indices)

    def _check_states(self, x: Any, name: str) -> np.ndarray:
        arr = as_float_array(x, name)
        if arr.ndim == 0 or arr.shape[-1] != self.n_states_:
            raise ValueError(
                f"{name} must have shape (..., {self.n_states_}) (n_states={self.n_states_}), "
                f"got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
            raise ValueError(f"{name} has a non-finite value at index {bad}")
        return arr

    # -- lifting -------------------------------------------------------------------------------

    def lift(self, x: Any) -> np.ndarray:
        r"""Observables :math:`\Psi(x)`, shape ``(..., d)`` for ``x`` of shape ``(..., n)``."""
        self._check_fitted()
        arr = self._check_states(x, "x")
        t = self.scaling_.transform(self.embedding_.transform(arr))
        return np.asarray(self.basis_(t))

    def lift_jacobian(self, x: Any) -> np.ndarray:
        r"""Jacobian :math:`\partial\Psi/\partial x`, shape ``(..., d, n)``.

        Chain rule :math:`\frac{\partial \Psi}{\partial t}\,\operatorname{diag}(s)\,
        \frac{\partial E}{\partial x}`, with ``s`` the scaling's factor. The model-implied
        linearization at ``(x*, u*)`` is then ``C A J(x*)`` and ``C B`` (append mode).
        """
        self._check_fitted()
        arr = self._check_states(x, "x")
        e = self.embedding_.transform(arr)
        t = self.scaling_.transform(e)
        jb = np.asarray(self.basis_.jacobian(t))  # (..., d, m)
        je = np.asarray(self.embedding_.jacobian(arr))  # (..., m, n)
        scale = np.asarray(self.scaling_.scale_, dtype=float)
        return np.einsum("...dm,m,...mn->...dn", jb, scale, je)

    # -- prediction ----------------------------------------------------------------------------

    def relift_box(self, margin: Any = "model") -> np.ndarray | None:
        """Clipping box ``(2, m)`` of the re-lifted predictor: :attr:`t_range_` widened by
        ``margin`` (default: the model's ``relift_margin``) × its width on each side; None for
        ``margin=None`` (no clipping)."""
        self._check_fitted()
        mu = check_relift_margin(self.relift_margin if margin == "model" else margin)
        # (a non-finite range: an old file in a non-domain scaling, range unknown: no clipping)
        return clipping_box(self.t_range_, mu)

    @single_blas_thread
    def predict(self, x0: Any, inputs: Any, predictor: str | None = None) -> np.ndarray:
        r"""Open-loop rollout, by the lifted or the re-lifted predictor.

        ``"lifted"``: :math:`z_0 = \Psi(x_0)`, :math:`z_{k+1} = A z_k + B u_k + \sum_i u_{k,i}
        N_i z_k`, :math:`\hat x_k = C z_k` (then the embedding inverse in replace mode).
        ``"relifted"``: :math:`\hat x_{k+1} = \operatorname{rec}(C[(A + \sum_i u_{k,i} N_i)
        \Psi(\hat x_k) + B u_k])` with the scaled variables clipped
        (:mod:`koopman_models.predict.relift`;
        bounded by construction when ``relift_margin`` is not None).

        Parameters
        ----------
        x0 : array_like, shape (n,) or (B, n)
        inputs : array_like, shape (T, r) or (T,) for ``r = 1``; batched (B, T, r) or (B, T)
        predictor : {"lifted", "relifted"} or None
            None: the model's ``predictor``.

        Returns
        -------
        ndarray, shape (T+1, n) or (B, T+1, n)
            ``x̂_0 … x̂_T``. A diverging model gives ``inf``/``nan`` entries, returned as they are
            (no exception, no warning): :meth:`score` reports them (``"finite": False``) and
            ``numpy.isfinite(x_hat).all()`` tests them.

        Raises
        ------
        ValueError
            On wrong shapes or non-finite ``x0`` / ``inputs``, or an unknown ``predictor``.
        """
        self._check_fitted()
        how = check_predictor(self.predictor if predictor is None else predictor)
        x0a, u, batched = batched_inputs(self._check_states(x0, "x0"), inputs, self.n_inputs_)
        if how == "relifted":
            lifter = StepLifter(self.embedding_, self.scaling_, self.basis_, self.relift_box())
            xh = relifted_rollout(lifter, x0a, u, self.A_, self.B_, self.N_, self.C_)
            return xh if batched else xh[0]
        xh = linear_rollout(self.lift(x0a), u, self.A_, self.B_, self.C_, self.N_)
        if self.replaces_angles_:
            with np.errstate(over="ignore", invalid="ignore"):
                xh = np.asarray(self.embedding_.inverse(xh, unwrap=True), dtype=float)
                # Put the first sample on the branch of x0 (atan2 returns (-π, π]).
                for i in self.embedding_.angle_indices:
                    shift = np.round((x0a[:, i] - xh[:, 0, i]) / (2 * np.pi))
                    shift = np.where(np.isfinite(shift), shift, 0.0)
                    xh[:, :, i] += (2 * np.pi * shift)[:, None]
        return xh if batched else xh[0]

    # -- evaluation ----------------------------------------------------------------------------

    @single_blas_thread
    def score(self, trajectories: Any) -> dict[str, Any]:
        """Open-loop errors on trajectories (the paper's ε and ε_M), by the model's predictor.

        Each trajectory is predicted from its first state with its recorded inputs; the errors
        run over every state of every sample, ``x_0`` included (see
        :func:`koopman_models.predict.metrics.trajectory_errors`). In replace mode, the replaced
        angles are compared modulo 2π. ``trajectories``: anything
        :func:`koopman_models.data.as_trajectories` accepts, or a ``TrajectoryStore``; predicted
        in batches of ``prediction_batches`` (64 MiB of values; a store read a batch at a time).

        Returns
        -------
        dict
            ``"mean_abs"`` (ε), ``"max_abs"`` (ε_M), ``"rmse"``, ``"per_state_mean"``,
            ``"per_state_max"``, ``"per_state_rmse"``, ``"n_samples"``, ``"finite"`` (False when a
            rollout diverged to inf/nan; the errors are then inf) and ``"per_trajectory"`` (list of
            ``(mean_abs, max_abs)``).
        """
        self._check_fitted()
        trajs = trajectory_set(trajectories)
        # a store's rollouts share n, r and dt: its first one stands for all
        for i, t in enumerate([trajs[0]] if isinstance(trajs, TrajectoryStore) else trajs):
            if t.n_states != self.n_states_ or t.n_inputs != self.n_inputs_:
                raise ValueError(
                    f"trajectory {i} has {t.n_states} states and {t.n_inputs} inputs; the model "
                    f"has {self.n_states_} and {self.n_inputs_}"
                )
            if not math.isclose(t.dt, self.dt_, rel_tol=1e-9, abs_tol=0.0):
                raise ValueError(
                    f"trajectory {i} has dt={t.dt} s, the model was fitted with dt={self.dt_} s"
                )
        angles = list(self.embedding_.angle_indices) if self.replaces_angles_ else []
        totals = ErrorTotals(angles)
        per_trajectory = []
        for states, preds in prediction_batches(self, trajs):
            totals.add(np.concatenate(states, axis=0), np.concatenate(preds, axis=0))
            for x, p in zip(states, preds, strict=True):
                e = trajectory_errors(x, p, angle_states=angles)
                per_trajectory.append((float(e["mean_abs"]), float(e["max_abs"])))
        res = totals.result()
        res["per_trajectory"] = per_trajectory
        return res

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A`` without the constant mode, by decreasing modulus."""
        self._check_fitted()
        return eigenvalues(self.A_, constant_index=self.constant_index_)

    def spectral_radius(self) -> float:
        """Spectral radius of ``A`` without the constant mode."""
        self._check_fitted()
        return float(spectral_radius(self.A_, constant_index=self.constant_index_))

    def to_statespace(self, x_op: Any = None, u_op: Any = None) -> Any:
        r"""The lifted model at an operating point as ``control.StateSpace(A, B, C, 0, dt)``.

        Linear model: ``A`` and ``B``. Bilinear model (see
        :func:`koopman_models.predict.statespace.operating_point_matrices`): state matrix
        :math:`A + \sum_i u_{op,i} N_i` (``u_op`` default 0) and input matrix
        :math:`B + \sum_i N_i z_{op}`, :math:`z_{op} = \Psi(x_{op})` (``x_op`` default: the
        input matrix is ``B``): the exact derivative of one lifted step
        :math:`z^+ = A z + B u + \sum_i u_i N_i z` in ``u`` at ``z_op``, and in ``z`` at ``u_op``.
        The state is ``z``; the output is ``C z`` (the states, or the embedded variables in
        replace mode). Simulate from ``x0`` with initial state ``model.lift(x0)``.
        """
        import control

        a_op, b_op = self.operating_point(x_op, u_op)
        d_mat = np.zeros((self.C_.shape[0], self.n_inputs_))
        return control.ss(a_op, b_op, self.C_, d_mat, self.dt_)

    def operating_point(self, x_op: Any = None, u_op: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(A + Σ u_op,i N_i, B + Σ_i N_i Ψ(x_op))`` as arrays (see :meth:`to_statespace`)."""
        self._check_fitted()
        z_op = None if x_op is None else self.lift(self._check_states(x_op, "x_op"))
        return operating_point_matrices(self.A_, self.B_, self.N_, z_op, u_op)

    # -- state and persistence ------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        """The fitted state: ``{"config": {...JSON-able...}, "arrays": {...}}``.

        See :mod:`koopman_models.io.model_state`; :meth:`from_state` rebuilds the model from it.
        """
        self._check_fitted()
        return model_state(self)

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> PQEDMD:
        """A fitted model from a state dict of :meth:`get_state` (no refit).

        Raises
        ------
        KeyError, TypeError, ValueError
            When the state cannot be rebuilt.
        """
        params = dict(state["config"]["params"])
        params["functions"] = None
        model = cls(**params)
        restore_state(model, dict(state))
        model.fit_info_ = {}
        return model

    def save(self, path: str | Path) -> Path:
        """Save to a versioned ``.npz`` (no pickle, atomic), see :mod:`koopman_models.io.files`.

        Raises
        ------
        ValueError
            If the configuration is not JSON-serialisable (e.g. a callable embedding).
        """
        return write_state(self.get_state(), path)

    @classmethod
    def load(cls, path: str | Path) -> PQEDMD:
        """Load a model saved by :meth:`save`; raises ValueError on a corrupt or foreign file.

        A loaded model has ``fit_info_ == {"loaded_from": path}``.
        """
        state = read_state(path)
        try:
            model = cls.from_state(state)
        except (KeyError, TypeError, ValueError) as exc:
            problem = f"cannot rebuild the model ({type(exc).__name__}: {exc})"
            raise invalid_file(path, problem) from exc
        model.fit_info_ = {"loaded_from": str(path)}
        return model
