"""``koopman-pendulum fit --scheduler ADDRESS``: the blocked fits' blocks reduced on a Dask
cluster (a 2-worker LocalCluster here), the same model as the local blocked fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from koopman_models import PQEDMD
from koopman_pendulum.cli import main
from tests import test_fit_log
from tests.test_fit_log import fit_argv
from tests.test_fit_log_streaming import write_parquet

distributed = pytest.importorskip("distributed")

#: The 5 encoder-read excitation rollouts of 150 samples of the fit job's tests.
table = test_fit_log.table
#: A small grid: two bases, plain and clipped fits.
GRID = ("--p", "2,3", "--q", "1.0", "--fit-mode", "blocked")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.slow
def test_fit_with_numpy_data_and_a_client_reduces_on_the_cluster(cluster):
    from tests.test_blocked_fit import bilinear_data

    train = bilinear_data(3, n_traj=3, steps=400)
    kw = dict(family="hermite", p=3, q=1.0, inputs="bilinear")
    local = PQEDMD(**kw).fit(train, block_rows=97)
    before = cluster.scheduler.transition_counter
    with distributed.Client(cluster) as client:
        remote = PQEDMD(**kw).fit(train, block_rows=97, client=client)
    assert cluster.scheduler.transition_counter > before  # tasks ran on the cluster
    for name in ("A_", "B_", "N_", "C_"):
        assert _rel(getattr(remote, name), getattr(local, name)) <= 1e-10, name


@pytest.mark.slow
def test_fit_job_on_a_parquet_folder_with_a_scheduler_equals_the_local_fit(
    tmp_path, table, cluster
):
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):
        write_parquet(folder / f"part-{k}.parquet", table[250 * k : 250 * (k + 1)])
    assert main(fit_argv(folder, tmp_path / "local", *GRID)) == 0
    before = cluster.scheduler.transition_counter
    address = cluster.scheduler_address
    assert main(fit_argv(folder, tmp_path / "dask", *GRID, "--scheduler", address)) == 0
    assert cluster.scheduler.transition_counter > before
    info = json.loads((tmp_path / "dask" / "fit.json").read_text())
    assert info["data"]["fit"]["scheduler"] == address
    assert info["data"]["fit"]["mode"] == "blocked"
    local = PQEDMD.load(tmp_path / "local" / "model.npz")
    remote = PQEDMD.load(tmp_path / "dask" / "model.npz")
    for name in ("A_", "B_", "C_"):
        assert _rel(getattr(remote, name), getattr(local, name)) <= 1e-10, name


@pytest.mark.slow
def test_a_stored_log_is_read_by_the_workers_from_its_files(tmp_path, table, cluster, monkeypatch):
    import dataclasses

    from koopman_models.fit import blocked
    from koopman_pendulum.fit import job
    from koopman_pendulum.fit.config import DEFAULT

    monkeypatch.setattr(job, "DEFAULT", dataclasses.replace(DEFAULT, store_above_rows=0))
    log = write_parquet(tmp_path / "l.parquet", table)
    assert main(fit_argv(log, tmp_path / "local", *GRID)) == 0
    found = []
    workers_read = blocked.workers_read
    monkeypatch.setattr(
        blocked, "workers_read", lambda *a: found.append(workers_read(*a)) or found[-1]
    )
    address = cluster.scheduler_address
    assert main(fit_argv(log, tmp_path / "dask", *GRID, "--scheduler", address)) == 0
    assert found and all(found)  # the workers read the store's files, no rows were sent
    local = PQEDMD.load(tmp_path / "local" / "model.npz")
    remote = PQEDMD.load(tmp_path / "dask" / "model.npz")
    for name in ("A_", "B_", "C_"):
        assert _rel(getattr(remote, name), getattr(local, name)) <= 1e-10, name


def test_an_unreachable_scheduler_is_one_line_and_exit_code_2(tmp_path, table, capsys, monkeypatch):
    import koopman_pendulum.fit.stages as stages

    monkeypatch.setattr(stages, "SCHEDULER_TIMEOUT_S", 1)  # nothing listens there: no wait
    log = write_parquet(tmp_path / "l.parquet", table)
    argv = fit_argv(log, tmp_path / "o", *GRID, "--scheduler", "tcp://127.0.0.1:9")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "argument --scheduler: cannot reach the Dask scheduler 'tcp://127.0.0.1:9'" in err
    assert not (tmp_path / "o").exists()
    assert main([*argv[:-2], "--scheduler", "tcp://x:1", "--fit-mode", "memory"]) == 2
    assert "drop --fit-mode memory" in capsys.readouterr().err
