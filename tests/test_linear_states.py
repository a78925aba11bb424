"""``linear_states``: states that enter the basis only as themselves (no products, degree one)."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models import PQEDMD
from koopman_models.bases.indices import (
    IndexSetSpec,
    full_tensor_indices,
    linear_in,
    pq_indices,
)
from koopman_models.data import Trajectory
from koopman_models.selection.sweep import sweep


@pytest.mark.parametrize(
    ("m", "p", "q", "full_tensor", "linear"),
    [
        (5, 8, 1.0, False, (0,)),
        (5, 4, 0.7, False, (0, 2)),
        (4, 3, 1.0, True, (1,)),
        (4, 2.5, 0.5, False, (2, 3)),
        (3, 1, 1.0, False, (0,)),  # the constant only: no order-one row to keep
        (2, 4, 1.0, False, (0, 1)),  # every variable linear: the affine (DMD) basis
        (2, 2, 1.0, True, (0, 1)),
    ],
)
def test_the_built_set_is_the_whole_set_without_the_products_of_linear_variables(
    m, p, q, full_tensor, linear
):
    spec = IndexSetSpec(m, p, q, None, full_tensor, 1e-9, 10**6, linear)
    built = spec.build()
    whole = full_tensor_indices(m, p) if full_tensor else pq_indices(m, p, q)
    assert np.array_equal(built, linear_in(whole, linear))  # same rows, same (graded) order
    assert spec.size() == built.shape[0]
    cols = list(linear)
    in_linear = built[:, cols].sum(axis=1)
    assert np.all((in_linear == 0) | (built.sum(axis=1) == 1))


def test_the_size_is_refused_before_the_rows_exist():
    spec = IndexSetSpec(12, 12, 1.0, None, False, 1e-9, 5000, (0,))
    with pytest.raises(ValueError, match="more than max_observables=5000"):
        spec.size()


def _translation_invariant_rollouts(n_rollouts: int = 6, steps: int = 40) -> list[Trajectory]:
    """z⁺ = z + 0.1 y + 0.05 y² + 0.02 u, y⁺ = 0.8 y: [1, z, y, y²] is invariant (u entering
    linearly), and z enters nothing but itself."""
    rng = np.random.default_rng(3)
    out = []
    for _ in range(n_rollouts):
        u = rng.uniform(-1, 1, steps)
        s = np.empty((steps + 1, 2))
        s[0] = rng.uniform(-1, 1, 2)
        for k in range(steps):
            z, y = s[k]
            s[k + 1] = z + 0.1 * y + 0.05 * y**2 + 0.02 * u[k], 0.8 * y
        out.append(Trajectory(s, u[:, None], dt=0.1))
    return out


def test_a_system_linear_in_the_position_is_recovered_exactly():
    train, test = _translation_invariant_rollouts()[:4], _translation_invariant_rollouts()[4:]
    model = PQEDMD("legendre", p=3, q=1.0, linear_states=[0]).fit(train)
    z_only_alone = model.indices_[:, 0].sum() == 1  # z is in one observable: itself
    assert z_only_alone and model.indices_.shape[0] == 4  # 1, z, y, y²
    assert model.score(test)["max_abs"] < 1e-10
    # Without the restriction the set holds z y and z² too (the same predictions here, where
    # the data are exact; on data that do not pin them down, those products are what drift).
    assert PQEDMD("legendre", p=3, q=1.0).fit(train).indices_.shape[0] == 6


def test_replace_mode_maps_the_state_to_its_embedded_column():
    rng = np.random.default_rng(0)
    trajs = [
        Trajectory(rng.normal(size=(60, 3)), rng.normal(size=(59, 1)), dt=0.1) for _ in range(4)
    ]
    model = PQEDMD(p=4, trig=[1], trig_mode="replace", linear_states=[2]).fit(trajs)
    col = model.embedding_.state_output_indices[2]  # state 2 is column 1: θ (state 1) is gone
    assert col == 1
    alpha = model.indices_initial_
    assert np.all((alpha[:, col] == 0) | (alpha.sum(axis=1) == 1))
    assert (alpha[:, col] == 1).sum() == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"linear_states": [3]}, r"linear_states: 3 is not a state index \(valid: 0 \.\. 2\)"),
        ({"linear_states": [0, 0]}, "linear_states repeat"),
        (
            {"linear_states": [1], "trig": [1], "trig_mode": "replace"},
            "state 1 is an angle replaced by its cos and sin",
        ),
    ],
)
def test_bad_linear_states_are_named(kwargs, message):
    rng = np.random.default_rng(1)
    trajs = [Trajectory(rng.normal(size=(30, 3)), rng.normal(size=(29, 1)), dt=0.1)] * 2
    with pytest.raises(ValueError, match=message):
        PQEDMD(p=3, **kwargs).fit(trajs)


def test_save_and_load_keep_linear_states(tmp_path):
    train = _translation_invariant_rollouts()[:4]
    model = PQEDMD("legendre", p=3, linear_states=[0], inputs="bilinear").fit(train)
    loaded = PQEDMD.load(model.save(tmp_path / "m.npz"))
    assert list(loaded.linear_states) == [0]
    x0 = train[0].states[0]
    np.testing.assert_array_equal(
        loaded.predict(x0, train[0].inputs), model.predict(x0, train[0].inputs)
    )


def test_the_sweep_reports_the_restricted_basis_sizes():
    rolls = _translation_invariant_rollouts()
    res = sweep(
        rolls[:4], rolls[4:], families=["legendre"], p=[3, 4], q=[1.0],
        model_kw={"linear_states": [0]}, keep_models=True, progress=False,
    )  # fmt: skip
    assert res.models
    for row in res.table:
        model = res.models.get(row["id"])
        if model is not None:
            assert row["n_initial"] == model.indices_initial_.shape[0]
    assert {r["n_initial"] for r in res.table} == {4, 5}  # 1 z y y² (+ y³ at p = 4)
