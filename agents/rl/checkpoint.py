"""Training checkpoints of an :class:`~agents.rl.agent.RLAgent`: what a run needs to go on after it
was interrupted (Ctrl-C, a session's end, a cluster worker that died).

One checkpoint is a folder ``<root>/step_<t>/`` holding

=====================  =========================================================================
``model.zip``          the SB3 algorithm with its optimizers and counters (``num_timesteps``,
                       gradient steps, SAC's entropy coefficient, the learning-rate progress)
``replay_buffer.pkl``  the replay buffer (off-policy algorithms: SAC)
``vecnormalize.pkl``   the running observation / return statistics of the training env's
                       ``VecNormalize`` (when it has one: PPO)
``state.json``         the caller's payload (e.g. the learning curve so far); written last, so a
                       folder without it is an incomplete checkpoint and is ignored
=====================  =========================================================================

:func:`save_checkpoint` writes a new folder and then removes the older ones, so an interruption
while saving leaves the previous complete checkpoint in place. The same scheme as SB3's own
``CheckpointCallback(save_replay_buffer=True, save_vecnormalize=True)``, with the completion
marker and the pruning added.

A resumed run is the same experiment statistically, not bit for bit: the training envs restart
from a reset (the episode in progress is dropped, and PPO's partly collected rollout with it) and
the random streams go on from a fresh seed. Callers record where a run was resumed.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
import zipfile
from pathlib import Path
from typing import Any

__all__ = [
    "latest_checkpoint",
    "load_checkpoint",
    "load_state",
    "remove_checkpoints",
    "save_checkpoint",
]

_STATE = "state.json"
_MODEL = "model.zip"
_BUFFER = "replay_buffer.pkl"
_NORMALIZE = "vecnormalize.pkl"
_STEP_DIR = re.compile(r"step_(\d+)")


def _complete(root: Path) -> list[tuple[int, Path]]:
    """``(step, folder)`` of the complete checkpoints under ``root``, oldest first."""
    if not root.is_dir():
        return []
    found = []
    for p in root.iterdir():
        m = _STEP_DIR.fullmatch(p.name)
        if m and p.is_dir() and (p / _STATE).is_file():
            found.append((int(m.group(1)), p))
    return sorted(found)


def save_checkpoint(agent: Any, root: str | Path, payload: dict[str, Any]) -> Path:
    """Write the training state of ``agent`` and ``payload`` (JSON) as ``root/step_<t>/``.

    Older checkpoints under ``root`` are removed once the new one is complete.

    Returns
    -------
    Path
        The new checkpoint's folder.
    """
    from agents.rl.agent import vecnormalize_of

    root = Path(root)
    step = int(agent.num_timesteps)
    folder = root / f"step_{step}"
    if folder.exists():  # an incomplete attempt at this step (or a repeat): start it over
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    model = agent.model
    model.save(folder / _MODEL)
    if getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(folder / _BUFFER)
    vn = vecnormalize_of(model)
    if vn is not None:
        with open(folder / _NORMALIZE, "wb") as fh:
            pickle.dump({"obs_rms": vn.obs_rms, "ret_rms": vn.ret_rms}, fh)
    tmp = folder / f".{_STATE}.{os.getpid()}.tmp"
    state = {"algorithm": agent.algorithm, "num_timesteps": step, "payload": payload}
    tmp.write_text(json.dumps(state), encoding="utf-8")
    os.replace(tmp, folder / _STATE)  # the completion marker
    for other in root.iterdir():
        if other != folder and _STEP_DIR.fullmatch(other.name):
            shutil.rmtree(other, ignore_errors=True)
    return folder


def latest_checkpoint(root: str | Path) -> Path | None:
    """The newest complete checkpoint folder under ``root`` (``None`` if there is none)."""
    found = _complete(Path(root))
    return found[-1][1] if found else None


def load_state(folder: str | Path) -> dict[str, Any]:
    """The payload saved with the checkpoint ``folder`` (without loading the model).

    Raises
    ------
    ValueError
        If ``folder`` is not a complete checkpoint or its state file is damaged.
    """
    return _read_state(Path(folder))["payload"]


def _read_state(folder: Path) -> dict[str, Any]:
    state_file = folder / _STATE
    if not state_file.is_file():
        raise ValueError(f"{folder} is not a complete checkpoint (no {_STATE})")
    try:
        state = json.loads(state_file.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ValueError(f"{state_file} is damaged: {exc}") from exc
    if not isinstance(state, dict) or not isinstance(state.get("payload"), dict):
        raise ValueError(f"{state_file} holds no payload")
    return state


def load_checkpoint(agent: Any, folder: str | Path) -> dict[str, Any]:
    """Restore the training state saved in ``folder`` into ``agent`` and return the payload.

    ``agent`` must be built as the saved one was (:func:`agents.rl.agent.make_agent` with the same
    algorithm, task, hyperparameters and env): its training env is kept, its SB3 model replaced.

    Raises
    ------
    ValueError
        If ``folder`` is not a complete checkpoint, or was saved by another algorithm.
    """
    from agents.rl.agent import algorithm_class, vecnormalize_of

    folder = Path(folder)
    state = _read_state(folder)
    if not (folder / _MODEL).is_file():
        raise ValueError(f"{folder} is not a complete checkpoint (no {_MODEL})")
    if state.get("algorithm") != agent.algorithm:
        raise ValueError(
            f"{folder} holds a {str(state.get('algorithm')).upper()} model, "
            f"not {agent.algorithm.upper()}"
        )
    env = agent.model.get_env()
    cls = algorithm_class(agent.algorithm)
    try:
        model = cls.load(folder / _MODEL, env=env, device="cpu")
        if (folder / _BUFFER).is_file():
            model.load_replay_buffer(folder / _BUFFER)
        stats = None
        if (folder / _NORMALIZE).is_file():
            with open(folder / _NORMALIZE, "rb") as fh:
                stats = pickle.load(fh)
    except (
        ValueError,
        zipfile.BadZipFile,
        EOFError,
        pickle.UnpicklingError,
        RuntimeError,
        KeyError,
    ) as exc:
        raise ValueError(f"{folder} cannot be loaded: {exc}") from exc
    vn = vecnormalize_of(model)
    if vn is not None and stats is not None:
        vn.obs_rms, vn.ret_rms = stats["obs_rms"], stats["ret_rms"]
    # The saved last observation belongs to envs that no longer exist: start from a reset.
    model._last_obs = None
    agent.model = model
    return state["payload"]


def remove_checkpoints(root: str | Path) -> None:
    """Delete ``root`` and every checkpoint in it (a finished or abandoned run)."""
    shutil.rmtree(Path(root), ignore_errors=True)
