"""Mirror symmetry as a prior (PQEDMD(symmetry=...), koopman_models.fit.symmetry): the fit on the
rollouts with their mirror images is the fit on the explicitly mirrored data, the fitted model is
equivariant, an odd system is learned from one-sided data, angles keep their branch, the
parameter survives save / load, and bad values are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from koopman_models import PQEDMD, Trajectory
from koopman_models.fit.symmetry import check_symmetry, mirror_trajectory, with_mirror_images
from koopman_models.selection.cv import cross_validated_sweep

ODD = ((-1, -1), (-1,))


def odd_rollout(x0, u) -> Trajectory:
    """x1+ = 0.9 x1 + 0.1 u, x2+ = 0.8 x2 + 0.2 x1³ + 0.05 u: odd, f(-x, -u) = -f(x, u)."""
    xs = [np.asarray(x0, float)]
    for uk in u:
        x1, x2 = xs[-1]
        xs.append(np.array([0.9 * x1 + 0.1 * uk, 0.8 * x2 + 0.2 * x1**3 + 0.05 * uk]))
    return Trajectory(np.array(xs), np.asarray(u)[:, None], dt=0.1)


def one_sided(seed: int, n: int = 4) -> list[Trajectory]:
    """Rollouts that stay at x1 > 0 (positive starts and inputs)."""
    rng = np.random.default_rng(seed)
    return [odd_rollout(rng.uniform(0.2, 1.0, 2), rng.uniform(0.0, 1.0, 40)) for _ in range(n)]


def test_the_fit_equals_the_fit_on_explicitly_mirrored_data():
    train = one_sided(0)
    mirrored = train + [Trajectory(-t.states, -t.inputs, dt=t.dt) for t in train]
    kw = {"family": "legendre", "p": 4, "q": 1.0, "inputs": "bilinear"}
    a = PQEDMD(**kw, symmetry=ODD).fit(train)
    b = PQEDMD(**kw).fit(mirrored)
    assert a.n_samples_ == b.n_samples_ == 2 * sum(t.n_steps for t in train)
    for name in ("A", "B", "N", "C"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-12)


def test_an_odd_system_is_learned_from_one_sided_data():
    """x1³ lies in the basis: exact on the side it saw either way, but only the mirrored fit
    keeps the scaling box symmetric and so predicts the unseen side."""
    test = [
        odd_rollout(-x0, -u)
        for x0, u in [
            (np.array([0.5, 0.3]), np.linspace(0, 0.8, 40)),
            (np.array([0.9, 0.1]), np.full(40, 0.4)),
        ]
    ]
    kw = {"family": "legendre", "p": 4, "q": 1.0, "predictor": "relifted", "relift_margin": 0.25}
    with_mirror = PQEDMD(**kw, symmetry=ODD).fit(one_sided(1))
    without = PQEDMD(**kw).fit(one_sided(1))
    assert with_mirror.score(test)["max_abs"] < 1e-8
    assert without.score(test)["max_abs"] > 1e-2  # clipped to the one-sided box


def test_the_fitted_model_is_equivariant():
    rng = np.random.default_rng(3)
    train = [odd_rollout(rng.uniform(0, 1, 2), rng.uniform(-0.2, 1, 30)) for _ in range(4)]
    model = PQEDMD("chebyshev_t", p=3, q=0.9, inputs="bilinear", symmetry=ODD).fit(train)
    x0, u = np.array([0.4, -0.2]), rng.uniform(-0.5, 0.5, (25, 1))
    np.testing.assert_allclose(model.predict(-x0, -u), -model.predict(x0, u), atol=1e-10)


def test_a_mirrored_angle_keeps_the_branch_of_the_data():
    theta = np.pi + 0.3 * np.sin(np.linspace(0, 6, 50))  # swinging around hanging
    states = np.column_stack([np.zeros(50), np.zeros(50), theta, np.gradient(theta)])
    traj = Trajectory(states, np.zeros((49, 1)), dt=0.01)
    g = check_symmetry(((-1, -1, -1, -1), (-1,)), 4, 1)
    m = mirror_trajectory(traj, g, angles=[2])
    np.testing.assert_allclose(m.states[:, 2], 2 * np.pi - theta)  # near π, not near -π
    np.testing.assert_allclose(mirror_trajectory(traj, g).states[:, 2], -theta)  # not an angle
    assert with_mirror_images([traj], None) == [traj]


def test_the_symmetry_is_saved_and_loaded(tmp_path):
    model = PQEDMD("hermite", p=3, q=1.0, symmetry=ODD).fit(one_sided(2))
    loaded = PQEDMD.load(model.save(tmp_path / "m.npz"))
    assert loaded.symmetry == [[-1.0, -1.0], [-1.0]]
    x0, u = np.array([0.3, 0.1]), np.full((10, 1), 0.2)
    np.testing.assert_array_equal(loaded.predict(x0, u), model.predict(x0, u))
    assert PQEDMD.load(loaded.save(tmp_path / "again.npz")).symmetry == loaded.symmetry


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("mirror", r"\(state_signs, input_signs\)"),
        (((-1, -1),), r"\(state_signs, input_signs\)"),
        (((-1, 0.5), (-1,)), r"only \+1 / -1, got 0.5 at position 1"),
        (((-1, -1, -1), (-1,)), "state_signs has 3 entries, the data 2 states"),
        (((-1, -1), (-1, 1)), "input_signs has 2 entries, the data 1 inputs"),
        (((-1, np.nan), (-1,)), "only"),
        (((), (-1,)), "non-empty"),
    ],
)
def test_bad_symmetries_are_refused_by_name(value, message):
    with pytest.raises(ValueError, match=message):
        PQEDMD("legendre", p=2, symmetry=value).fit(one_sided(0, 2))


def test_cross_validation_mirrors_inside_each_fold_only(monkeypatch):
    """The mirror images are made inside each fit, so a fold's training data never holds a
    held-out rollout's mirror: every fit gets original rollouts only and fits twice their pairs."""
    rolls = one_sided(4, n=4)
    fits: list[tuple[list[int], int]] = []
    original_fit = PQEDMD.fit

    def recording_fit(self, trajectories, y=None):
        out = original_fit(self, trajectories, y)
        ids = [
            next(
                i
                for i, r in enumerate(rolls)
                if r.states is t.states or np.array_equal(r.states, t.states)
            )
            for t in trajectories
        ]
        fits.append((ids, out.n_samples_))
        return out

    monkeypatch.setattr(PQEDMD, "fit", recording_fit)
    cv = cross_validated_sweep(
        rolls, 2, families=["legendre"], p=[2, 3], q=[1.0], progress=False,
        model_kw={"symmetry": ODD},
    )  # fmt: skip
    assert cv.best.symmetry == ODD
    assert cv.best.n_samples_ == 2 * sum(t.n_steps for t in rolls)
    fold_sets = [sorted(set(range(4)) - set(f)) for f in cv.folds]
    assert any(sorted(ids) == fold_sets[0] for ids, _ in fits)  # the fold sweeps ran here
    for ids, n_samples in fits:
        assert sorted(ids) in [*fold_sets, [0, 1, 2, 3]]
        assert n_samples == 2 * sum(rolls[i].n_steps for i in ids)
