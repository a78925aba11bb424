r"""Blocked least squares: the fit's QR reduced block by block, in memory independent of N.

The one QR of a fit (:class:`koopman_models.fit.least_squares.QRFactorization`) needs only the
triangular factor of the stacked matrix :math:`[M\;\Psi(Y)]` (regressors, then targets): its
first block is ``R`` of the regressors, the block to its right :math:`Q^\top\Psi(Y)`. That
factor is reduced over blocks of snapshot pairs: with :math:`R_k` the factor of the first ``k``
blocks, :math:`R_{k+1}` is the factor of :math:`[R_k;\,[M\;\Psi(Y)]_{k+1}]` (a Householder
QR of a ``(c + b) × c`` matrix, LAPACK ``geqrf``), since
:math:`[R_k; W_{k+1}]^\top [R_k; W_{k+1}] = \sum_{j \le k+1} W_j^\top W_j` without ever forming
that product (no normal equations). Independent reductions merge the same way (TSQR), which is
how a Dask array's chunks are reduced on a cluster (:func:`dask_triangular_factor`). Peak
memory: one block of ``b`` pairs lifted, ``O(b c + c²)`` floats, ``c`` the regressors plus
targets, independent of the number of pairs.

What the blocked fit keeps of the in-memory one: the dependent-column test (on the same
unit-normalised ``R``), ridge, bilinear regressors, the symmetry prior (mirror images are
trajectories like the others), the analytic state recovery (the projection fallback is one
more blocked least squares) and the data-aware stable fits: their objectives are quadratic
forms of the data, so the rows of ``R`` stand in for the samples (:class:`ReducedPairs`,
:class:`koopman_models.fit.stability.ReducedRows`). Pruning (a mean of per-sample ratios) and
the multi-step refinement (rollouts over the samples) read every lifted sample again and are
refused (:data:`BLOCKED_UNSUPPORTED`).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from koopman_models.data import TrajectoryShape
from koopman_models.fit.stability import ReducedRows
from koopman_models.io.store import TrajectoryStore

__all__ = [
    "BLOCKED_UNSUPPORTED",
    "MIN_BLOCK_ROWS",
    "BlockedLift",
    "DaskTrajectory",
    "ReducedPairs",
    "TriangularReduction",
    "as_dask_trajectories",
    "blocked_factorization",
    "check_blocked_options",
    "dask_backed",
    "default_block_rows",
    "is_dask_array",
    "pair_windows",
    "reduction_key",
    "triangular_factor",
    "workers_read",
]

#: Options of PQEDMD whose step reads every lifted sample again: not available blocked.
BLOCKED_UNSUPPORTED = ("prune", "multistep")

#: Fewest pairs in a block: below this, LAPACK's per-call overhead dominates the reduction.
MIN_BLOCK_ROWS = 2048


def default_block_rows(n_columns: int) -> int:
    """Pairs per block: 4 × the columns, so the stacked ``R`` adds at most 25 % of the work."""
    return max(MIN_BLOCK_ROWS, 4 * int(n_columns))


def triangular_factor(a: np.ndarray) -> np.ndarray:
    """``R`` (``min(rows, cols) × cols``, upper triangular) of a Householder QR of ``a``."""
    a = np.asarray(a, dtype=np.float64, order="F")
    qr, _, _, info = scipy.linalg.lapack.dgeqrf(a, overwrite_a=True)
    if info != 0:
        raise RuntimeError(f"LAPACK dgeqrf failed (info={info})")
    k = min(a.shape)
    return np.triu(qr[:k])


class TriangularReduction:
    r"""The triangular factor of a tall matrix given block by block (or merged, TSQR)."""

    def __init__(self, n_columns: int) -> None:
        self.n_columns = int(n_columns)
        self.r = np.zeros((0, self.n_columns))
        self.rows = 0

    def add(self, block: np.ndarray) -> None:
        """Reduce ``block`` (rows × ``n_columns``) into the factor."""
        if block.shape[1] != self.n_columns:
            raise ValueError(f"block has {block.shape[1]} columns, expected {self.n_columns}")
        self.rows += block.shape[0]
        self.r = triangular_factor(np.concatenate([self.r, block], axis=0))

    def merge(self, r_other: np.ndarray, rows: int) -> None:
        """Merge another reduction's factor (of ``rows`` rows)."""
        self.add(r_other)
        self.rows += rows - r_other.shape[0]


