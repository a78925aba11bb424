r"""Multi-index sets for tensor-product polynomial bases.

An observable of the basis is :math:`\psi_\alpha(t) = \prod_j \pi_{\alpha_j}(t_j)` (paper eq. 9);
this module builds the sets of multi-indices :math:`\alpha \in \mathbb{N}^n`.

Two sets are provided:

* the p-q (hyperbolic) set of the paper, eq. (10),

  .. math:: \mathcal{A}_{p,q} = \{\alpha \in \mathbb{N}^n : \|\alpha\|_q < p\},
            \qquad \|\alpha\|_q = \Big(\sum_j \alpha_j^q\Big)^{1/q},

  strict, with a relative float tolerance (see :func:`pq_indices`);
* the full tensor set :math:`\{\alpha : \alpha_j \le p\ \forall j\}` of traditional EDMD
  (:func:`full_tensor_indices`; ``n = 4, p = 1`` gives 16 elements).

Ordering convention (both sets)
-------------------------------
``order="graded"`` (default): rows sorted by total degree :math:`|\alpha| = \sum_j \alpha_j`
ascending, and inside one total degree by *descending* lexicographic order of
:math:`(\alpha_1, \ldots, \alpha_n)` (graded lexicographic).  Hence the constant is row 0 and,
when present, the order-one element of variable ``j`` is row ``1 + j``; degree two reads
``x1², x1 x2, …, x1 xn, x2², …``.

``order="paper"``: the paper's Matlab ``dec2base`` counting order, i.e. ascending lexicographic
order of :math:`(\alpha_n, \ldots, \alpha_1)` (the first variable is the fastest digit):
``1, x1, x1², x2, x1 x2, x2², …`` (the listing of eqs. 15 and 17).  The constant is first too.

Both sets are downward closed: if :math:`\alpha` is in the set, so is every
:math:`\beta \le \alpha` component-wise (the q-sum is increasing in every component).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from koopman_models.checks import finite_real, is_integer, nonnegative_int_rows

__all__ = [
    "IndexSetSpec",
    "check_custom_indices",
    "count_full_tensor_indices",
    "count_pq_indices",
    "full_tensor_indices",
    "linear_in",
    "pq_indices",
    "require_enough_pairs",
]

Order = Literal["graded", "paper"]

#: Default refusal threshold for the number of multi-indices (rows) of a set.
DEFAULT_MAX_SIZE = 1_000_000


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------
def _check_n(n: object) -> int:
    if not is_integer(n, strict=True) or int(n) < 1:
        raise ValueError(f"n (number of variables) must be an integer >= 1, got {n!r}")
    return int(n)


def _check_real(name: str, value: object) -> float:
    return finite_real(value, name)


def _check_pq(p: object, q: object, tol: object) -> tuple[float, float, float]:
    pf = _check_real("p", p)
    if pf < 1:
        raise ValueError(f"p must be >= 1, got p={p!r}")
    qf = _check_real("q", q)
    if qf <= 0:
        raise ValueError(f"q must be > 0, got q={q!r}")
    tf = _check_real("tol", tol)
    if not 0 <= tf < 1:
        raise ValueError(f"tol must be in [0, 1), got tol={tol!r}")
    return pf, qf, tf


def _check_order(order: str) -> str:
    if order not in ("graded", "paper"):
        raise ValueError(f"order must be 'graded' or 'paper', got {order!r}")
    return order


def _check_size(size: int, max_size: int | None, what: str, limit: int | None = None) -> None:
    """Refuse a set larger than ``max_size``; ``size > limit`` means counting stopped there."""
    if max_size is not None and size > max_size:
        count = f"more than {limit}" if limit is not None and size > limit else str(size)
        raise ValueError(
            f"{what} has {count} multi-indices, more than max_size={max_size}; "
            "refusing to allocate it (lower p or q, or raise max_size)"
        )


def _budget_bound(p: float, q: float, tol: float) -> float:
    """Budget ``B = p**q * (1 - tol)``: a multi-index is admissible iff its q-sum is ``< B``."""
    return p**q * (1.0 - tol)


def _largest_degree(used: float, bound: float, q: float, top: int) -> int:
    """Largest degree ``a`` in ``[0, top]`` with ``used + a**q < bound`` (0 if none).

    O(1): a float estimate ``(bound - used)**(1/q)`` corrected by the exact predicate (which is
    increasing in ``a``), so no array of candidate degrees is ever formed, whatever ``p``.
    """
    left = bound - used
    if left <= 0.0 or top <= 0:
        return 0
    try:
        est = left ** (1.0 / q)
    except OverflowError:
        est = math.inf
    a = top if not est < top else max(int(est), 0)

    def ok(deg: int) -> bool:
        return used + float(deg) ** q < bound

    while a > 0 and not ok(a):
        a -= 1
    while a < top and ok(a + 1):
        a += 1
    return a


def _budget(p: float, q: float, tol: float) -> tuple[float, np.ndarray]:
    """Budget ``B`` and weights ``w[a] = a**q`` of the admissible degrees ``a = 0 .. amax``.

    Allocates ``amax + 1`` numbers: call it only once the set's size is known to be acceptable
    (every admissible degree gives a row of its own, so ``amax < size``).
    """
    bound = _budget_bound(p, q, tol)
    amax = _largest_degree(0.0, bound, q, max(math.ceil(p) - 1, 0))
    return bound, np.arange(amax + 1, dtype=np.float64) ** q


def _order_rows(alpha: np.ndarray, order: str) -> np.ndarray:
    """Reorder a *symmetric* set given in ascending lexicographic order of its rows.

    ``"paper"``: reversing the columns maps the set onto itself (it is symmetric in the
    variables) and makes the order ascending in ``(alpha_n, ..., alpha_1)``.  ``"graded"``:
    reversed rows are descending lexicographic; a stable sort by total degree keeps that order
    inside each degree.  Both are O(d n) and avoid an n-key lexsort.
    """
    if order == "paper":
        return np.ascontiguousarray(alpha[:, ::-1])
    rev = alpha[::-1]
    perm = np.argsort(rev.sum(axis=1), kind="stable")
    return np.ascontiguousarray(rev[perm])


# --------------------------------------------------------------------------------------------
# p-q sets
# --------------------------------------------------------------------------------------------
#: Most partition nodes :func:`count_pq_indices` visits (about 0.3 s here) before it refuses to
#: count a set exactly; each node is at least one multi-index, so the set is larger than this.
MAX_COUNT_NODES = 100_000


class _Stop(Exception):
    """Unwinds the counting recursion (count past ``limit``, or the node budget spent)."""


def _count(n: int, p: float, q: float, tol: float, limit: int | None, max_nodes: int | None):
    """``(count, status)``: status ``"exact"``, ``"limit"`` (count > limit) or ``"nodes"``.

    With ``"nodes"`` the count so far is a lower bound of the size (larger than ``max_nodes``).
    """
    bound = _budget_bound(p, q, tol)
    amax = _largest_degree(0.0, bound, q, max(math.ceil(p) - 1, 0))
    if q == 1.0:
        # Integer degrees: |alpha| <= amax exactly (float sums of integers are exact), so the
        # set is the total-degree simplex, C(amax + n, n) elements.
        return math.comb(amax + n, n), "exact"
    # Lower bound without counting: the constant and the n * amax single-variable indices.
    lower = 1 + n * amax
    if limit is not None and lower > limit:
        return lower, "limit"
    total = 0
    nodes = 0

    def placements(k: int, denom: int) -> int:
        return math.comb(n, k) * math.factorial(k) // denom

    # Depth-first over non-increasing sequences of non-zero degrees a_1 >= a_2 >= ... (the
    # multisets); a multiset with k entries and multiplicities m_a is comb(n, k) k! / prod m_a!
    # multi-indices. ``denom`` is prod(m_a!) of the closed runs, ``run`` the length of the open
    # run of degree ``max_deg`` (the last one placed). The last level is summed in closed form.
    def rec(max_deg: int, used: float, k: int, denom: int, run: int) -> None:
        nonlocal total, nodes
        nodes += 1
        total += placements(k, denom * math.factorial(run))
        if limit is not None and total > limit:
            raise _Stop("limit")
        if max_nodes is not None and nodes > max_nodes:
            raise _Stop("nodes")
        if k == n:
            return
        top = _largest_degree(used, bound, q, max_deg)
        if top == 0:
            return
        if k + 1 == n:  # children are leaves: one with the open run extended, the rest alike
            same = top == max_deg
            if same:
                total += placements(k + 1, denom * math.factorial(run + 1))
            total += (top - same) * placements(k + 1, denom * math.factorial(run))
            if limit is not None and total > limit:
                raise _Stop("limit")
            return
        for a in range(top, 0, -1):
            s = used + float(a) ** q
            if a == max_deg:
                rec(a, s, k + 1, denom, run + 1)
            else:
                rec(a, s, k + 1, denom * math.factorial(run), 1)

    try:
        rec(amax, 0.0, 0, 1, 0)
    except _Stop as stop:
        return total, str(stop)
    return total, "exact"


def count_pq_indices(
    n: int, p: float, q: float, *, tol: float = 1e-9, limit: int | None = None
) -> int:
    r"""Number of multi-indices of the p-q set, without building it.

    Counts :math:`\{\alpha \in \mathbb{N}^n : \sum_j \alpha_j^q < p^q (1 - \mathrm{tol})\}`
    (the rule of :func:`pq_indices`).  ``q = 1`` has the closed form
    :math:`\binom{D + n}{n}` (``D`` the largest admissible total degree).  Otherwise the rule is
    symmetric in the variables, so the count is a sum over the *multisets* of non-zero degrees
    (integer partitions with a q-budget), each weighted by its number of placements
    :math:`\binom{n}{k} k! / \prod_a m_a!` (``k`` non-zero entries, ``m_a`` of them equal to
    ``a``); the last entry of each multiset is summed in closed form.  Nothing of size ``p`` is
    allocated (the largest admissible degree is found in O(1)), and the work is bounded: at most
    :data:`MAX_COUNT_NODES` multisets, each at least one multi-index.

    Parameters
    ----------
    n, p, q, tol
        As in :func:`pq_indices`.
    limit : int, optional
        Stop as soon as the count exceeds ``limit``: the result is then some number
        ``> limit``, not the size (a size guard needs no more). The constant and the
        ``n * amax`` single-variable indices are a lower bound checked first, so a huge ``p``
        is answered at once.

    Returns
    -------
    int
        The size ``d`` of the set (or, with ``limit``, a number ``> limit`` when it is larger).

    Raises
    ------
    ValueError
        On bad arguments, or when the exact count would visit more than
        :data:`MAX_COUNT_NODES` multisets (the set then has more than that many elements; the
        message states the lower bound reached; pass a smaller ``limit``). Refused in well under
        a second.

    Examples
    --------
    >>> count_pq_indices(4, 3, 1.3)
    32
    >>> count_pq_indices(50, 5, 1.0)  # would be 51**50 candidates to enumerate
    316251
    >>> count_pq_indices(6, 10**6, 1.0) == math.comb(10**6 - 1 + 6, 6)  # closed form, instant
    True
    >>> count_pq_indices(4, 10**9, 0.1, limit=5000) > 5000  # answered by the lower bound
    True
    """
    n = _check_n(n)
    p, q, tol = _check_pq(p, q, tol)
    if limit is not None and (not is_integer(limit) or limit < 0):
        raise ValueError(f"limit must be an integer >= 0 or None, got {limit!r}")
    total, status = _count(n, p, q, tol, None if limit is None else int(limit), MAX_COUNT_NODES)
    if status == "nodes":
        raise ValueError(
            f"the p-q set (n={n}, p={p:g}, q={q:g}) has more than {total} multi-indices; "
            f"refusing to count it exactly (more than {MAX_COUNT_NODES} degree multisets): "
            "pass limit= to bound the count, or lower p or q"
        )
    return total


def pq_indices(
    n: int,
    p: float,
    q: float,
    *,
    tol: float = 1e-9,
    max_size: int | None = DEFAULT_MAX_SIZE,
    order: Order = "graded",
) -> np.ndarray:
    r"""The p-q multi-index set :math:`\{\alpha \in \mathbb{N}^n : \|\alpha\|_q < p\}`.

    Membership rule (strict, with a relative tolerance): :math:`\alpha` is kept iff

    .. math:: \sum_{j=1}^n \alpha_j^q \;<\; p^q\,(1 - \mathrm{tol}),

    which is :math:`\|\alpha\|_q < p` with every index whose q-sum lies within a relative
    ``tol`` of the boundary :math:`p^q` counted as *on* the boundary, hence excluded.  So
    ``(3, 0, 0, 0)`` is never in the ``p = 3`` set, whatever the rounding of ``3.0**q``.
    This convention reproduces every basis size the paper reports (see DESIGN.md).

    The set is built variable by variable, vectorized over the prefixes: the prefixes after
    ``j`` variables are the p-q set in ``j`` variables, each step stores parent pointers only,
    so the work is ``O(n · d · p)`` and the ``(p+1)**n`` candidates of the paper's Matlab code
    are never formed.  The size is checked with :func:`count_pq_indices` before any allocation.

    Parameters
    ----------
    n : int
        Number of variables (>= 1).
    p : float
        Degree bound (>= 1); ``p = 1`` gives the constant only.
    q : float
        Quasi-norm exponent (> 0, finite).  ``q = 1`` is the total-degree set
        :math:`|\alpha| < p`; small ``q`` removes interactions.
    tol : float, default 1e-9
        Relative boundary tolerance (see the rule above).
    max_size : int or None, default 1_000_000
        Refuse (``ValueError`` stating the size) a set with more rows; ``None`` disables.
    order : {"graded", "paper"}
        Row order; see the module docstring.  The constant is always row 0.

    Returns
    -------
    numpy.ndarray
        ``(d, n)`` int64 array of multi-indices.

    Examples
    --------
    >>> pq_indices(2, 3, 0.7)[:6].tolist()
    [[0, 0], [1, 0], [0, 1], [2, 0], [1, 1], [0, 2]]
    >>> pq_indices(4, 3, 1.3).shape
    (32, 4)
    """
    n = _check_n(n)
    p, q, tol = _check_pq(p, q, tol)
    order = _check_order(order)
    # Exact up to 1000x max_size, so that the refusal states the size; beyond, counting stops.
    limit = None if max_size is None else 1000 * max_size
    # The node budget only needs to decide "larger than max_size"; a set up to max_size is counted
    # exactly whatever its number of multisets (building it costs more than counting it).
    nodes = None if max_size is None else max(MAX_COUNT_NODES, max_size)
    size, status = _count(n, p, q, tol, limit, nodes)
    what = f"the p-q set (n={n}, p={p:g}, q={q:g})"
    if status == "nodes":
        _check_size(size, max_size, what, limit=size - 1)
    _check_size(size, max_size, what, limit)

    bound, w = _budget(p, q, tol)
    # Breadth over variables, depth-first in spirit: the admissible prefixes after j variables
    # are the p-q set in j variables.  Each step stores only (parent prefix, new degree); the
    # columns are rebuilt at the end by walking the parents back, O(n d) in all.
    used = np.zeros(1)
    parents: list[np.ndarray] = []
    degrees: list[np.ndarray] = []
    for _ in range(n):
        ok = used[:, None] + w[None, :] < bound  # (P, A); degree 0 is always admissible
        rows, cols = np.nonzero(ok)  # row-major: prefix order, then ascending degree
        parents.append(rows)
        degrees.append(cols)
        used = used[rows] + w[cols]
    if used.size != size:  # pragma: no cover - count and build share one rule
        raise RuntimeError(f"internal error: built {used.size} indices, counted {size}")
    alpha = np.empty((size, n), dtype=np.int64)
    node = np.arange(size)
    for j in range(n - 1, -1, -1):
        alpha[:, j] = degrees[j][node]
        node = parents[j][node]
    # Rows are now in ascending lexicographic order.
    return _order_rows(alpha, order)


# --------------------------------------------------------------------------------------------
# full tensor sets
# --------------------------------------------------------------------------------------------
def count_full_tensor_indices(n: int, p: int) -> int:
    """Size ``(p + 1)**n`` of the full tensor set (exact integer)."""
    n = _check_n(n)
    p = _check_tensor_p(p)
    return (p + 1) ** n


def _check_tensor_p(p: object) -> int:
    if not is_integer(p) or p < 1:
        raise ValueError(f"p must be an integer >= 1 for the full tensor set, got p={p!r}")
    return int(p)


def full_tensor_indices(
    n: int, p: int, *, max_size: int | None = DEFAULT_MAX_SIZE, order: Order = "graded"
) -> np.ndarray:
    r"""The full tensor set :math:`\{\alpha \in \mathbb{N}^n : \alpha_j \le p\ \forall j\}`.

    The basis of traditional EDMD (paper section 2, Table 2): ``(p + 1)**n`` elements, refused
    before allocation when that exceeds ``max_size``.

    Parameters
    ----------
    n : int
        Number of variables (>= 1).
    p : int
        Largest univariate degree (integer >= 1).
    max_size : int or None, default 1_000_000
        Refusal threshold on the number of rows.
    order : {"graded", "paper"}
        Row order (module docstring); ``"paper"`` gives exactly the order of Table 2.

    Returns
    -------
    numpy.ndarray
        ``((p+1)**n, n)`` int64 array, constant first.

    Examples
    --------
    >>> full_tensor_indices(4, 1).shape
    (16, 4)
    >>> full_tensor_indices(2, 1, order="paper").tolist()
    [[0, 0], [1, 0], [0, 1], [1, 1]]
    """
    n = _check_n(n)
    p = _check_tensor_p(p)
    order = _check_order(order)
    size = (p + 1) ** n
    _check_size(size, max_size, f"the full tensor set (n={n}, p={p})")
    grids = np.indices((p + 1,) * n, dtype=np.int64).reshape(n, -1).T  # ascending lex order
    return _order_rows(grids, order)


# -- The multi-index set of a fit: its size checked before allocation, then built.


def check_custom_indices(value: Any, m: int, cap: int) -> np.ndarray:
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
    arr = nonnegative_int_rows(arr)
    if not (~arr.any(axis=1)).any():
        raise ValueError("indices must contain the constant (a row of zeros)")
    return arr


def linear_in(alpha_set: np.ndarray, linear: tuple[int, ...]) -> np.ndarray:
    """The rows of ``alpha_set`` in which the variables ``linear`` enter only as themselves.

    A row is kept when it is zero in every column of ``linear``, or when it is the order-one
    row of one of them: the observables are products of the other variables, plus each linear
    variable alone. Row order is kept (a graded set stays graded).
    """
    alpha = np.asarray(alpha_set, dtype=np.int64)
    if not linear:
        return alpha
    cols = list(linear)
    in_linear = alpha[:, cols].sum(axis=1)
    keep = (in_linear == 0) | ((in_linear == 1) & (alpha.sum(axis=1) == 1))
    return alpha[keep]


def _with_linear_columns(
    rest: np.ndarray, m: int, linear: tuple[int, ...], order_one: bool
) -> np.ndarray:
    """The graded set on ``m`` variables from ``rest``, a graded set on the variables not in
    ``linear`` (constant first): ``rest`` with zero columns inserted, and (when the set has
    order one, ``order_one``) the order-one rows of the linear variables among the order-one
    rows: the set :func:`linear_in` keeps of the whole set."""
    others = [j for j in range(m) if j not in linear]
    wide = np.zeros((rest.shape[0], m), dtype=np.int64)
    wide[:, others] = rest
    degree = rest.sum(axis=1)
    units = np.eye(m, dtype=np.int64)
    present = set(np.flatnonzero(wide[degree == 1].any(axis=0)).tolist())
    present |= set(linear) if order_one else set()
    order_one = units[sorted(present)]
    return np.concatenate([wide[degree == 0], order_one, wide[degree > 1]])


@dataclass(frozen=True)
class IndexSetSpec:
    """The index set of a fit on ``m`` embedded variables.

    A custom set (``custom``, already checked), the full tensor set or the p-q set; at most
    ``cap`` observables. The variables ``linear`` (columns) enter only as themselves
    (:func:`linear_in`): the set is built on the other variables, so that its size is known
    and refused before the rows are allocated.
    """

    m: int
    p: int | float
    q: float
    custom: np.ndarray | None
    full_tensor: bool
    index_tol: float
    cap: int
    linear: tuple[int, ...] = ()

    def size(self) -> int:
        """Number of observables ``d0``; ValueError when it exceeds ``cap``.

        Nothing of size ``d0`` is allocated: the p-q count is exact up to 1000x the cap (the
        message states the size), beyond that counting stops.
        """
        m, p, q, cap, full_tensor = self.m, self.p, self.q, self.cap, self.full_tensor
        k = len(self.linear)
        if self.custom is not None:
            d0 = linear_in(self.custom, self.linear).shape[0]
        elif full_tensor:
            d0 = (p + 1) ** (m - k) + k
        else:
            rest = (
                count_pq_indices(m - k, p, q, tol=self.index_tol, limit=1000 * cap) if k < m else 1
            )
            d0 = rest + (k if self._has_order_one() else 0)
        if d0 > cap:
            kind = "full tensor" if full_tensor else "p-q"
            size = str(d0) if full_tensor or d0 <= 1000 * cap else f"more than {1000 * cap}"
            raise ValueError(
                f"the {kind} basis of {m} embedded variables with p={p}"
                + ("" if full_tensor else f", q={q}")
                + f" has {size} observables, more than max_observables={cap}"
            )
        return int(d0)

    def build(self) -> np.ndarray:
        """The ``(d0, m)`` int64 multi-indices (constant first, graded order when built)."""
        if self.custom is not None:
            return linear_in(self.custom, self.linear)
        m = self.m - len(self.linear)
        if m == 0:  # every variable linear: the constant, then each variable alone
            rest = np.zeros((1, 0), dtype=np.int64)
        elif self.full_tensor:
            rest = full_tensor_indices(m, self.p, max_size=self.cap)
        else:
            rest = pq_indices(m, self.p, self.q, tol=self.index_tol, max_size=self.cap)
        rest = np.asarray(rest, dtype=np.int64)
        if not self.linear:
            return rest
        return _with_linear_columns(rest, self.m, self.linear, self._has_order_one())

    def _has_order_one(self) -> bool:
        """Whether the set holds the order-one observables (p-q: ``1 < p``)."""
        return self.full_tensor or count_pq_indices(1, self.p, self.q, tol=self.index_tol) > 1


def require_enough_pairs(n_pairs: int, d0: int, r: int, bilinear: bool = False) -> None:
    """The least squares needs at least ``d0 + r`` snapshot pairs (``d0 + r + r (d0 - 1)`` for a
    bilinear fit: the products ``u_i ψ_j`` are regressors too)."""
    need = d0 + r + (r * (d0 - 1) if bilinear else 0)
    if n_pairs < need:
        what = f"d + r + r (d - 1) = {need}" if bilinear else f"d + r = {d0} + {r} = {need}"
        raise ValueError(
            f"too few snapshot pairs for the basis: {n_pairs} pairs, need at least {what}"
        )
