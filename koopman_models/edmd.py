r"""p-q-EDMD with inputs: the estimator :class:`PQEDMD`.

Pipeline (every step fitted on the training data and stored in the model):

.. math::

    x \;\xrightarrow{\ E\ }\; e = E(x) \in \mathbb R^m \;\xrightarrow{\ S\ }\;
    t = s \odot e + o \;\xrightarrow{\ \Psi\ }\;
    \Psi(t) = \Big[\prod_{j=1}^m \pi_{\alpha_j}(t_j)\Big]_{\alpha \in \mathcal A} \in \mathbb R^d

with :math:`E` the (trigonometric / function) embedding, :math:`S` the affine scaling into the
family's domain and :math:`\mathcal A` the p-q index set
:math:`\{\alpha : \|\alpha\|_q < p\}` (or the
full tensor set :math:`\alpha_j \le p`) of the ``m`` embedded variables. The linear predictor is

.. math::

    z_{k+1} = A z_k + B u_k, \qquad z_0 = \Psi(x_0), \qquad \hat x_k = C z_k .

Fit (eq. 6, solved stably; one QR per fit)
    ``[A B]`` minimises :math:`\sum_i \|\Psi(y_i) - A\Psi(x_i) - B u_i\|^2 + \alpha \|[A\,B]\|_F^2`
    over the snapshot pairs inside each trajectory. The regressors
    :math:`M = [\Psi(X)\;U]` (unit-normalised columns, protected observables first) get one
    Householder QR, :math:`M = QR` (``scipy.linalg.qr``); every least-squares problem of the fit
    (after dropping dependent columns, after pruning, with the Tikhonov rows
    :math:`\sqrt{\alpha} I` appended) is then the equivalent small problem
    :math:`\min\|R_S W - Q^\top\Psi(Y)\|`, solved by a second (small) QR and a triangular solve,
    or by ``scipy.linalg.lstsq`` (``gelsy``, rank-revealing) when the inputs themselves are
    dependent on the observables. Never the normal equations. The constant's row is then set to
    exactly :math:`e_0^\top` (``ψ_0(y) = ψ_0(x)`` identically).

Dependent observables (see :func:`independent_columns`)
    Trigonometric embeddings make columns of :math:`\Psi(X)` exactly dependent
    (:math:`\cos^2 + \sin^2 = 1` times anything). In the QR above, :math:`|R_{kk}|` is the
    distance of unit column ``k`` to the span of the columns before it; a non-protected
    observable with :math:`|R_{kk}| \le` ``dependency_tol`` (default 1e-6, relative to the
    column's norm) is dropped. The constant and the order-one elements come first and always stay;
    the others are scanned in the graded order of the index set, so that of a dependent group the
    lower-degree members are kept. The dropped multi-indices are in ``dropped_["dependent"]``;
    the fit uses the independent subset only. (A column-pivoted QR would choose by column norm
    instead, and costs a second pass over the samples: measured 2-4x slower than ``geqrf`` at
    d = 331 - 903 on 1110 samples.)

Pruning (``prune="robust" | "paper"``)
    After the fit, the per-observable one-step errors of :mod:`koopman_models.pruning` (eq. 11 or
    its robust variant), the threshold of eq. (12) and the mask of eq. (13); the dropped indices go
    to ``dropped_["pruned"]`` and the model is refitted once on the kept observables (no iteration:
    the paper prunes once, and a second pass would move the threshold again).

Stabilisation (``stabilize=``)
    The plain fit of a trig basis has spurious modes of modulus 1.1-2 even after the exact
    dependencies are gone (near-dependencies the data barely excite), and long open-loop rollouts
    explode. ``stabilize="clip"`` replaces the final least squares by
    :func:`koopman_models.stability.stable_fit` (see there); ``"schur_clip"`` / ``"reflect"``
    post-process ``A`` without the data. With pruning, the pruning errors come from the plain
    fit and the stabilisation applies to the refit on the kept observables.

State recovery ``C``
    Analytic when the constant and every order-one element are in the basis (always, except for
    the p-q set with ``p = 1``): ``basis.recovery_matrix()`` maps :math:`\Psi \to t` exactly (from
    :math:`\pi_1(t) = c_0 + c_1 t`), the inverse scaling maps :math:`t \to e`, and the rows of the
    states are taken (``recovery_ == "analytic"``). Otherwise the least-squares projection of
    eq. (8), :math:`C = X\,\Psi(X)^+`, by ``lstsq`` over all training states
    (``recovery_ == "projection"``). With ``trig_mode="replace"`` the angles are not embedded
    variables: ``C`` then returns the embedded variables ``e`` (``C.shape[0] == m``), and
    :meth:`PQEDMD.predict` applies the embedding's inverse (``atan2`` and unwrapping in time, the
    first sample on the branch of ``x0``).

Scaling
    ``scaling="domain"`` (default) maps the training range of every embedded variable onto the
    family's domain (``[-1, 1]`` for the finite-interval families; see
    :class:`koopman_models.basis.AffineScaling` for the infinite ones), ``"standard"`` standardises
    (zero mean, unit variance), ``"none"`` uses the raw variables. The fitted scale and offset are
    stored in ``scaling_`` and saved with the model.
"""

