"""Embeddings: the paper's eq. (15)/(17) example, inverses, jacobians, configs, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from koopman_models.bases.basis import PolynomialBasis
from koopman_models.bases.embeddings import (
    FUNCTION_REGISTRY,
    Embedding,
    FunctionEmbedding,
    IdentityEmbedding,
    TrigEmbedding,
    build_embedding,
    embedding_from_config,
)
from koopman_models.bases.indices import pq_indices


def test_paper_eq17_trig_hermite_example():
    # n = 2, x2 trigonometric, Hermite, p = 3, q = 0.7, raw (unscaled) variables.
    emb = TrigEmbedding([1], n_states=2)
    assert emb.names == ("x0", "x1", "cos(x1)", "sin(x1)")
    alpha = pq_indices(4, 3, 0.7, order="paper")
    assert alpha.shape == (15, 4)  # constant, 4 order-one, 4 squares, 6 pairs; no triples
    basis = PolynomialBasis("hermite", alpha)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(20, 2))
    x1, x2 = x[:, 0], x[:, 1]
    c, s = np.cos(x2), np.sin(x2)
    # Eq. (17) with its typos corrected (it repeats "4cos²-2, 2 sin" and omits 4 x2 cos x2,
    # eq. (15) likewise); this is the paper's listing order (x1 the fastest "digit").
    expected = np.column_stack(
        [
            np.ones_like(x1), 2 * x1, 4 * x1**2 - 2, 2 * x2, 4 * x1 * x2, 4 * x2**2 - 2,
            2 * c, 4 * x1 * c, 4 * x2 * c, 4 * c**2 - 2,
            2 * s, 4 * x1 * s, 4 * x2 * s, 4 * c * s, 4 * s**2 - 2,
        ]
    )  # fmt: skip
    np.testing.assert_allclose(basis(emb.transform(x)), expected, rtol=1e-13, atol=1e-13)
    # The graded order holds the same 15 functions, permuted.
    graded = PolynomialBasis("hermite", pq_indices(4, 3, 0.7))(emb.transform(x))
    dist = np.abs(graded[:, :, None] - expected[:, None, :]).max(axis=0)  # (15, 15)
    match = dist.argmin(axis=1)
    assert sorted(match.tolist()) == list(range(15))
    assert dist[np.arange(15), match].max() < 1e-12


def test_append_layout_and_round_trip():
    emb = TrigEmbedding(2, n_states=4, state_names=["x", "v", "theta", "omega"])
    assert emb.names == ("x", "v", "theta", "omega", "cos(theta)", "sin(theta)")
    assert emb.n_outputs == 6 and emb.n_states == 4 and emb.mode == "append"
    assert emb.angle_indices == (2,)
    assert emb.angle_output_indices == (2, 4, 5)
    assert emb.state_output_indices == (0, 1, 2, 3)
    x = np.random.default_rng(1).normal(size=(3, 7, 4)) * 4
    e = emb.transform(x)
    np.testing.assert_array_equal(e[..., :4], x)
    np.testing.assert_array_equal(e[..., 4], np.cos(x[..., 2]))
    np.testing.assert_array_equal(e[..., 5], np.sin(x[..., 2]))
    np.testing.assert_array_equal(emb.inverse(e), x)


def test_replace_mode_unwraps_through_three_pi():
    emb = TrigEmbedding([2], mode="replace", n_states=4)
    assert emb.names == ("x0", "x1", "x3", "cos(x2)", "sin(x2)")
    assert emb.state_output_indices == (0, 1, -1, 2)
    assert emb.angle_output_indices == (3, 4)
    t = np.linspace(0, 3, 301)
    theta = -0.3 + 3.0 * np.pi * t / 3  # from -0.3 through 3π - 0.3 rad
    x = np.column_stack([np.sin(t), np.cos(t), theta, np.full_like(t, np.pi)])
    e = emb.transform(x)
    assert e.shape == (301, 5)
    np.testing.assert_allclose(emb.inverse(e), x, atol=1e-12)
    # Batched trajectories (B, T, m): unwrapping along the time axis -2.
    xb = np.stack([x, x[::-1] - [0, 0, 2 * np.pi, 0]])
    xb[1, :, 2] -= 2 * np.pi * np.round((xb[1, 0, 2]) / (2 * np.pi))  # start in (-π, π]
    np.testing.assert_allclose(emb.inverse(emb.transform(xb)), xb, atol=1e-12)
    # Without unwrapping: the principal value.
    wrapped = emb.inverse(e, unwrap=False)[:, 2]
    assert np.all((wrapped > -np.pi) & (wrapped <= np.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(theta), atol=1e-12)


def test_function_embedding_values_and_composition():
    emb = FunctionEmbedding({"log(m)": (0, "log"), "tanh(v)": (1, np.tanh)}, n_states=2)
    x = np.array([[2.0, 0.5], [1.0, -3.0]])
    e = emb.transform(x)
    np.testing.assert_array_equal(e[:, :2], x)
    np.testing.assert_array_equal(e[:, 2], np.log(x[:, 0]))
    np.testing.assert_array_equal(e[:, 3], np.tanh(x[:, 1]))
    np.testing.assert_array_equal(emb.inverse(e), x)
    both = build_embedding(
        3, trig=[2], trig_mode="replace", functions={"exp(x0)": (0, "exp")},
        state_names=("a", "b", "phi"),
    )  # fmt: skip
    assert type(both) is Embedding
    assert both.names == ("a", "b", "cos(phi)", "sin(phi)", "exp(x0)")
    x3 = np.array([[0.5, 1.0, 2.0]])
    np.testing.assert_allclose(both.inverse(both.transform(x3)), x3, atol=1e-15)


def test_build_embedding_types():
    assert type(build_embedding(4)) is IdentityEmbedding
    assert type(build_embedding(4, trig=[])) is IdentityEmbedding
    assert type(build_embedding(4, trig=[2])) is TrigEmbedding
    assert type(build_embedding(4, functions={"e": (0, "exp")})) is FunctionEmbedding
    ident = build_embedding(3)
    x = np.ones((2, 3))
    np.testing.assert_array_equal(ident.transform(x), x)
    np.testing.assert_array_equal(ident.jacobian(x), np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert ident.angle_indices == () and ident.angle_output_indices == ()


def fd_jacobian(emb: Embedding, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.shape[-1]):
        dx = np.zeros(x.shape[-1])
        dx[i] = h
        cols.append((emb.transform(x + dx) - emb.transform(x - dx)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_jacobian_matches_finite_differences():
    funcs = {f"{name}(x0)": (0, name) for name in FUNCTION_REGISTRY}
    funcs["user(x1)"] = (1, lambda v: v**3 + np.sin(v))
    emb = build_embedding(3, trig=[1, 2], trig_mode="replace", functions=funcs)
    x = np.random.default_rng(2).uniform(0.2, 0.9, size=(6, 3))  # inside every domain
    jac = emb.jacobian(x)
    assert jac.shape == (6, emb.n_outputs, 3)
    np.testing.assert_allclose(jac, fd_jacobian(emb, x), rtol=1e-6, atol=1e-7)
    # user callables are differentiated by central differences: exact value 3v² + cos v.
    col = emb.names.index("user(x1)")
    np.testing.assert_allclose(jac[:, col, 1], 3 * x[:, 1] ** 2 + np.cos(x[:, 1]), rtol=1e-9)


def test_config_round_trip_through_json():
    emb = build_embedding(
        4, trig=[2], trig_mode="replace", functions={"sq": (0, "square")},
        state_names=["x", "v", "theta", "omega"],
    )  # fmt: skip
    cfg = json.loads(json.dumps(emb.get_config()))
    again = embedding_from_config(cfg)
    assert type(again) is Embedding and again.names == emb.names
    x = np.random.default_rng(3).normal(size=(5, 4))
    np.testing.assert_array_equal(again.transform(x), emb.transform(x))
    for e0 in (TrigEmbedding([0], n_states=2), IdentityEmbedding(3), TrigEmbedding([1])):
        back = Embedding.from_config(json.loads(json.dumps(e0.get_config())))
        assert type(back) is type(e0) and back.get_config() == e0.get_config()
    with pytest.raises(ValueError, match=r"callable.*cannot be saved.*registry name"):
        FunctionEmbedding({"f": (0, np.tanh)}, n_states=1).get_config()
    with pytest.raises(ValueError, match="version"):
        embedding_from_config({**cfg, "version": 99})


def test_non_finite_output_names_variable_and_sample():
    emb = FunctionEmbedding({"log(m)": (1, "log")}, n_states=2)
    x = np.array([[0.0, 1.0], [0.0, 2.0], [0.0, -1.0], [0.0, -2.0]])
    with pytest.raises(ValueError, match=r"'log\(m\)' at sample 2"):
        emb.transform(x)
    with pytest.raises(ValueError, match=r"'x0' at sample \(1, 0\)"):
        IdentityEmbedding(2).transform(np.array([[[0.0, 1.0]], [[np.inf, 1.0]]]))
    with pytest.raises(ValueError, match=r"'log\(m\)' at the single sample"):
        emb.transform(np.array([0.0, -1.0]))


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: TrigEmbedding([4], n_states=4), "trig index 4 is outside the state.*n_states=4"),
        (lambda: TrigEmbedding([-1], n_states=4), "trig index -1"),
        (lambda: TrigEmbedding([1, 1], n_states=4), "unique"),
        (lambda: TrigEmbedding([1.5], n_states=4), "integer"),
        (lambda: TrigEmbedding([1], mode="swap", n_states=4), "trig_mode"),
        (lambda: FunctionEmbedding({"f": (0, "erf")}, n_states=1), "unknown registry name 'erf'"),
        (lambda: FunctionEmbedding({"f": (3, "exp")}, n_states=2), "state index 3"),
        (lambda: FunctionEmbedding({"f": (0, 3.0)}, n_states=2), "neither"),
        (lambda: FunctionEmbedding({"x1": (0, "exp")}, n_states=2), "unique"),
        (lambda: FunctionEmbedding({}, n_states=2), "at least one"),
        (lambda: build_embedding(0), "n_states"),
        (lambda: TrigEmbedding([0], n_states=2, state_names=["a"]), "state_names"),
    ],
)
def test_bad_configurations(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_unbound_n_states_is_inferred_at_call_time():
    emb = TrigEmbedding([1])
    assert emb.transform(np.zeros((2, 3))).shape == (2, 5)
    with pytest.raises(ValueError, match="outside the state"):
        emb.transform(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="n_states is unknown"):
        _ = emb.names
    with pytest.raises(ValueError, match=r"3 components.*got 4"):
        TrigEmbedding([1], n_states=3).transform(np.zeros(4))
