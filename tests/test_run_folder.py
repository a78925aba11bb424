"""One run per output folder: lock, manifest, refusal of another run's files (run_folder)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from koopman_pendulum import run_folder as rf
from koopman_pendulum.cli import EXIT_INTERRUPTED, main

DEMO = ["demo", "--rollouts", "1", "--steps", "20"]


def _manifest(folder):
    return json.loads((folder / rf.MANIFEST_NAME).read_text())


def _one_line_exit_2(argv, capsys) -> str:
    with pytest.raises(SystemExit) as excinfo:
        main(argv)
    assert excinfo.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _run(folder, **kw):
    return rf.run_folder(folder, job=kw.pop("job", "demo"), command=["x"], options={}, **kw)


def test_the_manifest_lists_the_files_the_run_wrote(tmp_path):
    out = tmp_path / "demo"
    assert main([*DEMO, "--out", str(out), "--seed", "4"]) == 0
    manifest = _manifest(out)
    assert manifest["status"] == "complete" and manifest["job"] == "demo"
    assert manifest["seed"] == 4 and manifest["options"]["steps"] == 20
    assert manifest["command"] == ["koopman-pendulum", *DEMO, "--out", str(out), "--seed", "4"]
    assert manifest["version"]["koopman_models"]
    png = out / "excited_rollouts.png"
    assert manifest["files"] == [{"path": png.name, "bytes": png.stat().st_size}]
    assert manifest["started"] <= manifest["ended"]


def test_a_second_concurrent_run_is_refused_naming_the_pid(tmp_path, capsys):
    out = tmp_path / "busy"
    with _run(out, job="reproduce"):
        with pytest.raises(rf.FolderRefused, match="in use by another run"):
            with _run(out):
                pass
        err = _one_line_exit_2([*DEMO, "--out", str(out)], capsys)
        assert str(out) in err and f"pid {os.getpid()}" in err
    assert main([*DEMO, "--out", str(out), "--force"]) == 0  # free again once the run ended


def test_a_second_process_is_refused_while_the_lock_is_held(tmp_path):
    out = tmp_path / "busy"
    with _run(out):
        proc = subprocess.run(
            [sys.executable, "-m", "koopman_pendulum.cli", *DEMO, "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert proc.returncode == 2 and "in use by another run" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_another_runs_folder_is_refused_without_force(tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*DEMO, "--out", str(out)]) == 0
    first = _manifest(out)
    err = _one_line_exit_2([*DEMO, "--out", str(out)], capsys)
    assert "holds the files of another run" in err and first["run_id"] in err
    assert "--force" in err and "cannot resume" in err
    assert _manifest(out) == first  # the refused run changed nothing

    (out / "stale.txt").write_text("of the first run")  # listed by it: removed by --force
    first["files"].append({"path": "stale.txt", "bytes": 16})
    (out / rf.MANIFEST_NAME).write_text(json.dumps(first))
    assert main([*DEMO, "--out", str(out), "--force"]) == 0
    second = _manifest(out)
    assert not (out / "stale.txt").exists()
    assert second["replaced"]["run_id"] == first["run_id"]
    assert second["status"] == "complete" and [f["path"] for f in second["files"]] == [
        "excited_rollouts.png"
    ]


def test_files_without_a_manifest_are_refused_and_kept_with_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    err = _one_line_exit_2([*DEMO, "--out", str(out)], capsys)
    assert "1 file and no manifest.json" in err
    assert main([*DEMO, "--out", str(out), "--force"]) == 0
    manifest = _manifest(out)
    assert (out / "notes.txt").read_text() == "mine"  # not this run's, not listed anywhere
    assert [f["path"] for f in manifest["kept"]] == ["notes.txt"]
    assert "notes.txt" not in [f["path"] for f in manifest["files"]]


def test_an_interrupted_run_is_marked_failed(tmp_path, monkeypatch, capsys):
    import koopman_pendulum.demo.report as report

    def interrupted_plot(rollouts, path):
        path.write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "plot", interrupted_plot)
    out = tmp_path / "o"
    assert main([*DEMO, "--out", str(out)]) == EXIT_INTERRUPTED
    manifest = _manifest(out)
    assert manifest["status"] == "failed" and manifest["exit_code"] == EXIT_INTERRUPTED
    assert [f["path"] for f in manifest["files"]] == ["excited_rollouts.png"]
    assert "interrupted" in capsys.readouterr().err


def test_a_killed_run_stays_running_and_force_clears_what_it_wrote(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(RuntimeError):
        with _run(out, job="reproduce"):
            (out / "sub").mkdir()
            (out / "sub" / "part.csv").write_text("1")
            assert _manifest(out)["status"] == "running"
            raise RuntimeError("boom")
    assert _manifest(out)["status"] == "failed" and "boom" in _manifest(out)["error"]
    manifest = _manifest(out)
    manifest.update(status="running", files=[])  # as a SIGKILL leaves it
    (out / rf.MANIFEST_NAME).write_text(json.dumps(manifest))
    with _run(out, job="reproduce", force=True) as run:
        assert run.manifest["replaced"]["removed"] == ["sub/part.csv"]
    assert not (out / "sub").exists()


def test_a_run_that_fails_before_writing_leaves_no_trace(tmp_path):
    out = tmp_path / "new"
    with _run(out) as run:
        run.exit_code = 2
    assert not out.exists()
    out.mkdir()
    (out / "a.txt").write_text("a")
    with _run(out, force=True) as run:
        pass
    kept = _manifest(out)
    with _run(out, job="reproduce", resumable=True, resume=True) as run:
        run.exit_code = 2
    assert _manifest(out) == kept  # the earlier manifest is put back


def test_a_resumable_job_goes_on_with_its_own_folder(tmp_path):
    out = tmp_path / "rl"
    (out / "units").mkdir(parents=True)
    (out / "units" / "u.json").write_text("{}")
    with pytest.raises(rf.FolderRefused, match="--resume to go on"):
        with _run(out, job="rl", resumable=True):
            pass
    marker = {"resumable": True, "recognises": lambda folder: (folder / "units").is_dir()}
    with _run(out, job="rl", **marker) as run:  # an rl folder of before the manifests
        (out / "units" / "v.json").write_text("{}")
    first = _manifest(out)
    assert [f["path"] for f in first["kept"]] == ["units/u.json"]
    assert [f["path"] for f in first["files"]] == ["units/v.json"]
    with _run(out, job="rl", resumable=True) as run:  # its own manifest: no option needed
        assert run.manifest["resumed_from"] == first["run_id"]
    with pytest.raises(rf.FolderRefused, match="--force"):
        with _run(out, job="demo"):
            pass


def test_the_code_version_never_fails_without_git(monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(rf.subprocess, "run", no_git)
    version = rf.code_version()
    assert version["git_commit"] is None and version["git_dirty"] is None
    assert version["koopman_models"]