from __future__ import annotations

import inspect
import math
import numbers
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from koopman_models._blas import single_blas_thread
from koopman_models.data import as_trajectories
from koopman_models.metrics import trajectory_errors

__all__ = [
    "DEFAULT_DEPENDENCY_TOL",
    "DEFAULT_MAX_OBSERVABLES",
    "PQEDMD",
    "NotFittedError",
    "independent_columns",
]

#: Relative tolerance of the dependency test: an observable is dropped when its distance to the
#: span of the observables before it (protected first, then graded order) is at most this
#: fraction of its norm. Exact dependencies (cos² + sin² = 1 times anything) leave 2e-16 - 1e-13;
#: above them comes a continuum (1e-10, 5e-10, 8e-8, 2e-7, ...) of columns that the data make
#: nearly dependent, whose least-squares coefficients are amplified by the inverse residual.
#: Measured (plain fit, trig Legendre/Laguerre p-q bases, (p, q) in {(3, 1.1), (4, 0.7),
#: (4, 0.9), (5, 0.7)}) on the 5 excited training rollouts of ``tests/_pendulum_data.py``
#: (``make_dataset(0)``): tol 1e-10 -> spectral radius 3.5-250, every rollout diverges; 1e-8 ->
#: 1.003-1.036, one basis diverges on 3x rollouts and results change with the BLAS thread count;
#: 1e-6 -> 1.003-1.011, validation ε 0.048-0.054, 3x-rollout ε 0.78-1.03, identical across
#: families and thread counts. On other excitations (``tests/test_edmd.pendulum_data(5)``) 1e-6
#: still lowers the radius (2.5-3.8 -> 1.12-1.31) but the plain fits remain unstable: dropping
#: dependent columns is no stabiliser (use ``stabilize=``). Information below 1e-6 of a column's
#: norm is far below the data's own accuracy (integration error, encoder noise on the rig).
DEFAULT_DEPENDENCY_TOL: float = 1e-6

#: Largest basis accepted by default (refused before any allocation).
DEFAULT_MAX_OBSERVABLES: int = 5000

#: Relative size of R's smallest diagonal below which the fast QR solve falls back to gelsy.
_RANK_EPS: float = 1e-13

_PRUNE_VARIANTS = ("paper", "robust")
#: ``stabilize=`` values routed to :func:`koopman_models.stability.stable_fit` (data-aware fit).
_STABLE_FIT_METHODS = ("clip", "norm", "none")
#: ``stabilize=`` values routed to :func:`koopman_models.stability.stabilize` (data-free, on A).
_STABILIZE_METHODS = ("schur_clip", "reflect")
_SCALING_MODES = ("domain", "standard", "none")
_TRIG_MODES = ("append", "replace")


class NotFittedError(ValueError, AttributeError):
    """Raised when a model is used before :meth:`PQEDMD.fit` (or :meth:`PQEDMD.load`)."""


# ----------------------------------------------------------------------------------------------
# numerical kernels
# ----------------------------------------------------------------------------------------------