@dataclass(frozen=True)
class ReducedPairs:
    r"""The snapshot pairs of a blocked fit as the rows of the triangular factor ``R`` of
    :math:`[M\;\Psi(Y)]` (:math:`= Q^\top [M\;\Psi(Y)]`): what a fit whose objective is a
    quadratic form of the data needs of them (:func:`koopman_models.fit.stability.stabilized`).

    Attributes
    ----------
    r_full : ndarray, shape (rows, c + d)
        The factor, columns in the layout of ``fac`` (regressors), then ``Ψ(Y)`` (observables
        in index-set order).
    fac : QRFactorization
        Its column layout.
    n_samples : int
        Number of snapshot pairs reduced.
    """

    r_full: np.ndarray
    fac: Any
    n_samples: int

    def rows(
        self, kept: np.ndarray, constant: int, bilinear: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, ReducedRows]:
        """Reduced ``Ψ(X)``, ``Ψ(Y)`` of the observables ``kept`` (sorted positions), the
        input regressors (``U``, then for a ``bilinear`` fit ``u_i Ψ(X)`` without the
        constant, as :func:`koopman_models.fit.least_squares.bilinear_regressors` orders
        them) and their :class:`ReducedRows`; ``constant``: the constant's position in
        ``kept`` (its reduced column is :math:`Q^\top 1`, as ``ψ_c = 1``)."""
        fac, rf = self.fac, self.r_full
        px = rf[:, fac.pos[kept]]
        py = rf[:, fac.n_regressors + kept]
        u_reg = rf[:, fac.d + np.arange(fac.r)]
        if bilinear:
            others = kept[np.arange(kept.size) != constant]
            nb, start = fac.bil_obs.size, fac.d + fac.r
            products = [rf[:, start + i * nb + fac.bil_pos[others]] for i in range(fac.r)]
            u_reg = np.concatenate([u_reg, *products], axis=1)
        return px, py, u_reg, ReducedRows(int(self.n_samples), px[:, constant].copy())


def check_blocked_options(
    params: dict[str, Any], cfg: dict[str, Any], block_rows: Any, dask_data: bool
) -> None:
    """ValueError on the options of a PQEDMD (``params``: its parameters, ``cfg``: checked)
    that a blocked fit does not have (:data:`BLOCKED_UNSUPPORTED`, ``scaling="standard"``)."""
    if block_rows is not None and (isinstance(block_rows, bool) or int(block_rows) < 1):
        raise ValueError(f"block_rows must be a positive integer, got {block_rows!r}")
    unsupported = [
        name
        for name, used in (
            ("prune", params["prune"] is not None),
            ("multistep", cfg["multistep"] is not None),
            ("scaling='standard'", params["scaling"] == "standard"),
            ("symmetry with Dask data", dask_data and cfg["symmetry"] is not None),
        )
        if used
    ]
    if unsupported:
        raise ValueError(
            f"a blocked fit (block_rows or Dask data) does not support {unsupported}; fit "
            "in memory (numpy data, block_rows=None)"
        )


def reduction_key(
    params: dict[str, Any], data: Any, alpha_set: np.ndarray, cfg: dict[str, Any], block_rows: Any
) -> tuple[Any, ...]:
    """What determines a blocked fit's reduced pairs: the data (the caller's objects, by
    identity), the embedding, the basis, the scaling, the regressors, the mirror images."""
    items = data if isinstance(data, list) else [data]
    data_ids = tuple(id(getattr(t, "states", t)) for t in items)
    embedding = repr((cfg["trig"], params["trig_mode"], params["functions"]))
    basis = (params["family"], repr(params["family_params"]), alpha_set.shape, alpha_set.tobytes())
    return (data_ids, embedding, basis, params["scaling"], cfg["bilinear"],
            repr(cfg["symmetry"]), block_rows)  # fmt: skip


def is_dask_array(x: Any) -> bool:
    """Whether ``x`` is a Dask array (tested without importing Dask)."""
    return type(x).__module__.split(".")[0] == "dask" and hasattr(x, "chunks")


