"""Rig controllers: design on a fitted model, export, reload bit for bit, the standalone runtime."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.controller_files import load_controller, save_controller
from agents.evaluation import simulate
from agents.lqr import KoopmanLQR, LinearizedLQR
from agents.mpc import KoopmanMPC
from agents.rig_design import RuntimePolicy, design_rig_lqr, design_rig_mpc, upright_check
from agents.runtime import LinearMPC, RuntimeFileError, load_runtime
from koopman_models.pq_edmd import PQEDMD
from koopman_pendulum.cli import main
from pendulum_env.control_data import collect_upright_rollouts

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model() -> PQEDMD:
    """A bilinear trig model fitted on simulator logs around the upright."""
    return PQEDMD(family="legendre", p=2, q=1.0, trig=[2], inputs="bilinear").fit(
        collect_upright_rollouts(150, seed=0)
    )


@pytest.fixture(scope="module")
def model_file(model: PQEDMD, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return model.save(tmp_path_factory.mktemp("m") / "model.npz")


def _observations(n: int = 40) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.normal(scale=[0.2, 0.3, 0.15, 0.5], size=(n, 4))


def _starts() -> np.ndarray:
    starts = np.zeros((6, 4))
    starts[:, 2] = [-0.15, -0.1, -0.05, 0.05, 0.1, 0.15]
    return starts


@pytest.mark.parametrize("kind", ["lqr", "mpc"])
def test_rig_design_on_fitted_model_stabilises_the_simulator(model: PQEDMD, kind: str) -> None:
    design = (design_rig_mpc if kind == "mpc" else design_rig_lqr)(model, track_limit=0.5)
    assert design.check.ok, design.check.messages
    assert np.abs(design.closed_loop_eigenvalues).max() < 1.0
    res = simulate(RuntimePolicy(design.controller), _starts(), duration=10.0)
    assert res.success.all(), res.success


def test_bryson_weights_follow_the_rig_not_the_nominal_q(model: PQEDMD) -> None:
    narrow = design_rig_lqr(model, track_limit=0.25)
    wide = design_rig_lqr(model, track_limit=1.0)
    assert narrow.Q[0, 0] == pytest.approx(16.0) and wide.Q[0, 0] == pytest.approx(1.0)
    # the hold angle of the true plant, G / ((M + m) g) = 0.63 rad, within the model's error
    assert 0.4 < narrow.scales["theta"] < 0.9


def test_upright_check_flags_a_biased_model(model: PQEDMD) -> None:
    assert upright_check(model, np.zeros(4), np.zeros(1), 1.0).is_equilibrium
    biased = PQEDMD.from_state(model.get_state())
    biased.A_ = biased.A_.copy()
    c0 = biased.constant_index_
    rows = np.flatnonzero(np.abs(biased.C_[3]) > 0)  # observables that carry ω
    biased.A_[rows, c0] += 0.05 / biased.C_[3, rows].sum()
    check = upright_check(biased, np.zeros(4), np.zeros(1), 1.0)
    assert not check.is_equilibrium and "not an equilibrium" in check.messages[0]


@pytest.mark.parametrize("iterations, tol", [(60, 0.02), (400, 1e-3)])
def test_runtime_mpc_agrees_with_osqp(model: PQEDMD, iterations: int, tol: float) -> None:
    import osqp
    import scipy.sparse as sp

    mpc: LinearMPC = design_rig_mpc(model, track_limit=0.5, iterations=iterations).controller
    rows = sp.csc_matrix(np.vstack([np.eye(mpc.n_blocks), mpc.track_rows]))
    for e in ([0.05, 0.0, 0.1, 0.0], [-0.1, 0.2, -0.05, 0.3], [0.2, 0.4, 0.15, -0.3]):
        e = np.asarray(e)
        U, _ = mpc.plan(e)
        xf = mpc.track_free @ e
        lo = np.concatenate([np.full(mpc.n_blocks, -1.0), -mpc.track_max - xf])
        hi = np.concatenate([np.full(mpc.n_blocks, 1.0), mpc.track_max - xf])
        solver = osqp.OSQP()
        solver.setup(sp.csc_matrix(np.triu(mpc.H)), mpc.F @ e, rows, lo, hi, verbose=False,
                     eps_abs=1e-10, eps_rel=1e-10, max_iter=50000, polishing=True)  # fmt: skip
        ref = solver.solve(raise_error=False)
        assert ref.info.status == "solved"
        assert abs(U[0, 0] - ref.x[0]) < tol  # the applied input
        if iterations >= 400:
            np.testing.assert_allclose(U[0], ref.x, atol=tol)


@pytest.mark.parametrize("kind", ["linearized", "koopman_lqr", "koopman_mpc", "runtime_mpc"])
def test_saved_controller_gives_the_same_actions_bit_for_bit(
    model: PQEDMD, kind: str, tmp_path: Path
) -> None:
    ctrl = {
        "linearized": lambda: LinearizedLQR(),
        "koopman_lqr": lambda: KoopmanLQR(model),
        "koopman_mpc": lambda: KoopmanMPC(model, horizon=12, block=3),
        "runtime_mpc": lambda: RuntimePolicy(design_rig_mpc(model, track_limit=0.5).controller),
    }[kind]()
    path = save_controller(ctrl, tmp_path / "c")
    loaded = load_controller(path)
    obs = _observations()
    assert type(loaded) is type(ctrl)
    np.testing.assert_array_equal(loaded.predict(obs)[0], ctrl.predict(obs)[0])
    for o in obs[:5]:  # one at a time too
        np.testing.assert_array_equal(loaded.predict(o)[0], ctrl.predict(o)[0])


def test_constrained_mpc_save_load_same_action_sequence(model: PQEDMD, tmp_path: Path) -> None:
    pytest.importorskip("osqp")
    from agents.constrained_mpc import ConstrainedKoopmanMPC

    ctrl = ConstrainedKoopmanMPC(model, track_limit=0.5, horizon=20, block=5)
    loaded = load_controller(save_controller(ctrl, tmp_path / "mpc.npz"))
    obs = _observations(15)
    seq = []
    for c in (ctrl, loaded):
        state, actions = None, []
        for k, o in enumerate(obs):
            a, state = c.predict(o[None], state, np.array([k == 0]))
            actions.append(a)
        seq.append(np.concatenate(actions))
    np.testing.assert_array_equal(seq[0], seq[1])


def test_truncated_controller_file_is_refused_with_its_path(model: PQEDMD, tmp_path: Path) -> None:
    path = save_controller(KoopmanLQR(model), tmp_path / "c.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=str(path)):
        load_controller(path)
    doc = tmp_path / "controller.json"
    doc.write_text('{"format": "koopman-pendulum.controller", "version": 1, "ki')
    with pytest.raises(RuntimeFileError, match=str(doc)):
        load_runtime(doc)


def _with_header(path: Path, out: Path, changes: dict[str, object] | None) -> Path:
    """A copy of the controller file ``path`` at ``out``, its JSON header updated with
    ``changes`` (None: without the header)."""
    with np.load(path) as npz:
        members = {k: npz[k] for k in npz.files}
    header = json.loads(str(members.pop("__controller__")))
    if changes is not None:
        members["__controller__"] = np.array(json.dumps({**header, **changes}))
    np.savez(out, **members)
    return out


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"format": "other.format"}, "format is 'other.format', expected 'agents.controller'"),
        ({"version": 7}, "version 7 is not supported (this package reads versions 1)"),
        ({"kind": "Nothing"}, "unknown kind 'Nothing'"),
        (None, "the '__controller__' entry is missing"),
    ],
)
def test_controller_file_with_a_foreign_header_is_refused_with_its_path(
    tmp_path: Path, changes: dict[str, object] | None, problem: str
) -> None:
    saved = save_controller(LinearizedLQR(), tmp_path / "c.npz")
    edited = _with_header(saved, tmp_path / "edited.npz", changes)
    with pytest.raises(ValueError) as excinfo:
        load_controller(edited)
    assert str(edited) in str(excinfo.value) and problem in str(excinfo.value)


def test_controller_with_options_that_are_not_json_is_not_written(tmp_path: Path) -> None:
    ctrl = LinearizedLQR()
    ctrl.dt = float("nan")  # NaN has no JSON form
    with pytest.raises(ValueError, match="cannot save the LinearizedLQR: its options are not JSON"):
        save_controller(ctrl, tmp_path / "c.npz")
    assert not list(tmp_path.iterdir())


def test_cli_lqr_model_writes_controller_json_and_runtime_reloads_it(
    model: PQEDMD, model_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rig"
    code = main(["lqr", "--model", str(model_file), "--track-limit", "0.5", "--out", str(out)])
    assert code == 0
    doc = json.loads((out / "controller.json").read_text())
    assert np.array(doc["K"]).shape == (1, 4) and doc["state_names"] == ["x", "v", "theta", "omega"]
    assert len(doc["model"]["sha256"]) == 64 and doc["dt"] == model.dt_
    ctrl = load_runtime(out / "controller.json")
    expected = design_rig_lqr(model, track_limit=0.5).controller
    obs = _observations()
    np.testing.assert_array_equal(ctrl.step(obs), expected.step(obs))
    assert (out / "predicted_response.png").is_file()
    sim = json.loads((out / "simulator.json").read_text())
    small = np.abs(sim["start_angles"]) <= 0.15 + 1e-9
    assert np.asarray(sim["success"])[small].all(), sim
    assert load_controller(out / "controller.npz").predict(obs)[0].shape == (len(obs), 1)


def test_cli_lqr_refuses_a_model_of_another_dimension(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(80, 2)) * 0.1, axis=0)
    path = PQEDMD(p=2).fit((x, rng.normal(size=79), 0.01)).save(tmp_path / "m2.npz")
    code = main(["lqr", "--model", str(path), "--track-limit", "0.5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "2 states" in err
    assert not (tmp_path / "o").exists()


def test_runtime_imports_without_gymnasium_torch_or_the_project(tmp_path: Path) -> None:
    doc = {"format": "koopman-pendulum.controller", "version": 1, "kind": "lqr",
           "K": [[1.0, 2.0, 30.0, 4.0]], "x_op": [0, 0, 0, 0],
           "u_op": [0.0], "u_min": [-1.0], "u_max": [1.0],
           "angle_states": [2], "dt": 0.01}  # fmt: skip
    (tmp_path / "c.json").write_text(json.dumps(doc))
    script = f"""