class _Factorization:
    r"""One Householder QR of the unit-normalised regressors, reused for every solve of a fit.

    Columns of :math:`M = [\Psi_P(X)\;\Psi_R(X)\;U] \operatorname{diag}(1/\|m_j\|)`, in this
    order: the protected observables (constant and order-one), the others in the index set's
    (graded) order, then the inputs. :math:`M = QR` (``scipy.linalg.qr``, economic). Because
    :math:`|R_{kk}|` is the distance of unit column ``k`` to the span of the columns before it,
    observable ``k`` is *dependent* when :math:`|R_{kk}| \le \text{tol}`: the fit keeps, in
    graded order, every observable that adds a direction of relative size above ``tol`` to the
    ones already kept (lower degrees are preferred over higher ones), and the protected block
    always. A least-squares problem on any subset ``S`` of the columns reduces exactly to the
    small problem :math:`\min \|R_S W - Q^\top Y\|` (``M_S = Q R_S``), so the solve after the
    dependency test, and the refit after pruning, cost no further pass over the samples.
    """

    def __init__(self, psi_x: np.ndarray, u: np.ndarray, protected: np.ndarray, tol: float) -> None:
        d = psi_x.shape[1]
        r = u.shape[1]
        prot = np.flatnonzero(protected)
        rest = np.flatnonzero(~protected)
        self.d, self.r = d, r
        self.order = np.concatenate([prot, rest])  # column of M -> observable
        self.pos = np.empty(d, dtype=np.int64)  # observable -> column of M
        self.pos[self.order] = np.arange(d)
        m_mat = np.concatenate([psi_x[:, self.order], u], axis=1)
        norms = np.linalg.norm(m_mat, axis=0)
        self.norms = np.where(norms > 0, norms, 1.0)
        m_mat /= self.norms
        self.q, self.r_fac = scipy.linalg.qr(m_mat, mode="economic", check_finite=False)
        diag = np.abs(np.diag(self.r_fac))
        self.residuals = np.zeros(d)
        self.residuals[self.order] = diag[:d]
        keep = np.asarray(protected, dtype=bool).copy()
        keep[rest] = diag[prot.size : d] > tol
        self.keep = keep
        self.protected_rank = int(np.sum(diag[: prot.size] > tol))
        self._qty: np.ndarray | None = None
        self._targets: np.ndarray | None = None

    def project_targets(self, psi_y: np.ndarray, targets: np.ndarray) -> None:
        r"""Store :math:`Q^\top \Psi_T(Y)` for the target observables ``targets`` (sorted)."""
        self._targets = targets
        self._qty = self.q.T @ psi_y[:, targets]

    def solve(self, subset: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the least squares on the observables ``subset`` (sorted positions)."""
        assert self._qty is not None and self._targets is not None
        k = subset.size
        cols = np.concatenate([np.sort(self.pos[subset]), self.d + np.arange(self.r)])
        r_s = self.r_fac[:, cols] * self.norms[cols]  # back to the unnormalised coefficients
        rhs = self._qty[:, np.searchsorted(self._targets, subset)]
        if alpha > 0:
            r_s = np.concatenate([r_s, math.sqrt(alpha) * np.eye(cols.size)], axis=0)
            rhs = np.concatenate([rhs, np.zeros((cols.size, k))], axis=0)
        if alpha == 0 and cols.size == self.r_fac.shape[1]:
            tri = r_s  # every column kept: R_S is already triangular
            rhs2 = rhs
        else:
            q2, tri = scipy.linalg.qr(r_s, mode="economic", check_finite=False)
            rhs2 = q2.T @ rhs
        diag = np.abs(np.diag(tri))
        if diag.size and diag.min() > _RANK_EPS * diag.max():
            w = scipy.linalg.solve_triangular(tri, rhs2, check_finite=False)
        else:
            # Inputs (or the protected block) dependent on the rest: rank-revealing solver on
            # the small, equivalent problem.
            w, *_ = scipy.linalg.lstsq(r_s, rhs, lapack_driver="gelsy", check_finite=False)
        # Rows of w follow the columns of M; reorder the observables to the subset's order.
        rows = np.searchsorted(cols[:k], self.pos[subset])
        a = np.ascontiguousarray(w[rows].T)
        b = np.ascontiguousarray(w[k:].T)
        return a, b


def independent_columns(
    psi: np.ndarray, protected: np.ndarray, tol: float = DEFAULT_DEPENDENCY_TOL
) -> tuple[np.ndarray, dict[str, Any]]:
    r"""Select numerically independent columns of ``psi``, always keeping the protected ones.

    Parameters
    ----------
    psi : ndarray, shape (N, d)
        Observables at the samples (``N >= d``).
    protected : ndarray of bool, shape (d,)
        Columns kept whatever happens (the constant and the order-one elements).
    tol : float
        Relative tolerance: with :math:`\tilde\psi_k = \psi_k / \|\psi_k\|`, non-protected
        column ``k`` is dropped when :math:`\operatorname{dist}(\tilde\psi_k,
        \operatorname{span}\{\text{protected}, \tilde\psi_j : j < k\}) \le \text{tol}`.

    Returns
    -------
    keep : ndarray of bool, shape (d,)
    info : dict
        ``"protected_rank"`` (numerical rank of the protected block) and ``"residuals"``
        (:math:`|R_{kk}|` of every column, i.e. its relative distance to the columns before it).

    Notes
    -----
    One Householder QR of the unit-normalised columns, protected first, the others in their
    given order (see :class:`_Factorization`); a column whose :math:`|R_{kk}|` is at most
    ``tol`` is in the span of earlier columns up to ``tol`` and, as every earlier dropped column
    is itself in the span of the kept ones, of the kept ones up to about ``tol``.
    """
    psi = np.asarray(psi, dtype=float)
    fac = _Factorization(psi, np.zeros((psi.shape[0], 0)), protected, tol)
    return fac.keep, {"protected_rank": fac.protected_rank, "residuals": fac.residuals}


def _pin_constant(a: np.ndarray, b: np.ndarray, constant_index: int | None) -> None:
    """ψ_0(y) = ψ_0(x) identically: set the constant's row (LS gives e_0 up to rounding, or a
    row shrunk by the Tikhonov term, which must not leak into the constant's dynamics)."""
    if constant_index is not None:
        a[constant_index] = 0.0
        a[constant_index, constant_index] = 1.0
        b[constant_index] = 0.0


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _is_int(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, numbers.Integral):
        return True
    return isinstance(value, numbers.Real) and float(value).is_integer()


def _as_float_array(value: Any, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array ({exc})") from exc


class PQEDMD:
    r"""p-q-EDMD linear predictor with inputs, orthogonal-polynomial observables and embeddings.

    Parameters
    ----------
    family : str, default "legendre"
        Univariate family: "hermite", "legendre", "laguerre", "chebyshev_t", "chebyshev_u",
        "gegenbauer", "jacobi" (see :func:`koopman_models.polynomials.get_family`).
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
    functions : dict, optional
        Extra named function embeddings ``{name: (state_index, function)}``, appended as
        variables; ``function`` is a name of
        :data:`koopman_models.embeddings.FUNCTION_REGISTRY` (savable) or a callable (not savable).
    scaling : {"domain", "standard", "none"}, default "domain"
        Affine scaling of the embedded variables, fitted on the training data.
    alpha : float, default 0.0
        Tikhonov regularisation of ``[A B]`` (augmented least squares).
    prune : {None, "robust", "paper"}, default None
        Polynomial-accuracy pruning (eqs. 11-13) with the given error variant, then one refit.
    stabilize : {None, "clip", "norm", "none", "schur_clip", "reflect"}, default None
        Stabilisation of the final fit. ``"clip"`` / ``"norm"`` / ``"none"``: the final least
        squares is replaced by :func:`koopman_models.stability.stable_fit` (whitened, truncated
        least squares; ``"clip"`` then clips the unstable Schur modes, ``"norm"`` bounds the
        spectral norm, ``"none"`` only whitens); ``"schur_clip"`` / ``"reflect"``: the fitted ``A``
        goes through the data-free :func:`koopman_models.stability.stabilize`. Diagnostics of
        ``stable_fit`` are in ``fit_info_["stability"]``.
    stabilize_kw : dict, optional
        Keyword arguments of the stabilisation (e.g. ``max_radius``, ``margin``, ``rtol``).
    dependency_tol : float, default 1e-6
        Relative tolerance of the dependent-column test (see :func:`independent_columns`);
        ``0`` disables dropping (only exactly zero residuals are dropped then).
    max_observables : int, default 5000
        Refuse larger index sets (checked with the size formula before anything is allocated).
    index_tol : float, default 1e-9
        Boundary tolerance of the p-q membership rule
        (see :func:`koopman_models.indices.pq_indices`).

    Attributes
    ----------
    A_, B_, C_ : ndarray
        The predictor (also the properties ``A``, ``B``, ``C``); shapes ``(d, d)``, ``(d, r)``,
        ``(n, d)`` (``(m, d)`` with ``trig_mode="replace"``).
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
        functions: Mapping[str, tuple[int, str | Callable[[np.ndarray], np.ndarray]]] | None = None,
        scaling: str = "domain",
        alpha: float = 0.0,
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
        self.functions = functions
        self.scaling = scaling
        self.alpha = alpha
        self.prune = prune
        self.stabilize = stabilize
        self.stabilize_kw = stabilize_kw
        self.dependency_tol = dependency_tol
        self.max_observables = max_observables
        self.index_tol = index_tol

    # -- sklearn-style parameters ------------------------------------------------------------

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [name for name in sig.parameters if name != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters as a dict (``deep`` is accepted for sklearn compatibility)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> PQEDMD:
        """Set constructor parameters; the fitted state is left as it is until the next fit."""
        valid = set(self._param_names())
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"invalid parameter {key!r} for PQEDMD; valid: {sorted(valid)}")
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        defaults = {
            k: v.default
            for k, v in inspect.signature(type(self).__init__).parameters.items()
            if k != "self"
        }
        args = [
            f"{k}={getattr(self, k)!r}"
            for k in self._param_names()
            if not _same(getattr(self, k), defaults[k])
        ]
        return f"PQEDMD({', '.join(args)})"

    # -- validation ----------------------------------------------------------------------------

    def _checked_params(self, n_states: int) -> dict[str, Any]:
        """Validate the constructor parameters against a state dimension; raise ValueError."""
        from koopman_models.polynomials import get_family

        out: dict[str, Any] = {}
        if not isinstance(self.family, str):
            raise ValueError(f"family must be a string, got {self.family!r}")
        if self.family_params is not None and not isinstance(self.family_params, Mapping):
            raise ValueError(f"family_params must be a dict, got {self.family_params!r}")
        fp = {} if self.family_params is None else dict(self.family_params)
        try:
            out["family_obj"] = get_family(self.family, **fp)
        except TypeError as exc:
            raise ValueError(f"invalid family_params {fp!r} for {self.family!r}: {exc}") from exc
        out["family"] = out["family_obj"].name
        out["family_params"] = fp
        if not isinstance(self.p, numbers.Real) or isinstance(self.p, bool):
            raise ValueError(f"p must be a number >= 1, got {self.p!r}")
        if not math.isfinite(float(self.p)) or self.p < 1:
            raise ValueError(f"p must be >= 1, got {self.p!r}")
        if self.full_tensor and not _is_int(self.p):
            raise ValueError(f"p must be an integer for the full tensor set, got {self.p!r}")
        out["p"] = int(self.p) if _is_int(self.p) else float(self.p)
        if not self.full_tensor:
            if not isinstance(self.q, numbers.Real) or isinstance(self.q, bool):
                raise ValueError(f"q must be a positive number, got {self.q!r}")
            if not (math.isfinite(float(self.q)) and self.q > 0):
                raise ValueError(f"q must be > 0 and finite, got {self.q!r}")
        out["q"] = float(self.q)
        if self.trig_mode not in _TRIG_MODES:
            raise ValueError(f"trig_mode must be one of {_TRIG_MODES}, got {self.trig_mode!r}")
        trig: list[int] = []
        if self.trig is not None:
            raw = [self.trig] if np.isscalar(self.trig) else list(self.trig)
            for i in raw:
                if not _is_int(i):
                    raise ValueError(f"trig indices must be integers, got {i!r}")
                if not 0 <= int(i) < n_states:
                    raise ValueError(
                        f"trig index {int(i)} is outside the state (valid: 0 .. {n_states - 1})"
                    )
                trig.append(int(i))
            if len(set(trig)) != len(trig):
                raise ValueError(f"trig indices repeat: {trig}")
        out["trig"] = trig
        if self.functions is not None and not isinstance(self.functions, Mapping):
            raise ValueError(
                "functions must be a dict {name: (state_index, function)}, function being a "
                "registry name of koopman_models.embeddings or a callable"
            )
        if self.scaling not in _SCALING_MODES:
            raise ValueError(f"scaling must be one of {_SCALING_MODES}, got {self.scaling!r}")
        alpha = float(self.alpha) if isinstance(self.alpha, numbers.Real) else float("nan")
        if not (math.isfinite(alpha) and alpha >= 0):
            raise ValueError(f"alpha must be a finite number >= 0, got {self.alpha!r}")
        out["alpha"] = alpha
        if self.prune is not None and self.prune not in _PRUNE_VARIANTS:
            raise ValueError(f"prune must be None or one of {_PRUNE_VARIANTS}, got {self.prune!r}")
        methods = _STABLE_FIT_METHODS + _STABILIZE_METHODS
        if self.stabilize is not None and self.stabilize not in methods:
            raise ValueError(f"stabilize must be None or one of {methods}, got {self.stabilize!r}")
        if self.stabilize_kw is not None and not isinstance(self.stabilize_kw, Mapping):
            raise ValueError(f"stabilize_kw must be a dict, got {self.stabilize_kw!r}")
        tol = self.dependency_tol
        if not (isinstance(tol, numbers.Real) and 0 <= tol < 1):
            raise ValueError(f"dependency_tol must be in [0, 1), got {tol!r}")
        if not (_is_int(self.max_observables) and self.max_observables >= 1):
            raise ValueError(
                f"max_observables must be a positive integer, got {self.max_observables!r}"
            )
        return out

    # -- fit -----------------------------------------------------------------------------------

    @single_blas_thread
    def fit(self, trajectories: Any, y: None = None) -> PQEDMD:
        """Fit the predictor on training trajectories.

        Parameters
        ----------
        trajectories : Trajectory, (states, inputs[, dt]) tuple, or a list of them
            Snapshot pairs are taken inside each trajectory only.
        y : None
            Ignored (sklearn convention).

        Returns
        -------
        PQEDMD
            ``self``, fitted.

        Raises
        ------
        ValueError
            On invalid parameters or data (nothing of a previous fit is changed then).
        """
        from koopman_models import basis as basis_mod
        from koopman_models import embeddings, indices

        t_start = time.perf_counter()
        trajs = as_trajectories(trajectories)
        n, r, dt = trajs[0].n_states, trajs[0].n_inputs, trajs[0].dt
        cfg = self._checked_params(n)
        family = cfg["family_obj"]
        embedding = embeddings.build_embedding(
            n,
            trig=cfg["trig"] or None,
            trig_mode=self.trig_mode,
            functions=dict(self.functions) if self.functions else None,
        )
        m = embedding.n_outputs

        # Size of the basis before anything is allocated.
        cap = int(self.max_observables)
        if self.indices is not None:
            custom = _checked_indices(self.indices, m, cap)
            d0 = custom.shape[0]
        elif self.full_tensor:
            d0 = (cfg["p"] + 1) ** m
        else:
            # Exact up to 1000x the cap (the message states the size); beyond, counting stops.
            d0 = indices.count_pq_indices(
                m, cfg["p"], cfg["q"], tol=self.index_tol, limit=1000 * cap
            )
        if d0 > cap:
            kind = "full tensor" if self.full_tensor else "p-q"
            size = str(d0) if self.full_tensor or d0 <= 1000 * cap else f"more than {1000 * cap}"
            raise ValueError(
                f"the {kind} basis of {m} embedded variables with p={cfg['p']}"
                + ("" if self.full_tensor else f", q={cfg['q']}")
                + f" has {size} observables, more than max_observables={cap}"
            )
        n_pairs = sum(t.n_steps for t in trajs)
        if n_pairs < d0 + r:
            raise ValueError(
                f"too few snapshot pairs for the basis: {n_pairs} pairs, need at least "
                f"d + r = {d0} + {r} = {d0 + r}"
            )
        if self.indices is not None:
            alpha_set = custom
        elif self.full_tensor:
            alpha_set = indices.full_tensor_indices(m, cfg["p"], max_size=cap)
        else:
            alpha_set = indices.pq_indices(m, cfg["p"], cfg["q"], tol=self.index_tol, max_size=cap)
        alpha_set = np.asarray(alpha_set, dtype=np.int64)

        # Ψ of every state once; X and Y rows are slices of it (no second evaluation).
        states = np.concatenate([t.states for t in trajs], axis=0)
        inputs = np.concatenate([t.inputs for t in trajs], axis=0)
        starts = np.cumsum([0] + [t.n_steps + 1 for t in trajs[:-1]])
        x_rows = np.concatenate(
            [s + np.arange(t.n_steps) for s, t in zip(starts, trajs, strict=True)]
        )
        emb = embedding.transform(states)
        if not np.all(np.isfinite(emb)):
            raise ValueError("the embedding produced non-finite values on the training states")
        scaler = basis_mod.AffineScaling.for_family(family, mode=self.scaling).fit(emb)
        t_all = scaler.transform(emb)
        full_basis = basis_mod.PolynomialBasis(family, alpha_set, scaler)
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below
            psi_all = full_basis(t_all)
        if not np.all(np.isfinite(psi_all)):
            raise ValueError(
                "the basis produced non-finite values on the training data (overflow of a "
                "high-degree polynomial?); use a scaling or a smaller p"
            )
        psi_x = psi_all[x_rows]
        psi_y = psi_all[x_rows + 1]

        const0 = int(full_basis.constant_index)
        order1 = np.abs(alpha_set).sum(axis=1) == 1
        protected = order1.copy()
        protected[const0] = True

        fac = _Factorization(psi_x, inputs, protected, float(self.dependency_tol))
        keep = fac.keep
        dependent = alpha_set[~keep]
        idx_kept = np.flatnonzero(keep)
        d1 = int(idx_kept.size)
        const = int(np.searchsorted(idx_kept, const0))
        fac.project_targets(psi_y, idx_kept)
        a_mat, b_mat = fac.solve(idx_kept, cfg["alpha"])
        _pin_constant(a_mat, b_mat, const)
        fit_info: dict[str, Any] = {
            "protected_rank": fac.protected_rank,
            "n_protected": int(protected.sum()),
            "dependency_residuals": fac.residuals,
        }
        del fac.q  # the N x d factor is not needed any more (the small R and Q^T Y are)

        pruned = np.zeros((0, m), dtype=np.int64)
        if self.prune is not None:
            from koopman_models import pruning

            px, py = psi_x[:, idx_kept], psi_y[:, idx_kept]
            errors = pruning.accuracy_errors(px, py, inputs, a_mat, b_mat, variant=self.prune)
            prot_k = order1[idx_kept]
            mask = pruning.prune_mask(errors, prot_k, constant_index=const)
            fit_info["pruning_errors"] = errors
            fit_info["pruning_threshold"] = pruning.pruning_threshold(errors, prot_k)
            if not mask.all():
                pruned = alpha_set[idx_kept[~mask]]
                idx_kept = idx_kept[mask]
                const = int(np.searchsorted(idx_kept, const0))
                a_mat, b_mat = fac.solve(idx_kept, cfg["alpha"])
                _pin_constant(a_mat, b_mat, const)

        if self.stabilize is not None:
            from koopman_models import stability

            kw = dict(self.stabilize_kw or {})
            kw.pop("return_info", None)
            try:
                if self.stabilize in _STABLE_FIT_METHODS:
                    # Data-aware: replaces the final least squares (whitened coordinates).
                    a_mat, b_mat, st_info = stability.stable_fit(
                        psi_x[:, idx_kept],
                        psi_y[:, idx_kept],
                        inputs,
                        method=self.stabilize,
                        alpha=cfg["alpha"],
                        constant_index=const,
                        return_info=True,
                        **kw,
                    )
                    fit_info["stability"] = st_info
                else:  # data-free Schur clipping / reflection of the fitted A
                    method = "clip" if self.stabilize == "schur_clip" else "reflect"
                    a_mat = stability.stabilize(
                        a_mat, b_mat, method=method, constant_index=const, **kw
                    )
            except TypeError as exc:
                raise ValueError(f"invalid stabilize_kw {kw!r}: {exc}") from exc
            a_mat = np.ascontiguousarray(a_mat, dtype=float)
            b_mat = np.ascontiguousarray(b_mat, dtype=float)

        final_mask = np.zeros(alpha_set.shape[0], dtype=bool)
        final_mask[idx_kept] = True
        basis = full_basis.subset(final_mask) if not final_mask.all() else full_basis
        final_alpha = alpha_set[idx_kept]

        # State recovery.
        replace = self.trig_mode == "replace" and bool(cfg["trig"])
        target_rows = None if replace else _state_rows(embedding, n)
        c_mat, recovery = self._recovery(basis, psi_all[:, idx_kept], emb, states, target_rows)

        # Everything validated and computed: set the fitted state at once.
        self.family_ = family
        self.embedding_ = embedding
        self.scaling_ = scaler
        self.basis_ = basis
        self.indices_initial_ = alpha_set
        self.indices_ = final_alpha
        self.dropped_ = {"dependent": dependent, "pruned": pruned}
        self.n_observables_initial_ = int(alpha_set.shape[0])
        self.n_observables_ = int(final_alpha.shape[0])
        self.basis_size_ = {
            "initial": int(alpha_set.shape[0]),
            "independent": d1,
            "final": int(final_alpha.shape[0]),
        }
        self.constant_index_ = const
        self.A_ = a_mat
        self.B_ = b_mat
        self.C_ = c_mat
        self.recovery_ = recovery
        self.n_states_ = n
        self.n_inputs_ = r
        self.n_embedded_ = m
        self.dt_ = float(dt)
        self.n_samples_ = int(n_pairs)
        self.fit_info_ = fit_info
        self.fit_time_ = time.perf_counter() - t_start
        return self

    @staticmethod
    def _recovery(
        basis: Any,
        psi: np.ndarray,
        emb: np.ndarray,
        states: np.ndarray,
        target_rows: np.ndarray | None,
    ) -> tuple[np.ndarray, str]:
        """``C`` (to the states, or to the embedded variables when target_rows is None)."""
        # Exact: e_j = (ψ_{e_j} - c0 ψ_0) / (c1 s_j) - o_j / s_j, from π_1(t) = c0 + c1 t.
        rec = basis.recovery_matrix(to="e")
        if rec is not None:
            rec = np.asarray(rec, dtype=float)
            c_mat = rec if target_rows is None else rec[target_rows]
            return np.ascontiguousarray(c_mat), "analytic"
        # Eq. (8): C = X Ψ(X)^+ as a least-squares problem over all training states.
        target = emb if target_rows is None else states
        w, *_ = scipy.linalg.lstsq(psi, target, lapack_driver="gelsy", check_finite=False)
        return np.ascontiguousarray(w.T), "projection"

    # -- fitted-state helpers -------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "A_"):
            raise NotFittedError(
                "this PQEDMD is not fitted yet: call fit(trajectories) or PQEDMD.load(path) first"
            )

    @property
    def A(self) -> np.ndarray:
        """State matrix of the lifted model, ``(d, d)``."""
        self._check_fitted()
        return self.A_

    @property
    def B(self) -> np.ndarray:
        """Input matrix of the lifted model, ``(d, r)``."""
        self._check_fitted()
        return self.B_

    @property
    def C(self) -> np.ndarray:
        """Recovery matrix: states ``(n, d)``, or embedded variables ``(m, d)`` in replace mode."""
        self._check_fitted()
        return self.C_

    @property
    def replaces_angles_(self) -> bool:
        """Whether ``C`` gives embedded variables that ``predict`` maps back with ``inverse``."""
        self._check_fitted()
        return self.embedding_.trig_mode == "replace" and bool(self.embedding_.angle_indices)

    def _check_states(self, x: Any, name: str) -> np.ndarray:
        arr = _as_float_array(x, name)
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

    @single_blas_thread
    def predict(self, x0: Any, inputs: Any) -> np.ndarray:
        r"""Open-loop rollout of the lifted model.

        :math:`z_0 = \Psi(x_0)`, :math:`z_{k+1} = A z_k + B u_k`, :math:`\hat x_k = C z_k`
        (then the embedding inverse in replace mode).

        Parameters
        ----------
        x0 : array_like, shape (n,) or (B, n)
        inputs : array_like, shape (T, r) or (T,) for ``r = 1``; batched (B, T, r) or (B, T)

        Returns
        -------
        ndarray, shape (T+1, n) or (B, T+1, n)
            ``x̂_0 … x̂_T``. A diverging model gives ``inf``/``nan`` entries, returned as they are
            (no exception, no warning): :meth:`score` reports them (``"finite": False``) and
            ``numpy.isfinite(x_hat).all()`` tests them.

        Raises
        ------
        ValueError
            On wrong shapes or non-finite ``x0`` / ``inputs``.
        """
        self._check_fitted()
        x0a = self._check_states(x0, "x0")
        if x0a.ndim > 2:
            raise ValueError(f"x0 must have shape (n,) or (B, n), got {x0a.shape}")
        batched = x0a.ndim == 2
        u = _as_float_array(inputs, "inputs")
        r = self.n_inputs_
        if batched:
            nb = x0a.shape[0]
            if u.ndim == 2 and r == 1:
                u = u[..., None]
            if u.ndim != 3 or u.shape[0] != nb or u.shape[2] != r:
                raise ValueError(
                    f"with x0 of shape {x0a.shape}, inputs must have shape ({nb}, T, {r})"
                    + (f" or ({nb}, T)" if r == 1 else "")
                    + f", got {u.shape}"
                )
        else:
            if u.ndim == 1 and r == 1:
                u = u[:, None]
            if u.ndim != 2 or u.shape[1] != r:
                raise ValueError(
                    f"inputs must have shape (T, {r})"
                    + (" or (T,)" if r == 1 else "")
                    + f" for x0 of shape {x0a.shape}, got {u.shape}"
                )
            x0a = x0a[None]
            u = u[None]
        if not np.all(np.isfinite(u)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(u))[0])
            raise ValueError(f"inputs have a non-finite value at index {bad}")
        out = self._rollout(x0a, u)
        return out if batched else out[0]

    def _rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        nb, n_steps, _ = u.shape
        a_t = self.A_.T
        bu = u @ self.B_.T  # (B, T, d): input contributions precomputed in one product
        z = np.empty((nb, n_steps + 1, a_t.shape[0]))
        z[:, 0] = self.lift(x0)
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(n_steps):
                np.add(z[:, k] @ a_t, bu[:, k], out=z[:, k + 1])
            xh = z @ self.C_.T
            if self.replaces_angles_:
                xh = np.asarray(self.embedding_.inverse(xh, unwrap=True), dtype=float)
                # Put the first sample on the branch of x0 (atan2 returns (-π, π]).
                for i in self.embedding_.angle_indices:
                    shift = np.round((x0[:, i] - xh[:, 0, i]) / (2 * np.pi))
                    shift = np.where(np.isfinite(shift), shift, 0.0)
                    xh[:, :, i] += (2 * np.pi * shift)[:, None]
        return xh

    # -- evaluation ----------------------------------------------------------------------------

    @single_blas_thread
    def score(self, trajectories: Any) -> dict[str, Any]:
        """Open-loop errors on trajectories (the paper's ε and ε_M).

        Each trajectory is predicted from its first state with its recorded inputs; the errors
        run over every state of every sample, ``x_0`` included (see
        :func:`koopman_models.metrics.trajectory_errors`). In replace mode, the replaced angles are
        compared modulo 2π.

        Returns
        -------
        dict
            ``"mean_abs"`` (ε), ``"max_abs"`` (ε_M), ``"rmse"``, ``"per_state_mean"``,
            ``"per_state_max"``, ``"per_state_rmse"``, ``"n_samples"``, ``"finite"`` (False when a
            rollout diverged to inf/nan; the errors are then inf) and ``"per_trajectory"`` (list of
            ``(mean_abs, max_abs)``).
        """
        self._check_fitted()
        trajs = as_trajectories(trajectories)
        for i, t in enumerate(trajs):
            if t.n_states != self.n_states_ or t.n_inputs != self.n_inputs_:
                raise ValueError(
                    f"trajectory {i} has {t.n_states} states and {t.n_inputs} inputs; the model "
                    f"has {self.n_states_} and {self.n_inputs_}"
                )
        angles = list(self.embedding_.angle_indices) if self.replaces_angles_ else []
        preds = [self.predict(t.states[0], t.inputs) for t in trajs]
        true = np.concatenate([t.states for t in trajs], axis=0)
        res = trajectory_errors(true, np.concatenate(preds, axis=0), angle_states=angles)
        res["per_trajectory"] = [
            (float(e["mean_abs"]), float(e["max_abs"]))
            for e in (
                trajectory_errors(t.states, p, angle_states=angles)
                for t, p in zip(trajs, preds, strict=True)
            )
        ]
        return res

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A`` without the constant mode, by decreasing modulus."""
        from koopman_models import stability

        self._check_fitted()
        return stability.eigenvalues(self.A_, constant_index=self.constant_index_)

    def spectral_radius(self) -> float:
        """Spectral radius of ``A`` without the constant mode."""
        from koopman_models import stability

        self._check_fitted()
        return float(stability.spectral_radius(self.A_, constant_index=self.constant_index_))

    def to_statespace(self) -> Any:
        """The predictor as ``control.StateSpace(A, B, C, 0, dt)`` (discrete time).

        The state is ``z``; the output is ``C z`` (the states, or the embedded variables in
        replace mode). Simulate from ``x0`` with initial state ``model.lift(x0)``.
        """
        import control

        self._check_fitted()
        d_mat = np.zeros((self.C_.shape[0], self.n_inputs_))
        return control.ss(self.A_, self.B_, self.C_, d_mat, self.dt_)

    # -- persistence ---------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Save to a versioned ``.npz`` (no pickle), see :mod:`koopman_models.io`."""
        from koopman_models import io

        self._check_fitted()
        return io.save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> PQEDMD:
        """Load a model saved by :meth:`save`; raises ValueError on a corrupt or foreign file."""
        from koopman_models import io

        return io.load_model(path)


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b)
    except Exception:
        return a is b


def _checked_indices(value: Any, m: int, cap: int) -> np.ndarray:
    """Validate a custom multi-index set (without allocating more than its own size)."""
    arr = np.asarray(value)
    if arr.ndim != 2 or arr.shape[1] != m or arr.shape[0] < 1:
        raise ValueError(
            f"indices must have shape (d, {m}) for {m} embedded variables, got {arr.shape}"
        )
    if arr.shape[0] > cap:
        raise ValueError(
            f"indices hold {arr.shape[0]} observables, more than max_observables={cap}"
        )
    if arr.dtype.kind not in "iu" and not (
        arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.array_equal(arr, np.round(arr))
    ):
        raise ValueError("indices must be non-negative integers")
    arr = arr.astype(np.int64)
    if (arr < 0).any():
        raise ValueError("indices must be non-negative integers")
    if np.unique(arr, axis=0).shape[0] != arr.shape[0]:
        raise ValueError("indices contain duplicate rows")
    if not (~arr.any(axis=1)).any():
        raise ValueError("indices must contain the constant (a row of zeros)")
    return arr


def _state_rows(embedding: Any, n: int) -> np.ndarray:
    """Positions of the states among the embedded variables (append mode)."""
    rows = np.asarray(embedding.state_output_indices, dtype=int)
    if rows.shape != (n,) or (rows < 0).any():
        raise RuntimeError(f"embedding does not keep every state: {rows}")
    return rows
