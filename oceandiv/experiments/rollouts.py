"""Several envs started from one shared state, stepped in lock-step, with trajectory logs.

The figures that compare actions "executed from the same state" (paper Figs. 3, 6 and 7) tile one
env's full state (:meth:`~oceandiv.envs.data_collection.DataCollectionEnv.snapshot`) over a batch:
every copy starts from the same vehicles, sensors, ocean and random streams, so the copies differ
only by the actions they are given (and the disturbances those actions lead them into).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from oceandiv.envs.data_collection import DataCollectionEnv
from oceandiv.envs.transforms import unwrap
from oceandiv.training.builders import keys_for, make_env, make_transformed_env

__all__ = ["SharedStart", "start_state", "tile", "shared_start", "run_from", "TrajectoryLog", "require_full_episodes",
           "with_episode_s"]


@dataclass
class SharedStart:
    """``env`` holds ``n_starts x copies`` envs, env ``s * copies + c`` a copy of start ``s``;
    ``td`` is their current (history-encoded) TensorDict. ``start_env`` / ``start_td`` are the
    ``n_starts`` originals at the shared state (e.g. for recording the scene)."""

    env: object
    td: TensorDictBase
    start_env: object
    start_td: TensorDictBase
    n_starts: int
    copies: int


def require_full_episodes(cfg: Mapping, checkpoint, what: str, figure: str) -> None:
    """Refuse a run trained with ``env.terminate_on_collision=true`` for an experiment (``what``,
    ``figure``) that compares whole lock-step episodes: an env that ended early would stop the batch
    (:func:`run_from`) or be compared over fewer steps."""
    if cfg["env"].get("terminate_on_collision", False):
        raise ValueError(f"{what}: {checkpoint} was trained with env.terminate_on_collision=true; {figure} needs "
                         "episodes that run to their full length (train with env.terminate_on_collision=false)")


def with_episode_s(cfg: dict, episode_s: float | None) -> dict:
    """Set ``cfg``'s ``env.episode_s`` (s) when ``episode_s`` is given, in place (and return ``cfg``): an
    experiment's episodes may be shorter or longer than the run's training episodes. The ``env``
    group is replaced by an edited copy, so a config sharing it is left alone."""
    if episode_s is not None:
        cfg["env"] = {**cfg["env"], "episode_s": float(episode_s)}
    return cfg


def _check_count(name: str, v) -> None:
    if not (isinstance(v, int) and v >= 1):
        raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


@torch.no_grad()
def start_state(cfg: Mapping, n_starts: int, seed: int, device=None,
                start_policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
                start_steps: int = 0, until: Callable[[object], bool] | None = None,
                max_extra_steps: int = 0, reserve_steps: int = 1) -> tuple[object, TensorDictBase]:
    """A history-encoded env of ``n_starts`` envs from ``cfg`` (env ``s`` of a batch seeded ``seed``), reset,
    then stepped ``start_steps`` times by ``start_policy`` (deterministic), then on while
    ``until(base_env)`` is false, at most ``max_extra_steps`` more (e.g. until no AUV hovers) and never
    into the last ``reserve_steps`` steps of the episode. Returns ``(env, td)``."""
    _check_count("n_starts", n_starts)
    if not (isinstance(start_steps, int) and start_steps >= 0):
        raise ValueError(f"start_steps must be an integer >= 0, got {start_steps!r}")
    if (start_steps or until is not None) and start_policy is None:
        raise ValueError("start_steps > 0 or until needs a start_policy")
    base = make_env(cfg, n_envs=n_starts, seed=seed, device=device)
    if not isinstance(base, DataCollectionEnv):
        raise ValueError(f"shared starts are of the data-collection task (env.name=data_collection), "
                         f"got env {cfg['env'].get('name')!r}")
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        i = 0
        last = base.cfg.max_steps - reserve_steps
        while i < start_steps or (until is not None and not until(base) and i < start_steps + max_extra_steps
                                  and i < last):
            out = env.step(start_policy(td))
            i += 1
            if bool(out["next", "done"].any()):
                raise ValueError(f"the start state (start_steps={start_steps}, then up to {max_extra_steps} steps "
                                 f"until the condition holds) reaches the end of the episode (done at step {i})")
            td = step_mdp(out)
    return env, td


@torch.no_grad()
def tile(cfg: Mapping, snapshot: TensorDictBase, td: TensorDictBase, copies: int, device=None):
    """A new history-encoded env of ``n * copies`` envs holding ``copies`` copies of each of the
    ``n`` env states of ``snapshot`` (``DataCollectionEnv.snapshot()``) and ``td`` (their current
    TensorDict, history included); env ``s * copies + c`` is copy ``c`` of state ``s``.
    Returns ``(env, td)``."""
    _check_count("copies", copies)
    n0 = int(snapshot.batch_size[0])
    if tuple(td.batch_size) != (n0,):
        raise ValueError(f"td has batch size {list(td.batch_size)}, the snapshot [{n0}]")
    n = n0 * copies
    base = make_env(cfg, n_envs=n, device=device)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    env.reset()
    base.restore(snapshot.unsqueeze(1).expand(n0, copies).reshape(n).clone())
    return env, td.unsqueeze(1).expand(n0, copies).reshape(n).clone()


def shared_start(cfg: Mapping, n_starts: int, copies: int, seed: int, device=None,
                 start_policy: Callable[[TensorDictBase], TensorDictBase] | None = None,
                 start_steps: int = 0) -> SharedStart:
    """:func:`start_state` then :func:`tile`: ``n_starts`` start states, each copied ``copies`` times.

    The copies share the random streams of their start, so they meet the same waves, currents
    and data arrivals as long as their trajectories allow it.
    """
    env0, td0 = start_state(cfg, n_starts, seed, device, start_policy, start_steps)
    env, td = tile(cfg, unwrap(env0).snapshot(), td0, copies, device)
    return SharedStart(env, td, env0, td0, n_starts, copies)


@torch.no_grad()
def run_from(env, td: TensorDictBase, policy: Callable[[TensorDictBase], TensorDictBase],
             max_steps: int | None = None,
             on_step: Callable[[TensorDictBase], None] | None = None) -> tuple[TensorDictBase, int]:
    """Step ``env`` from ``td`` with ``policy`` (deterministic exploration) until the episode ends
    or ``max_steps`` steps; ``on_step`` sees each stepped TensorDict (policy outputs at the root,
    the env's output under ``"next"``). Returns ``(last "next" TensorDict, steps taken)``."""
    if max_steps is not None and not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"max_steps must be None or an integer >= 1, got {max_steps!r}")
    n = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while True:
            out = env.step(policy(td))
            n += 1
            if on_step is not None:
                on_step(out)
            done = out["next", "done"].reshape(-1)
            if bool(done.any()) and not bool(done.all()):
                raise RuntimeError("envs of one batch ended at different steps; lock-step rollouts need "
                                   "terminate_on_collision=false")
            if bool(done.all()) or (max_steps is not None and n >= max_steps):
                return out["next"], n
            td = step_mdp(out)


