"""Atomic, pickle-free save/load of an agent's full training state.

A checkpoint is one file written by `torch.save` holding only plain containers, strings,
numbers and tensors: ``{"format": "rlcore-checkpoint", "version": 1, "meta": <JSON text>,
"tensors": {name: state_dict}}``. It is read back with ``torch.load(weights_only=True)``,
whose unpickler refuses every class and callable, so a file that carries code is rejected
without running it. The JSON holds the algorithm, config, counters, env id, metrics
history and (with the buffer) every numpy/Python RNG state.
Files are written to a temporary name, fsynced and renamed over the target, so a crash
mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = "rlcore-checkpoint"
VERSION = 2  # 2: optimiser states of rlcore.optim.Adam (flat parameters)


class CheckpointError(ValueError):
    """A file that is not a loadable rlcore checkpoint; the message names the file."""


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call `write(file_object)` on a temp file beside `path`, fsync it, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass
    return path


def _env_spec(env: Any) -> dict[str, Any] | None:
    """What re-makes the env on load: id, JSON kwargs, time limit, and how it was vectorised."""
    spec = getattr(env, "spec", None)
    if spec is None or spec.id is None:
        return None
    kwargs = dict(spec.kwargs or {})
    try:
        json.dumps(kwargs)
    except TypeError:
        kwargs = None
    return {"id": spec.id, "kwargs": kwargs, "max_episode_steps": spec.max_episode_steps}


def _remake_env(path: Path, spec: dict[str, Any] | None):
    """Re-make a saved env, only from an id that is already registered (never a module path)."""
    import gymnasium as gym

    try:
        import envs  # noqa: F401  (registers rlcore/* ids)
    except ImportError:
        pass
    if not spec or spec.get("kwargs") is None:
        raise ValueError(
            f"{path}: the saved env cannot be re-made from its id; pass env= to load()"
        )
    env_id = spec["id"]
    if not isinstance(env_id, str) or ":" in env_id or env_id not in gym.registry:
        raise CheckpointError(
            f"{path}: env id {env_id!r} is not a registered Gymnasium id; refusing to import "
            "anything to make it. Pass env= to load()."
        )
    kwargs = dict(spec["kwargs"])
    if "vectorization_mode" in kwargs:  # saved from gym.make_vec
        return gym.make_vec(env_id, **kwargs)
    return gym.make(env_id, max_episode_steps=spec.get("max_episode_steps"), **kwargs)


def save_agent(agent, path: str | os.PathLike, *, include_buffer: bool = False) -> Path:
    """Write `agent`'s state to `path` (see the module docstring for the format)."""
    tensors: dict[str, Any] = {
        name: obj.state_dict() for name, obj in agent._state_objects().items()
    }
    meta: dict[str, Any] = {
        "algorithm": agent.algorithm,
        "config": agent.config.to_dict(),
        "counters": agent._counters(),
        "seed": agent.seed,
        "env": _env_spec(agent.env),
        "num_envs": agent.num_envs,
        "logger": agent.logger.state_dict(),
        "include_buffer": include_buffer,
        "torch_version": torch.__version__,
    }
    if include_buffer:
        stepper = agent._get_stepper()
        if stepper.obs is not None and not stepper.at_episode_boundary:
            warnings.warn(
                f"{path}: saved in the middle of an episode; after load() that episode "
                "restarts, so training will not retrace the uninterrupted run exactly. Save at "
                "an episode boundary (e.g. stop learn() with a callback) for an exact resume.",
                stacklevel=3,
            )
        if hasattr(agent, "buffer"):
            tensors["buffer"] = agent.buffer.state_dict()
        tensors["rng"] = {
            "torch": torch.get_rng_state(),
            "agent_torch": agent.torch_generator.get_state(),
        }
        meta["rng"] = {
            "python": _python_rng_to_json(random.getstate()),
            "numpy_global": _numpy_legacy_to_json(np.random.get_state()),  # noqa: NPY002
            "agent": agent.rng.bit_generator.state,
            "env": stepper.rng_state(),
        }
        meta["at_episode_boundary"] = stepper.at_episode_boundary
        meta["extra"] = agent._extra_state()
    blob = {"format": FORMAT, "version": VERSION, "meta": json.dumps(meta), "tensors": tensors}
    return atomic_write(path, lambda f: torch.save(blob, f))


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, Any]]:
    """(meta, tensors) of a checkpoint; CheckpointError naming the file if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path}: refused to load: the file contains objects other than tensors and plain "
            f"containers (for example code to run); rlcore checkpoints never do. Detail: {err}"
        ) from None
    except Exception as err:  # torch raises many types for damaged files; all mean the same
        raise CheckpointError(
            f"{path}: not a readable checkpoint (truncated or corrupt?): {err}"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an rlcore checkpoint (no '{FORMAT}' header)")
    if blob.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {blob.get('version')!r}, this rlcore reads {VERSION}"
        )
    try:
        meta = json.loads(blob["meta"])
        tensors = blob["tensors"]
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: damaged checkpoint metadata: {err}") from None
    return meta, tensors


def _agent_classes() -> dict[str, type]:
    from rlcore.ddpg import DDPG
    from rlcore.dqn import DQN
    from rlcore.reinforce import REINFORCE
    from rlcore.td3 import TD3

    return {c.algorithm: c for c in (REINFORCE, DQN, DDPG, TD3)}


def load_agent(path, env=None, device="auto", expected: type | None = None):
    """Rebuild the agent saved at `path`. `expected` (a class) rejects other algorithms."""
    meta, tensors = read_checkpoint(path)
    classes = _agent_classes()
    name = meta.get("algorithm")
    if name not in classes:
        raise CheckpointError(f"{path}: unknown algorithm {name!r}")
    cls = classes[name]
    if expected is not None and expected is not _base_agent() and cls is not expected:
        raise CheckpointError(
            f"{path}: holds a {name} agent, cannot load it as {expected.algorithm}"
        )
    if env is None:
        env = _remake_env(Path(path), meta.get("env"))
    config = cls.config_class.from_dict(meta["config"])
    agent = cls(env, config, seed=meta["seed"], device=device)
    try:
        for obj_name, obj in agent._state_objects().items():
            obj.load_state_dict(tensors[obj_name])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: state does not match a {name} with this config: {err}"
        ) from None
    agent._set_counters(meta["counters"])
    agent.logger.load_state_dict(meta.get("logger", {}))
    if meta.get("include_buffer"):
        if "buffer" in tensors:
            agent.buffer.load_state_dict(tensors["buffer"])
        torch.set_rng_state(tensors["rng"]["torch"])
        agent.torch_generator.set_state(tensors["rng"]["agent_torch"])
        rng = meta["rng"]
        random.setstate(_python_rng_from_json(rng["python"]))
        np.random.set_state(_numpy_legacy_from_json(rng["numpy_global"]))  # noqa: NPY002
        agent.rng.bit_generator.state = rng["agent"]
        agent._get_stepper().set_rng_state(rng["env"])
        agent._load_extra_state(meta.get("extra", {}))
    return agent


def _base_agent():
    from rlcore.agent import Agent

    return Agent


def _python_rng_to_json(state) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _python_rng_from_json(state) -> tuple:
    version, internal, gauss = state
    return (version, tuple(internal), gauss)


def _numpy_legacy_to_json(state) -> list:
    name, keys, pos, has_gauss, cached = state
    return [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]


def _numpy_legacy_from_json(state) -> tuple:
    name, keys, pos, has_gauss, cached = state
    return (name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached)