import importlib.abc, importlib.util, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {{"gymnasium", "torch", "scipy", "koopman_models",
                                   "pendulum_env", "koopman_pendulum", "stable_baselines3"}}:
            raise ImportError("blocked: " + name)
sys.meta_path.insert(0, Block())
spec = importlib.util.spec_from_file_location("runtime", {str(ROOT / "agents" / "runtime.py")!r})
rt = importlib.util.module_from_spec(spec); spec.loader.exec_module(rt)
u = rt.load_runtime({str(tmp_path / "c.json")!r}).step([0.0, 0.0, 0.1, 0.0])
assert abs(u[0] + 1.0) < 1e-12, u  # -30 * 0.1 = -3, clipped
import agents.runtime
print("ok")
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": ""})  # fmt: skip
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_runtime_lqr_single_observation_path_matches_the_batch_path() -> None:
    """The rig loop's one-observation path gives the general path's commands bit for bit."""
    from agents.runtime import LinearFeedback

    rng = np.random.default_rng(4)
    law = LinearFeedback(rng.normal(size=(2, 4)), [0.1, 0.0, np.pi, 0.0], [0.05, -0.02],
                         [-0.5, -1.0], [0.7, 1.0], angle_states=(2,), dt=0.01)  # fmt: skip
    obs = rng.normal(size=(500, 4)) * [0.2, 0.5, 20.0, 3.0]  # angles many turns away
    batch = np.array([law.step(o[None, :])[0] for o in obs])  # (1, n): the general path
    single = np.array([law.step(o) for o in obs])
    np.testing.assert_array_equal(single, batch)
    np.testing.assert_allclose(law.step(obs), batch, rtol=1e-13, atol=1e-15)
    assert np.any(batch == 0.7) and np.any(batch == -0.5)  # the bounds were active
    with pytest.raises(ValueError, match="finite"):
        law.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        law.step(np.zeros(3))
