"""One run per output folder: a lock, a manifest, and the refusal to mix runs.

Every job that writes an ``--out`` folder runs inside :func:`run_folder` (through
:func:`koopman_pendulum.cli.main`):

lock
    ``.koopman-pendulum.lock`` in the folder holds an exclusive :func:`fcntl.flock` for the whole
    run and the holder's pid. A second run into the same folder stops at once with
    :class:`FolderRefused` naming the folder and that pid. The kernel drops the lock when its
    process ends, however it ends, so a lock is never stale; the file itself stays (removing it
    would let two later runs lock two different files).
``manifest.json``
    run id, job, command line, code version (``koopman_models.VERSION`` and the git commit when
    there is one), seed and options, start and end time (UTC, ISO 8601), status ``running`` /
    ``complete`` / ``failed``, the files the run wrote (``files``: path relative to the folder and
    size [bytes]) and, when it went on with an earlier run's files, those it kept (``kept``).
    Written atomically at the start and at the end of the run; a run killed outright (SIGKILL,
    power loss) leaves ``running``.
refusal
    A folder that holds files of another run (another run's manifest, or files and no manifest)
    is refused unless ``force`` (the files listed in the old manifest are removed first; for a run
    that never finished, the files changed since it started) or, for a job that can resume,
    ``resume`` (the files stay and the job goes on with them). A resumable job goes on with a
    folder of its own job without being asked, and with one that ``recognises`` as its own.

A run that fails before writing anything leaves the folder as it found it (a folder it created
is removed again), so a mistake found early by a job (a bad log, a bad option) writes nothing.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import subprocess
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from koopman_pendulum.reporting import to_jsonable, write_json

try:
    import fcntl
except ImportError:  # not on Windows: runs there are not locked
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "LOCK_NAME",
    "MANIFEST_NAME",
    "FolderRefused",
    "RunFolder",
    "code_version",
    "run_folder",
]

LOCK_NAME = ".koopman-pendulum.lock"
MANIFEST_NAME = "manifest.json"
_OWN = {LOCK_NAME, MANIFEST_NAME}


class FolderRefused(Exception):
    """The output folder cannot take this run; the message is one line for the user."""


@dataclass
class RunFolder:
    """The run's folder and its manifest; set :attr:`exit_code` to the job's exit code."""

    path: Path
    manifest: dict[str, Any]
    exit_code: int = 0
    #: ``{relative path: (size [bytes], mtime [ns])}`` of the files there before the run
    before: dict[str, tuple[int, int]] = field(default_factory=dict)
    #: the manifest found in the folder, put back if this run fails without writing anything
    previous: dict[str, Any] | None = None


def code_version() -> dict[str, Any]:
    """``{"koopman_models": VERSION, "git_commit": sha or None, "git_dirty": bool or None}``.

    Git is asked with a short timeout; without git or outside a checkout both are ``None``.
    """
    from koopman_models import VERSION

    here = Path(__file__).resolve().parent
    commit = _git(here, "rev-parse", "HEAD")
    dirty = None
    if commit is not None:
        dirty = _git(here, "status", "--porcelain", "--untracked-files=no") not in ("", None)
    return {"koopman_models": VERSION, "git_commit": commit, "git_dirty": dirty}


def _git(folder: Path, *args: str) -> str | None:
    try:
        proc = subprocess.run(
            ["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` but the lock and the manifest: ``{relative: (size, mtime)}``."""
    found = {}
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if rel in _OWN or not path.is_file():
            continue
        st = path.stat()
        found[rel] = (st.st_size, st.st_mtime_ns)
    return found


