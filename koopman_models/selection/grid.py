"""Expansion of a sweep grid into distinct bases (equal index sets fitted once).

For every family, every option combination (a *variant* — ``trig_mode``, ``inputs``,
``predictor``, ``relift_margin`` —, ``alpha``, ``prune``, ``stabilize``) and every ``(p, q)`` the
index set is generated first; grid points that give the same index set
(the same multi-indices for the same family and options, e.g. several ``q`` for one ``p``) are one
candidate, as in the paper. Order: families outermost, then the options, then ``(p, q)``.
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopman_models.bases.embeddings import build_embedding
from koopman_models.bases.indices import full_tensor_indices, linear_in, pq_indices
from koopman_models.selection.candidate import Candidate
from koopman_models.selection.result import format_cell

__all__ = ["VARIANT_KEYS", "Grid", "grid_values", "index_key", "table_row"]

#: The options of a variant (one combination of them per variant, see :class:`Grid`).
VARIANT_KEYS: tuple[str, ...] = ("trig_mode", "inputs", "predictor", "relift_margin")


def grid_values(value: Any) -> tuple[Any, ...]:
    """A grid dimension: a scalar (or None, or a string) is a single value."""
    if value is None or isinstance(value, (str, bytes, numbers.Number)):
        return (value,)
    return tuple(value)


def index_key(
    m: int, p: Any, q: Any, full_tensor: bool, index_tol: float, linear: tuple[int, ...] = ()
) -> tuple[bytes, int]:
    """A hashable key of the index set of ``(m, p, q)`` (the variables ``linear`` only as
    themselves, :func:`~koopman_models.bases.indices.linear_in`), and its size."""
    if full_tensor:
        alpha = full_tensor_indices(m, int(p))
    else:
        alpha = pq_indices(m, p, q, tol=index_tol)
    alpha = np.ascontiguousarray(linear_in(np.asarray(alpha, dtype=np.int64), linear))
    return alpha.tobytes() + bytes(str(alpha.shape), "ascii"), int(alpha.shape[0])


@dataclass(frozen=True)
class Grid:
    """The grid of a sweep (every dimension a tuple of values)."""

    families: tuple[str, ...]
    p: tuple[Any, ...]
    q: tuple[Any, ...]
    variants: tuple[Mapping[str, Any], ...]
    alpha: tuple[float, ...]
    prune: tuple[str | None, ...]
    stabilize: tuple[str | None, ...]
    trig: list[int] | None
    family_params: Mapping[str, Mapping[str, float]]
    full_tensor: bool

    def empty_dimensions(self) -> list[str]:
        """Names of the dimensions without values."""
        dims = ("families", "p", "q", "variants", "alpha", "prune", "stabilize")
        return [name for name in dims if len(getattr(self, name)) == 0]

    def expand(
        self,
        n_states: int,
        functions: Any = None,
        index_tol: float = 1e-9,
        linear_states: Any = None,
    ) -> tuple[list[Candidate], list[dict[str, Any]]]:
        """``(candidates, rows)``: the distinct bases in grid order, and one row per grid point
        (family, options, p, q, ``id`` of its candidate, ``n_initial``; ``linear_states`` as
        the models' parameter, for the sizes).

        Raises
        ------
        ValueError
            For an invalid ``p`` or ``q`` (the grid point is named).
        """
        rows: list[dict[str, Any]] = []
        candidates: list[Candidate] = []
        key_to_id: dict[tuple[Any, ...], int] = {}
        n_emb: dict[str, int] = {}
        lin_cols: dict[str, tuple[int, ...]] = {}
        index_keys: dict[tuple[Any, ...], tuple[bytes, int]] = {}  # one index set per (m, p, q)
        dims = (self.families, self.variants, self.alpha, self.prune, self.stabilize)
        for fam, var, alp, prn, stb in itertools.product(*dims):
            mode = var["trig_mode"] if self.trig else "append"  # no angle: the modes coincide
            inputs, predictor = var["inputs"], var["predictor"]
            # The margin only acts in the re-lifted predictor.
            margin = var["relift_margin"] if predictor == "relifted" else None
            if mode not in n_emb:
                trig = self.trig or None
                emb = build_embedding(n_states, trig=trig, trig_mode=mode, functions=functions)
                n_emb[mode] = len(emb.names)
                lin_cols[mode] = _linear_columns(emb, linear_states)
            m, linear = n_emb[mode], lin_cols[mode]
            fparams = self.family_params.get(fam)
            for pp, qq in itertools.product(self.p, self.q):
                opts = (
                    fam, format_cell(fparams), mode, inputs, predictor, margin, float(alp), prn,
                    stb,
                )  # fmt: skip
                if (m, pp, qq, linear) not in index_keys:
                    try:
                        index_keys[m, pp, qq, linear] = index_key(
                            m, pp, qq, self.full_tensor, index_tol, linear
                        )
                    except ValueError as exc:  # invalid p or q: a clear error for the whole sweep
                        raise ValueError(f"invalid grid point p={pp!r}, q={qq!r}: {exc}") from exc
                ikey, size = index_keys[m, pp, qq, linear]
                key = (*opts, ikey)
                if key not in key_to_id:
                    key_to_id[key] = len(candidates)
                    config = {
                        "family": fam,
                        "family_params": fparams,
                        "trig": self.trig,
                        "trig_mode": mode,
                        "inputs": inputs,
                        "predictor": predictor,
                        "relift_margin": var["relift_margin"],
                        "alpha": float(alp),
                        "prune": prn,
                        "stabilize": stb,
                        "full_tensor": bool(self.full_tensor),
                        "p": pp,
                        "q": qq,
                    }
                    candidates.append(Candidate(config, size))
                cid = key_to_id[key]
                candidates[cid].pq.append((pp, qq))
                rows.append(
                    {
                        "family": fam,
                        "trig_mode": mode,
                        "inputs": inputs,
                        "predictor": predictor,
                        "relift_margin": margin,
                        "alpha": float(alp),
                        "prune": prn,
                        "stabilize": stb,
                        "p": pp,
                        "q": qq,
                        "id": cid,
                        "n_initial": size,
                    }
                )
        return candidates, rows


def _linear_columns(embedding: Any, linear_states: Any) -> tuple[int, ...]:
    """The embedded columns of ``linear_states`` (the invalid ones are left to the fit's
    parameter check, which names them)."""
    if linear_states is None:
        return ()
    raw = [linear_states] if np.isscalar(linear_states) else list(linear_states)
    columns = embedding.state_output_indices
    picked = {columns[int(i)] for i in raw if 0 <= int(i) < len(columns)}
    return tuple(sorted(c for c in picked if c >= 0))


def table_row(cid: int, cand: Candidate, result: Mapping[str, Any]) -> dict[str, Any]:
    """The table row of candidate ``cid`` (the p and q values that give it, then ``result``)."""
    cfg = cand.config
    ps_here = sorted({pp for pp, _ in cand.pq})
    qs_here = sorted({qq for _, qq in cand.pq if qq is not None})
    return {
        "id": cid,
        "family": cfg["family"],
        "family_params": cfg["family_params"],
        "trig": cfg["trig"],
        "trig_mode": cfg["trig_mode"],
        "inputs": cfg["inputs"],
        "predictor": cfg["predictor"],
        "relift_margin": cfg["relift_margin"] if cfg["predictor"] == "relifted" else None,
        "alpha": cfg["alpha"],
        "prune": cfg["prune"],
        "stabilize": cfg["stabilize"],
        "p": ps_here[0] if len(ps_here) == 1 else ps_here,
        "q": (qs_here[0] if len(qs_here) == 1 else qs_here) if qs_here else None,
        "n_grid_points": len(cand.pq),
        **result,
        "selected": False,
        "selected_as": "",
    }
