"""koopman_pendulum.rl.distributed: the rl job's units on a 2-worker Dask LocalCluster.

Every unit done with the worker recorded; the deterministic (classical-controller) units equal
the local run's; resume across backends; a worker killed mid-unit costs that unit only.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from koopman_pendulum.reporting import write_json  # noqa: E402
from koopman_pendulum.rl.config import QUICK  # noqa: E402
from koopman_pendulum.rl.distributed import (  # noqa: E402
    LOCAL_WORKER,
    UnitsFailed,
    rl_unit_specs,
    run_rl_units,
    run_units,
)

TASKS = ("balance", "swingup")
#: Cheap deterministic units: 2 seedless controllers, 2 Koopman LQRs on the quick models.
METHODS = ("lqr", "koopman_lqr", "energy_swingup", "energy_koopman_lqr")


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    # Workers inherit the environment: their scratch folders go to a temporary folder.
    os.environ["KOOPMAN_PENDULUM_SCRATCH"] = str(tmp_path_factory.mktemp("scratch"))
    cluster = distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


def _args(out: Path) -> argparse.Namespace:
    return argparse.Namespace(
        out=out, force=False, stress=False, torch_threads=1, no_progress=True, scheduler=None
    )


def _units(out: Path) -> dict[str, dict]:
    return {
        p.stem: json.loads(p.read_text(encoding="utf-8"))
        for p in sorted((out / "units").glob("*.json"))
    }


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (out / "units").glob("*.json")}


def test_the_specs_follow_the_jobs_units(tmp_path):
    names = [s["name"] for s in rl_unit_specs(_args(tmp_path), QUICK, TASKS, METHODS)]
    assert names == [
        "balance__lqr__seedless",
        "balance__koopman_lqr__seed0__N1000",
        "swingup__energy_swingup__seedless",
        "swingup__energy_koopman_lqr__seed0__N1000",
    ]


@pytest.mark.slow
def test_quick_units_on_a_cluster_equal_the_local_run_and_resume_across_backends(client, tmp_path):
    local_out, cluster_out = tmp_path / "local", tmp_path / "cluster"
    assert run_rl_units(_args(local_out), QUICK, TASKS, METHODS) == "local"
    backend = run_rl_units(_args(cluster_out), QUICK, TASKS, METHODS, scheduler=client)
    assert backend == f"dask:{client.scheduler.address}"

    local, remote = _units(local_out), _units(cluster_out)
    assert set(remote) == set(local) and len(remote) == 4
    assert all("unit_cpu_time" in u for u in remote.values())  # computed, no hidden cache
    scratch = Path(os.environ["KOOPMAN_PENDULUM_SCRATCH"])
    assert not list(scratch.glob("koopman_pendulum_rl_*/*"))  # the workers' scratch is removed
    workers = set(client.scheduler_info()["workers"])
    for name, unit in remote.items():
        assert unit["worker"] in workers, name
        assert local[name]["worker"] == LOCAL_WORKER
        for key in ("final", "signature", "real_steps", "controller", "open_loop"):
            assert unit.get(key) == local[name].get(key), (name, key)
        timeless = [
            {k: v for k, v in u["evaluation"].items() if k != "wall_time"}
            for u in (unit, local[name])
        ]
        assert timeless[0] == timeless[1], name  # returns, lengths, successes, terminations

    # resume: nothing reruns, on either backend, whichever backend ran the units
    for out in (cluster_out, local_out):
        before = _mtimes(out)
        run_rl_units(_args(out), QUICK, TASKS, METHODS, scheduler=client)
        run_rl_units(_args(out), QUICK, TASKS, METHODS)
        assert _mtimes(out) == before
    assert {u["worker"] for u in _units(cluster_out).values()} <= workers

    # a unit removed from the local run's folder is rerun on the cluster, only that one
    (local_out / "units" / "balance__lqr__seedless.json").unlink()
    before = _mtimes(local_out)
    run_rl_units(_args(local_out), QUICK, TASKS, METHODS, scheduler=client)
    after = _mtimes(local_out)
    assert {k: v for k, v in after.items() if k in before} == before
    rerun = _units(local_out)["balance__lqr__seedless"]
    assert rerun["worker"] in workers and rerun["final"] == local["balance__lqr__seedless"]["final"]


# -- a worker that dies mid-unit ----------------------------------------------------------------
def sleepy_unit(spec: dict) -> dict:
    """Stand-in unit: marks its start (with the pid), sleeps, returns a pure value."""
    folder = Path(spec["dir"])
    (folder / f"{spec['name']}.{os.getpid()}.started").write_text("", encoding="utf-8")
    time.sleep(spec["sleep"])
    return {"value": 10 * spec["x"], "pid": os.getpid()}


def failing_unit(spec: dict) -> dict:
    if spec["x"] == 1:
        raise ValueError("boom")
    return {"value": spec["x"]}


@pytest.mark.slow
def test_a_killed_worker_costs_its_unit_only(client, tmp_path):
    done_calls: list[str] = []

    def on_done(spec, unit):
        done_calls.append(spec["name"])
        write_json(tmp_path / f"{spec['name']}.json", unit)

    specs = [
        {"name": "fast", "x": 1, "sleep": 0.0, "dir": str(tmp_path)},
        {"name": "slow", "x": 2, "sleep": 6.0, "dir": str(tmp_path)},
    ]
    result: dict = {}
    thread = threading.Thread(
        target=lambda: result.update(
            run_units(specs, sleepy_unit, scheduler=client, on_done=on_done)
        )
    )
    thread.start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        started = list(tmp_path.glob("slow.*.started"))
        if started and (tmp_path / "fast.json").is_file():
            break
        time.sleep(0.05)
    else:
        pytest.fail("the units did not start")
    fast_mtime = (tmp_path / "fast.json").stat().st_mtime_ns
    victim = int(started[0].name.split(".")[1])
    os.kill(victim, signal.SIGKILL)  # the worker process running "slow"
    thread.join(timeout=120)
    assert not thread.is_alive()

    assert result["slow"]["value"] == 20 and result["fast"]["value"] == 10
    assert result["slow"]["pid"] != victim  # rerun elsewhere (the other or a restarted worker)
    assert len(list(tmp_path.glob("slow.*.started"))) == 2
    assert len(list(tmp_path.glob("fast.*.started"))) == 1  # the finished unit never reran
    assert done_calls.count("fast") == 1 and done_calls.count("slow") == 1
    assert (tmp_path / "fast.json").stat().st_mtime_ns == fast_mtime
    workers = set(client.scheduler_info()["workers"])
    assert json.loads((tmp_path / "slow.json").read_text())["worker"] in workers


@pytest.mark.slow
def test_a_failing_unit_is_reported_after_the_others_finished(client, tmp_path):
    got: list[str] = []
    specs = [{"name": f"u{x}", "x": x} for x in range(3)]
    with pytest.raises(UnitsFailed, match="u1") as info:
        run_units(
            specs,
            failing_unit,
            scheduler=client,
            on_done=lambda s, u: got.append(s["name"]),
            retries=1,
        )
    assert sorted(got) == ["u0", "u2"]
    assert "boom" in info.value.failures["u1"]


def test_local_run_units_in_order_with_the_local_worker():
    seen = []
    out = run_units(
        [{"name": "b", "x": 2}, {"name": "a", "x": 0}],
        failing_unit,
        on_done=lambda s, u: seen.append((s["name"], u["worker"])),
    )
    assert list(out) == ["b", "a"] and seen == [("b", "local"), ("a", "local")]
    with pytest.raises(ValueError, match="duplicate"):
        run_units([{"name": "a"}, {"name": "a"}], failing_unit)


def test_an_unreachable_scheduler_is_one_line_and_exit_code_2(tmp_path, capsys):
    import dask

    from koopman_pendulum.cli import main

    argv = ["rl", "--quick", "--out", str(tmp_path / "rl"), "--method", "lqr", "--task", "balance"]
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = main([*argv, "--no-progress", "--scheduler", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("koopman-pendulum rl: error: argument --scheduler: cannot reach")
    assert not list((tmp_path / "rl" / "units").glob("*.json"))  # no unit was run


@pytest.mark.slow
def test_the_cluster_bench_refuses_no_workers_and_reports_a_failed_run(tmp_path, capsys):
    from _scripts import load_script

    bench = load_script("bench_rl_cluster")
    with pytest.raises(SystemExit) as exc:
        bench.main(["--workers", "0"])
    assert exc.value.code == 2 and "at least 1" in capsys.readouterr().err
    # a run that fails raises with the job's own message instead of timing the failure
    with pytest.raises(RuntimeError, match=r"(?s)--task nosuch failed.*invalid choice"):
        bench.time_quick_run(tmp_path / "out", "--task", "nosuch")