def pair_windows(
    states: np.ndarray, inputs: np.ndarray, block_rows: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Consecutive windows ``(states[a : b + 1], inputs[a : b])`` of at most ``block_rows``
    pairs of one trajectory: every pair of the trajectory in exactly one window."""
    n_pairs = inputs.shape[0]
    for a in range(0, n_pairs, block_rows):
        b = min(a + block_rows, n_pairs)
        yield states[a : b + 1], inputs[a:b]


@dataclass
class BlockedLift:
    """Embedding, fitted scaling and full basis: what lifts one window of a trajectory.

    Attributes
    ----------
    embedding, scaler, basis
        As in :func:`koopman_models.bases.basis.lift_training_data`.
    """

    embedding: Any
    scaler: Any
    basis: Any

    def lift(self, states: np.ndarray) -> np.ndarray:
        """Ψ of ``states`` (rows); ValueError on non-finite values (as the in-memory lift)."""
        emb = self.embedding.transform(states)
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below
            psi = self.basis(self.scaler.transform(emb))
        if not np.all(np.isfinite(psi)):
            raise ValueError(
                "the basis produced non-finite values on the training data (overflow of a "
                "high-degree polynomial?); use a scaling or a smaller p"
            )
        return np.asarray(psi)

    def pair_rows(self, fac: Any, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """``[M  Ψ(Y)]`` of the pairs of one window: the rows the reduction takes."""
        psi = self.lift(states)
        return np.concatenate([fac.regressors(psi[:-1], inputs), psi[1:]], axis=1)


def embedded_range(
    trajs: Sequence[Any], embedding: Any, block_rows: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-variable min and max of the embedded training states, one window at a time."""
    lo = hi = None
    for t in trajs:
        for a in range(0, t.states.shape[0], block_rows):
            emb = embedding.transform(np.asarray(t.states[a : a + block_rows], dtype=float))
            if not np.all(np.isfinite(emb)):
                raise ValueError("the embedding produced non-finite values on the training states")
            b_lo, b_hi = emb.min(axis=0), emb.max(axis=0)
            lo = b_lo if lo is None else np.minimum(lo, b_lo)
            hi = b_hi if hi is None else np.maximum(hi, b_hi)
    assert lo is not None and hi is not None
    return lo, hi


Factor = tuple[np.ndarray, int]


def merge_factors(a: Factor, b: Factor) -> Factor:
    """The factor of two stacked reductions ``(R, rows)``."""
    return triangular_factor(np.concatenate([a[0], b[0]], axis=0)), a[1] + b[1]


def tree_reduce(leaves: Iterable[Any], merge: Callable[[Any, Any], Any]) -> Any:
    """``leaves`` merged pairwise as a binary counter does (two nodes of the same level merge
    as soon as both exist; what is left merges right to left at the end): one node per level
    is held, ``log2`` of the leaves, whether they stream in or are Dask tasks; the same tree
    for both, so that the local and the cluster's reductions do the same operations."""
    stack: list[tuple[int, Any]] = []
    for leaf in leaves:
        level, node = 0, leaf
        while stack and stack[-1][0] == level:
            node, level = merge(stack.pop()[1], node), level + 1
        stack.append((level, node))
    if not stack:
        raise ValueError("no snapshot pairs to reduce")
    node = stack.pop()[1]
    while stack:
        node = merge(stack.pop()[1], node)
    return node


def window_factor(lifter: BlockedLift, fac: Any, states: Any, inputs: Any) -> Factor:
    """The factor of ``[M  Ψ(Y)]`` of one window's pairs, and their number."""
    rows = lifter.pair_rows(fac, np.asarray(states, float), np.asarray(inputs, float))
    return triangular_factor(rows), rows.shape[0]


def reduce_pairs(
    windows: Iterable[tuple[np.ndarray, np.ndarray]], lifter: BlockedLift, fac: Any
) -> TriangularReduction:
    """The factor of ``[M  Ψ(Y)]`` over every pair of ``windows`` (local, one at a time, in
    the tree of :func:`tree_reduce`)."""
    leaves = (window_factor(lifter, fac, s, u) for s, u in windows)
    r_fac, rows = tree_reduce(leaves, merge_factors)
    red = TriangularReduction(fac.n_regressors + fac.d)
    red.r, red.rows = r_fac, int(rows)
    return red


def blocked_recovery(
    lifter: BlockedLift,
    kept: np.ndarray,
    trajs: Sequence[Any],
    target_rows: np.ndarray | None,
    block_rows: int,
) -> np.ndarray:
    """Eq. (8), :math:`C = X\\Psi(X)^+`, as a blocked least squares over every training state
    (the fallback when the basis has no analytic recovery); ``target_rows`` None: ``C`` to the
    embedded variables."""
    red = None
    for t in trajs:
        for a in range(0, t.states.shape[0], block_rows):
            x = np.asarray(t.states[a : a + block_rows], dtype=float)
            psi = lifter.lift(x)[:, kept]
            target = lifter.embedding.transform(x) if target_rows is None else x
            if red is None:
                red = TriangularReduction(psi.shape[1] + target.shape[1])
            red.add(np.concatenate([psi, target], axis=1))
    assert red is not None
    k = kept.size
    r_psi = red.r[:k, :k]
    rhs = red.r[:k, k:]
    w, *_ = scipy.linalg.lstsq(r_psi, rhs, lapack_driver="gelsy", check_finite=False)
    return np.ascontiguousarray(w.T)


def dask_triangular_factor(
    trajs: Sequence[Any], lifter: BlockedLift, fac: Any, client: Any = None
) -> TriangularReduction:
    """The factor of ``[M  Ψ(Y)]`` over Dask-backed trajectories, reduced on the cluster.

    Each chunk of a trajectory's states (with the first row of the next chunk, so that the pair
    across the boundary is not lost) is lifted and reduced to its ``R`` by a task; the factors
    are merged pairwise in the tree of :func:`tree_reduce` (TSQR), the local reduction's tree
    when the chunks are its windows; only the final ``c × c`` factor comes back. ``client`` is
    a ``distributed.Client`` (None: Dask's current scheduler).
    """
    import dask

    n_cols = fac.n_regressors + fac.d
    leaf = dask.delayed(window_factor)
    tasks = []
    for t in trajs:
        states, inputs = t.states, t.inputs
        edges = np.cumsum((0, *states.chunks[0]))
        for a, b in itertools.pairwise(edges):
            stop = min(int(b), inputs.shape[0])  # pairs a .. stop - 1
            if stop > a:
                tasks.append(leaf(lifter, fac, states[a : stop + 1], inputs[a:stop]))
    if not tasks:
        raise ValueError("no snapshot pairs in the Dask-backed trajectories")
    final = tree_reduce(tasks, dask.delayed(merge_factors))
    r_fac, rows = client.compute(final).result() if client is not None else final.compute()
    red = TriangularReduction(n_cols)
    red.r, red.rows = r_fac, int(rows)
    return red


@dataclass(frozen=True)
class DaskTrajectory(TrajectoryShape):
    """A trajectory whose ``states`` (T+1, n) and ``inputs`` (T, r) are Dask arrays."""

    states: Any
    inputs: Any
    dt: float = 1.0


def as_dask_trajectories(data: Any) -> list[DaskTrajectory] | None:
    """``(states, inputs[, dt])`` tuples (one, or a list) with Dask states as DaskTrajectory;
    None when ``data`` holds no Dask array (the numpy path)."""
    items = [data] if isinstance(data, tuple) else data
    if not isinstance(items, (list, tuple)) or not items:
        return None
    if not all(isinstance(x, tuple) and x and is_dask_array(x[0]) for x in items):
        return None
    out = []
    for i, item in enumerate(items):
        states, inputs, *rest = item
        if states.ndim != 2 or inputs.ndim != 2 or inputs.shape[0] != states.shape[0] - 1:
            raise ValueError(
                f"trajectory {i}: states {states.shape} and inputs {inputs.shape} must be "
                "(T+1, n) and (T, r) Dask arrays"
            )
        out.append(DaskTrajectory(states, inputs, float(rest[0]) if rest else 1.0))
    shapes = {(t.n_states, t.n_inputs, t.dt) for t in out}
    if len(shapes) > 1:
        raise ValueError(f"the trajectories differ in (n, r, dt): {sorted(shapes)}")
    return out


def dask_backed(trajs: Sequence[Any], block_rows: int, client: Any = None) -> list[DaskTrajectory]:
    """Trajectories as Dask arrays in chunks of ``block_rows`` samples (for a fit given a
    ``client`` and data that are not Dask arrays: the chunks are reduced on the cluster).

    Numpy trajectories are sent with the graph. A store's
    (:class:`koopman_models.io.store.TrajectoryStore`) stay in its files when every worker of
    ``client`` finds them (the same machine, or the folder on a shared file system): the tasks
    carry the stored views (paths and rows) and each worker reads its chunks; otherwise each
    rollout is read here and sent, as numpy data are.
    """
    import dask.array as da

    def chunked(x: Any) -> Any:
        return da.from_array(x, chunks=(block_rows, -1), name=False)

    if isinstance(trajs, TrajectoryStore) and workers_read(client, trajs.states_path):
        return [DaskTrajectory(chunked(t.states), chunked(t.inputs), t.dt) for t in trajs]
    return [
        DaskTrajectory(
            chunked(np.asarray(t.states, float)), chunked(np.asarray(t.inputs, float)), t.dt
        )
        for t in trajs
    ]


def workers_read(client: Any, path: Any) -> bool:
    """Whether every worker of the ``distributed.Client`` ``client`` finds the file ``path``
    (False without a client or a worker)."""
    if client is None or not hasattr(client, "run"):
        return False
    found = client.run(os.path.isfile, str(path))
    return bool(found) and all(found.values())


def dask_embedded_range(trajs: Sequence[DaskTrajectory], embedding: Any, client: Any = None):
    """Per-variable min and max of the embedded states of Dask-backed trajectories."""
    import dask
    import dask.array as da

    emb = [
        t.states.map_blocks(
            embedding.transform, dtype=float, chunks=(t.states.chunks[0], (embedding.n_outputs,))
        )
        for t in trajs
    ]
    stacked = da.concatenate(emb, axis=0)
    lo, hi = stacked.min(axis=0), stacked.max(axis=0)
    if client is not None:
        lo, hi = client.compute([lo, hi], sync=True)
    else:
        lo, hi = dask.compute(lo, hi)
    return np.asarray(lo), np.asarray(hi)


def blocked_factorization(
    trajs: Sequence[Any],
    embedding: Any,
    family: Any,
    alpha_set: np.ndarray,
    scaling: str,
    qr_args: dict[str, Any],
    block_rows: int | None,
    client: Any = None,
    reductions: dict[Any, Any] | None = None,
    reduction_key: Any = None,
) -> tuple[Any, BlockedLift, np.ndarray, ReducedPairs]:
    """The fit's :class:`QRFactorization` from blocks of lifted pairs, its lifter, the
    ``(2, m)`` min / max of the embedded states and the pairs reduced (:class:`ReducedPairs`).

    The scaling is fitted on the embedded states' min and max (``"domain"`` and ``"none"``
    need nothing else; ``"standard"`` needs every sample and is refused). ``qr_args``:
    ``protected``, ``tol``, ``bilinear_constant`` of the factorization. ``reductions``: a
    cache of the embedded range and factor under ``reduction_key`` (which must name
    everything that determines them: data, embedding, basis, scaling, regressors), so that fits
    that differ only after the reduction (stabilisation, ridge, the dependency tolerance, the
    predictor) lift and reduce the data once.
    """
    from koopman_models.bases.basis import AffineScaling, PolynomialBasis
    from koopman_models.fit.least_squares import QRFactorization

    if scaling == "standard":
        raise ValueError("a blocked fit supports scaling='domain' or 'none', not 'standard'")
    d, r = alpha_set.shape[0], trajs[0].n_inputs
    fac = QRFactorization.from_triangular(np.zeros((0, 0)), d, r, **qr_args, layout_only=True)
    rows = block_rows or default_block_rows(fac.n_regressors + d)
    if client is not None and not isinstance(trajs[0], DaskTrajectory):
        trajs = dask_backed(trajs, rows, client)
    dask_data = isinstance(trajs[0], DaskTrajectory)
    cached = None if reductions is None else reductions.get(reduction_key)
    if cached is not None:
        e_range = cached[0]
    elif dask_data:
        e_range = np.stack(dask_embedded_range(trajs, embedding, client))
    else:
        e_range = np.stack(embedded_range(trajs, embedding, rows))
    scaler = AffineScaling.for_family(family, mode=scaling).fit(e_range)
    lifter = BlockedLift(embedding, scaler, PolynomialBasis(family, alpha_set, scaler))
    if cached is not None:
        red = cached[1]
    elif dask_data:
        red = dask_triangular_factor(trajs, lifter, fac, client)
    else:
        windows = (w for t in trajs for w in pair_windows(t.states, t.inputs, rows))
        red = reduce_pairs(windows, lifter, fac)
    if reductions is not None:  # only a finished reduction is kept (an error raised above)
        reductions[reduction_key] = (e_range, red)
    full = QRFactorization.from_triangular(red.r, d, r, **qr_args)
    return full, lifter, e_range, ReducedPairs(red.r, fac, red.rows)