def _read_manifest(folder: Path) -> dict[str, Any] | None:
    try:
        manifest = json.loads((folder / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return manifest if isinstance(manifest, dict) else None


def _lock(folder: Path, job: str) -> int | None:
    """Take the folder's lock (a file descriptor, ``None`` without :mod:`fcntl`) or refuse."""
    if fcntl is None:
        return None
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.read(fd, 200).decode(errors="replace").split()
        os.close(fd)
        pid = holder[0] if holder else "unknown"
        raise FolderRefused(
            f"{folder} is in use by another run (pid {pid}); wait for it to end or choose "
            "another --out"
        ) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()} {job}\n".encode())
    return fd


def _describe(previous: dict[str, Any] | None, n_files: int) -> str:
    if previous is None:
        return f"{n_files} file{'' if n_files == 1 else 's'} and no {MANIFEST_NAME}"
    return (
        f"{previous.get('job', '?')} run {previous.get('run_id', '?')} of "
        f"{previous.get('started', '?')}, {previous.get('status', '?')}"
    )


def _clear(folder: Path, previous: dict[str, Any] | None) -> list[str]:
    """Remove the files of the run of ``previous`` (its listed files; for a run that never
    finished, every file changed since it started); returns what was removed."""
    if previous is None:
        return []
    listed = {f["path"] for key in ("files", "kept") for f in previous.get(key) or []}
    if previous.get("status") == "running":
        since = datetime.datetime.fromisoformat(previous["started"]).timestamp() * 1e9 - 1e9
        listed |= {rel for rel, (_, mtime) in _files(folder).items() if mtime >= since}
    removed = []
    for rel in sorted(listed):
        path = folder / rel
        if path.is_file() and folder.resolve() in path.resolve().parents:
            path.unlink()
            removed.append(rel)
    for sub in sorted((p for p in folder.rglob("*") if p.is_dir()), reverse=True):
        with contextlib.suppress(OSError):
            sub.rmdir()  # only the folders left empty
    return removed


def _admit(
    folder: Path,
    job: str,
    *,
    resumable: bool,
    resume: bool,
    force: bool,
    recognises: Callable[[Path], bool] | None,
) -> tuple[dict[str, Any] | None, bool, list[str]]:
    """Check the locked folder: ``(previous manifest, resumed, files removed)`` or refuse."""
    previous = _read_manifest(folder)
    present = _files(folder)
    if not present:
        return previous, False, []
    if resume and not resumable:
        raise FolderRefused(f"{job} cannot resume a run; pass --force to replace {folder}")
    own = previous.get("job") == job if previous else bool(recognises and recognises(folder))
    if resumable and (resume or own):
        return previous, True, []
    if not force:
        hint = (
            "--force to replace them or --resume to go on with them"
            if resumable
            else (f"--force to replace them ({job} cannot resume a run)")
        )
        raise FolderRefused(
            f"{folder} holds the files of another run ({_describe(previous, len(present))}); "
            f"pass {hint}, or choose another --out"
        )
    return previous, False, _clear(folder, previous)


@contextlib.contextmanager
def run_folder(
    folder: Path,
    *,
    job: str,
    command: Sequence[str],
    options: Mapping[str, Any],
    resumable: bool = False,
    resume: bool = False,
    force: bool = False,
    recognises: Callable[[Path], bool] | None = None,
) -> Iterator[RunFolder]:
    """Lock ``folder``, admit it (see the module), write the manifest; on exit, record the
    status (``complete`` when the block ends with :attr:`RunFolder.exit_code` 0) and the files.

    Raises
    ------
    FolderRefused
        If another run holds the folder, or the folder holds another run's files and neither
        ``force`` nor (for a ``resumable`` job) ``resume`` allows going on.
    """
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    fd = _lock(folder, job)  # refused: the folder is the holder's, left as it is
    try:
        run = _start(folder, job, command, options, resumable, resume, force, recognises)
    except BaseException:
        _release(fd)
        if created:
            _remove_if_untouched(folder)
        raise
    try:
        yield run
    except BaseException as exc:
        run.exit_code = 130 if isinstance(exc, KeyboardInterrupt) else 1
        run.manifest["error"] = f"{type(exc).__name__}: {exc}"[:500]
        raise
    finally:
        _finish(run, created)
        _release(fd)


def _start(
    folder: Path,
    job: str,
    command: Sequence[str],
    options: Mapping[str, Any],
    resumable: bool,
    resume: bool,
    force: bool,
    recognises: Callable[[Path], bool] | None,
) -> RunFolder:
    previous, resumed, removed = _admit(
        folder, job, resumable=resumable, resume=resume, force=force, recognises=recognises
    )
    options = json.loads(json.dumps(to_jsonable(dict(options)), default=str))  # Path -> str
    manifest = {
        "run_id": uuid.uuid4().hex[:12],
        "job": job,
        "command": list(command),
        "version": code_version(),
        "seed": options.get("seed", options.get("seeds")),
        "options": to_jsonable(options),
        "pid": os.getpid(),
        "started": _now(),
        "ended": None,
        "status": "running",
        "resumed_from": (previous or {}).get("run_id", "unknown") if resumed else None,
        "replaced": {"run_id": (previous or {}).get("run_id"), "removed": removed}
        if force and not resumed
        else None,
        "files": [],
        "kept": [],
    }
    run = RunFolder(folder, manifest, before=_files(folder), previous=previous)
    write_json(folder / MANIFEST_NAME, manifest)
    return run


def _finish(run: RunFolder, created: bool) -> None:
    """Record the end of the run; a failed run that wrote nothing leaves no trace."""
    now = _files(run.path)
    written = [rel for rel, st in now.items() if run.before.get(rel) != st]
    kept = [rel for rel in now if rel in run.before and rel not in written]
    if run.exit_code != 0 and not written and not run.manifest["replaced"]:
        if run.previous is not None:
            write_json(run.path / MANIFEST_NAME, run.previous)
        else:
            (run.path / MANIFEST_NAME).unlink(missing_ok=True)
        if created:
            _remove_if_untouched(run.path)
        return
    run.manifest.update(
        ended=_now(),
        status="complete" if run.exit_code == 0 else "failed",
        exit_code=run.exit_code,
        files=[{"path": rel, "bytes": now[rel][0]} for rel in written],
        kept=[{"path": rel, "bytes": now[rel][0]} for rel in kept],
    )
    write_json(run.path / MANIFEST_NAME, run.manifest)


def _remove_if_untouched(folder: Path) -> None:
    """Remove a folder this run created, if it holds nothing but the lock and the manifest."""
    if not _files(folder):
        for name in _OWN:
            (folder / name).unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            folder.rmdir()


def _release(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)  # closing the last descriptor of the lock file drops the flock