class TrajectoryLog:
    """Per-step copies (host, numpy) of the base env's vehicle state and references.

    :meth:`capture` appends ``t_s [E]``, ``eta [E, A, 6]`` (NED position m, Euler angles rad),
    ``yaw_ref [E, A]`` (rad) and ``depth_ref [E, A]`` (m); with a TensorDict it also appends the
    entries named in ``td_keys`` (e.g. the executed action's Q). :meth:`arrays` stacks them
    time-first: ``{name: [T, ...]}``.
    """

    def __init__(self, env, td_keys: Mapping[str, NestedKey] | None = None):
        self.base = unwrap(env)
        self.td_keys = dict(td_keys or {})
        self._env: dict[str, list] = {k: [] for k in ("t_s", "eta", "yaw_ref", "depth_ref")}
        self._td: dict[str, list] = {k: [] for k in self.td_keys}

    def capture(self, td: TensorDictBase | None = None) -> None:
        b = self.base
        for name, value in (("t_s", b.t_s), ("eta", b.vehicles.eta), ("yaw_ref", b.yaw_ref),
                            ("depth_ref", b.depth_ref)):
            self._env[name].append(value.detach().to("cpu", torch.float64).numpy().copy())
        if td is not None:
            for name, key in self.td_keys.items():
                v = td.get(key, None)
                if v is None:
                    raise KeyError(f"TrajectoryLog: the stepped TensorDict has no {key!r} (td_keys[{name!r}])")
                self._td[name].append(v.detach().to("cpu", torch.float64).numpy().copy())

    def __len__(self) -> int:
        return len(self._env["t_s"])

    def arrays(self) -> dict[str, np.ndarray]:
        if not len(self):
            raise ValueError("TrajectoryLog is empty: call capture() first")
        out = {k: np.stack(v) for k, v in self._env.items()}
        out.update({k: np.stack(v) for k, v in self._td.items() if v})
        return out
