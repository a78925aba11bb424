"""The benchmark's pykoop pipelines are configured right, and its scorer computes pykoop's."""

from __future__ import annotations

import numpy as np
import pytest

pykoop = pytest.importorskip("pykoop")
pytestmark = pytest.mark.slow  # the bench extra, and several pykoop fits

from _toy_systems import bilinear_rollout  # noqa: E402

from koopman_models import PQEDMD  # noqa: E402
from koopman_pendulum.bench.methods import pykoop_fit, pykoop_predictor  # noqa: E402
from koopman_pendulum.bench.protocols import protocol_data  # noqa: E402
from koopman_pendulum.bench.pykoop_pipelines import (  # noqa: E402
    make_pipeline,
    pipeline_matrix,
    pykoop_score,
)


def _tuples(trajs):
    return [(t.states, t.inputs, t.dt) for t in trajs]


@pytest.fixture(scope="module")
def bilinear_system():
    rng = np.random.default_rng(3)
    train = [bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 60)) for _ in range(4)]
    test = [bilinear_rollout(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 200)) for _ in range(2)]
    return _tuples(train), _tuples(test)


def test_both_bilinear_models_recover_an_exactly_bilinear_system(bilinear_system):
    """x⁺ = A x + B u + u N x: ours (``inputs="bilinear"``) and the bench's pykoop bilinear
    pipeline (order 1, no angle) both predict held-out rollouts to 1e-8; pykoop's polynomial
    pipeline of order 1 (linear in u) cannot."""
    train, test = bilinear_system
    # no clipping of the re-lifted state: the test rollouts leave the training range a little
    ours = PQEDMD(family="legendre", p=2, q=1.0, inputs="bilinear", relift_margin=None)
    ours.fit(train)
    kp = make_pipeline("bilinear", 1, 0.0, angles=())
    kp.fit(pipeline_matrix(train), n_inputs=1, episode_feature=True)
    assert (kp.n_states_out_, kp.n_inputs_out_) == (2, 3)  # [x], [u, u x1, u x2]
    linear = make_pipeline("polynomial", 1, 0.0, angles=())
    linear.fit(pipeline_matrix(train), n_inputs=1, episode_feature=True)
    for s, u, _ in test:
        for relift in (True, False):
            err = np.abs(pykoop_predictor(kp, relift)(s[0], u) - s).max()
            assert err < 1e-8, relift
            assert np.abs(pykoop_predictor(linear, relift)(s[0], u) - s).max() > 1e-3
        for predictor in ("lifted", "relifted"):
            assert np.abs(ours.predict(s[0], u, predictor=predictor) - s).max() < 1e-8


def test_bench_pipeline_is_the_bilinear_one():
    """The bench's fit (angle preprocessing, split + BilinearInputLiftingFn) lifts the input as
    ``[u, u ψ(x)]``: as many lifted inputs as lifted states plus one."""
    data = protocol_data("upright", 0, quick=True)
    kp = pykoop_fit(data["train"], 2, 0.0, lifting="bilinear")
    # θ -> cos θ, sin θ: 5 features, 20 monomials of degree 1-2
    assert kp.n_states_out_ == 20 and kp.n_inputs_out_ == 21
    names = [type(step).__name__ for _, step in kp.lifting_functions]
    assert names == ["AnglePreprocessor", "SplitPipeline", "BilinearInputLiftingFn"]


@pytest.mark.parametrize("lifting", ["polynomial", "bilinear"])
@pytest.mark.parametrize("relift", [True, False])
def test_score_wrapper_agrees_with_pykoops_scorer(lifting, relift):
    """On a fixed case (upright data), the wrapper in pykoop's alignment and without angle
    wrapping gives exactly ``KoopmanPipeline.make_scorer(...)`` of the pipeline, for the whole
    episode and for ``n_steps``; aligned (x̂_k against x_k) it is the negative MSE."""
    data = protocol_data("upright", 0, quick=True)
    kp = pykoop_fit(data["train"], 2, 1e-6, lifting=lifting)
    X = pipeline_matrix(data["test"])
    predict = pykoop_predictor(kp, relift)
    for n_steps in (None, 10):
        want = pykoop.KoopmanPipeline.make_scorer(n_steps=n_steps, relift_state=relift)(kp, X)
        got = pykoop_score(predict, data["test"], n_steps=n_steps, angles=(), pykoop_alignment=True)
        assert got == pytest.approx(want, rel=1e-12, abs=0)
        if relift and n_steps is None:
            assert want == kp.score(X)  # KoopmanPipeline.score: this scorer
    errors = np.concatenate([predict(s[0], u)[1:] - s[1:] for s, u, _ in data["test"]])
    errors[:, 2] = (errors[:, 2] + np.pi) % (2 * np.pi) - np.pi  # θ on the circle
    assert pykoop_score(predict, data["test"]) == pytest.approx(-np.mean(errors**2), rel=1e-12)


def test_score_wrapper_measures_angles_on_the_circle():
    """A prediction 2π off in θ scores as a perfect one; a diverged one scores NaN."""
    rng = np.random.default_rng(0)
    s = rng.normal(size=(20, 4))
    u = rng.normal(size=(19, 1))
    shifted = lambda x0, uu: s + np.array([0, 0, 2 * np.pi, 0])  # noqa: E731
    assert pykoop_score(shifted, [(s, u, 0.01)]) == pytest.approx(0.0, abs=1e-20)
    assert np.isnan(pykoop_score(lambda x0, uu: np.full_like(s, np.inf), [(s, u, 0.01)]))
