"""Episode evaluation: run a policy on a batched env, collect the episode metrics, summarise.

The env's batch holds the seeds (env ``i`` runs stream ``(seed, i)``), so N episodes x S seeds cost N
batched episodes. Metrics are those of :data:`oceandiv.envs.data_collection.EPISODE_METRICS`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oceandiv.checks import is_int

__all__ = ["run_episodes", "summarize", "format_table", "write_table", "TABLE_METRICS", "EvalSettings", "evaluate_agent",
           "load_trained_agent", "eval_dir_name"]


@dataclass(frozen=True)
class EvalSettings:
    """``cfg.eval``: the evaluation after training (``recipes/train.py``), checked before it starts.

    episodes: deterministic episodes per evaluation env (0: no evaluation).
    seeds: evaluation envs (streams ``(seed + 10000, i)``).
    record: write a rerun ``.rrd`` of one evaluation episode (data-collection task).
    """

    episodes: int = 1
    seeds: int = 2
    record: bool = True

    def __post_init__(self):
        if not (is_int(self.episodes) and self.episodes >= 0):
            raise ValueError(f"eval.episodes must be an integer >= 0, got {self.episodes!r}")
        if not (is_int(self.seeds) and self.seeds >= 1):
            raise ValueError(f"eval.seeds must be an integer >= 1, got {self.seeds!r}")

TABLE_METRICS = ("return", "sdr_mbps", "data_mbit", "ec_w", "ssn", "collisions", "border_violations",
                 "seabed_violations", "surface_violations", "overflows", "yaw_err_mean", "yaw_err_std",
                 "depth_err_mean", "depth_err_std", "fin_tv", "yaw_err_mean_moving", "yaw_err_std_moving",
                 "depth_err_mean_moving", "depth_err_std_moving")
"""Columns of the evaluation table, in order."""


@torch.no_grad()
def run_episodes(env, policy: Callable[[TensorDictBase], TensorDictBase], n_episodes: int = 1,
                 seed: int | None = None, metrics_key: str = "episode", reward_key=None,
                 on_step: Callable[[TensorDictBase], None] | None = None) -> list[dict[str, float]]:
    """Run ``n_episodes`` full episodes on every env of the batch; one metrics row per env-episode.

    The policy runs in deterministic exploration mode. ``seed`` reseeds the env first; episode
    ``e`` of env ``i`` is then the same for every policy. ``on_step`` sees each step's output
    (e.g. for recording). Each row holds the episode ``return`` (reward summed over steps and AUVs)
    and, when the env writes them, the ``metrics_key`` entries at the env's own last step. An env
    whose episode ends early (``env.terminate_on_collision=true``) keeps that return and those
    metrics; the batch steps on until every env is done, and what the ended envs do meanwhile counts
    for nothing (``on_step`` still sees it).
    """
    if reward_key is None:
        reward_key = env.reward_keys[0]
    if n_episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {n_episodes}")
    if seed is not None:
        env.set_seed(int(seed))
    n = env.batch_size[0]
    rows = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for ep in range(n_episodes):
            td = env.reset()
            ret = None
            ended = None
            ends: dict[int, dict] = {}
            while True:
                td = env.step(policy(td))
                nxt = td["next"]
                r = nxt[reward_key].reshape(n, -1).sum(-1)  # team reward
                if ended is None:
                    ret, ended = r.clone(), torch.zeros(n, dtype=torch.bool, device=r.device)
                else:
                    ret = ret + r.masked_fill(ended, 0.0)
                if on_step is not None:
                    on_step(td)
                done = nxt["done"].reshape(-1)
                new = done & ~ended
                if bool(new.any()):
                    final = nxt[metrics_key] if metrics_key in nxt.keys() else {}
                    idx = new.nonzero().reshape(-1)
                    # one host copy per entry, not one per env and entry (each a device sync on CUDA)
                    # (reshape to one value an env: a metric of several values per env raises, as float() did)
                    cols = {"return": ret[idx].reshape(idx.numel()).tolist(),
                            **{k: v[idx].reshape(idx.numel()).tolist() for k, v in final.items()}}
                    for j, i in enumerate(idx.tolist()):
                        ends[i] = {k: float(c[j]) for k, c in cols.items()}
                    ended = ended | new
                if bool(ended.all()):
                    break
                td = nxt.clone(False)
            rows += [{"episode": ep, "env": i, **ends[i]} for i in range(n)]
    return rows


def summarize(rows: Sequence[Mapping[str, float]], metrics: Sequence[str] = TABLE_METRICS) -> dict:
    """metric -> {"mean", "std", "n"} over the rows that have it (population std; ``n`` counts them)."""
    out = {}
    for m in metrics:
        vals = [r[m] for r in rows if m in r]
        if not vals:
            continue
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
        out[m] = {"mean": mean, "std": std, "n": len(vals)}
    return out


def format_table(summaries: Mapping[str, Mapping], metrics: Sequence[str] = TABLE_METRICS) -> str:
    """A Markdown table: one row per label, ``mean +- std`` per metric."""
    cols = [m for m in metrics if any(m in s for s in summaries.values())]
    lines = ["| policy | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for label, s in summaries.items():
        cells = [f"{s[m]['mean']:.3g} ± {s[m]['std']:.2g}" if m in s else "" for m in cols]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_table(summaries: Mapping[str, Mapping], rows: Mapping[str, Sequence[Mapping]], out_dir: str | Path,
                name: str = "evaluation") -> dict[str, Path]:
    """Write ``<name>.csv`` (summary: label, metric, mean, std, n), ``<name>_episodes.csv`` (every
    row) and ``<name>.json`` (both) under ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / f"{name}.csv", "episodes": out / f"{name}_episodes.csv", "json": out / f"{name}.json"}
    with paths["csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "metric", "mean", "std", "n"])
        for label, s in summaries.items():
            for m, v in s.items():
                w.writerow([label, m, v["mean"], v["std"], v["n"]])
    with paths["episodes"].open("w", newline="") as f:
        keys = sorted({k for rs in rows.values() for r in rs for k in r})
        w = csv.DictWriter(f, fieldnames=["policy", *keys])
        w.writeheader()
        for label, rs in rows.items():
            for r in rs:
                w.writerow({"policy": label, **r})
    paths["json"].write_text(json.dumps({"summary": summaries, "episodes": rows}, indent=2))
    return paths


def evaluate_agent(agent, cfg: Mapping, episodes: int, seeds: int, seed: int, baseline: bool = True,
                   device=None) -> tuple[dict, dict]:
    """Evaluate a trained agent (and the greedy baseline on the very same episodes).

    Builds a fresh env from ``cfg`` with ``seeds`` envs (streams ``(seed, 0 .. seeds - 1)``), runs
    ``episodes`` deterministic episodes each, on ``device`` (default: the agent's). Returns
    ``(summaries, rows)`` keyed by policy label.
    """
    from oceandiv.envs.baselines import GreedyPolicy
    from oceandiv.training.builders import keys_for, make_env, make_transformed_env

    if device is None:  # not the config's device: the agent may have been loaded elsewhere
        device = agent.device
    base = make_env(cfg, n_envs=seeds, seed=seed, device=device)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    if agent.diffusion_actor is not None:
        # The proposals are sampled even in deterministic mode: their noise restarts from the
        # evaluation seed, so the same checkpoint and seeds give the same table wherever evaluated.
        # The selector needs no reseed: in deterministic mode it takes the argmax and draws nothing.
        agent.diffusion_actor.manual_seed(int(seed))
    rows = {agent.name: run_episodes(env, agent.eval_policy, episodes, seed=seed)}
    if baseline and "episode" in base.observation_spec.keys():
        rows["greedy"] = run_episodes(base, GreedyPolicy(base.cfg), episodes, seed=seed)
    return {k: summarize(v) for k, v in rows.items()}, rows


def eval_dir_name(checkpoint: str | Path, overrides: Mapping[str, Mapping] | None = None, seed: int | None = None,
                  episode_s: float | None = None) -> str:
    """The folder, inside its run, of an evaluation of ``checkpoint`` (``recipes/evaluate.py``):
    ``eval`` for the run's own conditions, with a suffix for each one it changes (the groups of
    ``overrides`` by name, ``seed``, ``episode_s``, a checkpoint other than ``last.pt``), so an
    evaluation under other conditions does not overwrite the run's, e.g. ``eval_ves_pid_seed7``."""
    parts = [str(v.get("name", k)) for k, v in (overrides or {}).items()]
    if seed is not None:
        parts.append(f"seed{seed}")
    if episode_s is not None:
        parts.append(f"{episode_s:g}s")
    if Path(checkpoint).name != "last.pt":
        parts.append(Path(checkpoint).stem)
    return "_".join(["eval", *parts])


def load_trained_agent(path, device=None, overrides: Mapping | None = None):
    """Rebuild the agent of a training checkpoint and load its weights.

    ``overrides`` replaces top-level config groups (e.g. ``{"sea_state": {...}}``) for evaluation
    in other conditions. A diffusion agent gets the proposal noise scale sigma the run had reached
    (as after training). Returns ``(agent, cfg)`` with the (overridden) config. ``device``: where
    the agent and its env are built (default CPU, whatever device the run trained on)."""
    from oceandiv.config import resolve_device, run_seed
    from oceandiv.training.builders import keys_for, make_agent, make_env, make_transformed_env
    from oceandiv.training.checkpoint import load_checkpoint, restore_part

    device = resolve_device("cpu" if device is None else device)
    data = load_checkpoint(path, map_location=device)
    cfg = dict(data["config"])
    cfg.update(overrides or {})
    base = make_env(cfg, n_envs=1, device=device)
    keys = keys_for(base)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys)
    agent = make_agent(cfg["agent"], env, keys, seed=run_seed(cfg))
    for name, module in agent.modules().items():
        restore_part(path, "module", name, module.load_state_dict, data["modules"].get(name))
    if agent.diffusion_actor is not None:  # sigma where training stopped: without it, another policy
        restore_part(path, "entry", "noise_scale", agent.diffusion_actor.set_noise_scale, data.get("noise_scale"))
    return agent, cfg
