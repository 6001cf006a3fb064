"""Recordings switched by config: during training (every N episodes) and of a trained agent.

- :class:`TrainingRecorder` is a ``Trainer.run(on_episode=...)`` hook, built by
  :meth:`TrainingRecorder.from_config` from the ``record`` group (``record.every``: 0 = off, then
  no hook exists and training runs exactly as without it). Every ``every`` training episodes it
  records one deterministic episode of the current policy on a separate env into
  ``<run_dir>/recordings/episode_<n>.rrd``: always the same episode (the env and the proposals'
  noise restart from ``record.seed``), so recordings show the policy's progress on one task, and a
  resumed run records what an uninterrupted one would. Episodes of a batched env end together: a
  recording due while the policy has not been updated since the last one is skipped (the update
  count of the last one is saved with the run's checkpoints). The agent's random generators
  (diffusion proposal, selector, torch's global one) are saved before and restored after, so
  recording does not change the training run either. A recording that fails warns, leaves its
  partial file at ``episode_<n>.rrd.part``, and training goes on.
- :func:`record_trained_episode` records one deterministic episode of a trained agent on a fresh
  env of its run (``eval.record`` of ``recipes/train.py``, ``record`` of ``recipes/evaluate.py``),
  the proposals' noise seeded with the env, so a checkpoint and seed give one recording.
- :func:`record_agent_episode` records an episode of a policy and, at a chosen step, the K
  diffusion candidates of every denoising stage executed from that state
  (:meth:`~oceandiv.viz.rerun_log.EpisodeRecorder.log_candidates`); the episode itself is the one
  recorded without them.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import torch
from tensordict import TensorDictBase

from oceandiv.checks import is_int
from oceandiv.config import int_setting, seed_setting
from oceandiv.viz.rerun_log import EpisodeRecorder, checked_steps, record_episode, run_recorded_episode

__all__ = ["TrainingRecorder", "record_agent_episode", "record_trained_episode", "recording_summary",
           "RecordSettings", "RECORDED_ENV"]

#: The env whose scene the recordings draw (seabed, sensor nodes, AUVs, the USV).
RECORDED_ENV = "data_collection"


class RecordSettings:
    """The ``record`` config group: ``every`` (training episodes between recordings, 0 = off),
    ``steps`` (steps per recording, None = a full episode), ``seed`` (of the recording env)."""

    def __init__(self, every: int = 0, steps: int | None = None, seed: int = 20_000):
        # int_setting: a whole float (1e2) counts, a bool (True is 1) or a fraction is refused by name
        self.every = int_setting({"record.every": every}, "record.every", minimum=0)
        self.steps = None if steps is None else int_setting({"record.steps": steps}, "record.steps", minimum=1)
        self.seed = seed_setting({"record.seed": seed}, "record.seed")

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> "RecordSettings":
        d = dict(cfg or {})
        unknown = sorted(set(d) - {"every", "steps", "seed"})
        if unknown:
            raise ValueError(f"unknown record key(s) {unknown}; allowed: ['every', 'seed', 'steps']")
        return cls(**d)


def _actor_generator(agent) -> torch.Generator | None:
    """The diffusion actor's proposal generator on its parameters' device (None for TD3 or an unseeded actor)."""
    actor = agent.diffusion_actor
    return None if actor is None else actor.generator(next(actor.denoiser.parameters()).device)


def _generators(agent) -> list[torch.Generator]:
    gens = []
    if agent.diffusion_actor is not None:
        gens.append(_actor_generator(agent))
        gens.append(getattr(agent.policy.selector, "generator", None))
    return [g for g in gens if g is not None]


@contextmanager
def _kept_generators(gens: Sequence[torch.Generator]):
    """The listed generators' states (and torch's global ones, CPU and CUDA) are restored on exit."""
    saved, cpu = [g.get_state() for g in gens], torch.get_rng_state()
    # a policy drawing from the CUDA global RNG during a recording would otherwise shift training's stream
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None
    try:
        yield
    finally:
        for g, s in zip(gens, saved):
            g.set_state(s)
        torch.set_rng_state(cpu)
        if cuda is not None:
            torch.cuda.set_rng_state_all(cuda)


class TrainingRecorder:
    """Records one deterministic episode of ``trainer.agent`` every ``settings.every`` episodes.

    Args:
        trainer: a :class:`~oceandiv.training.loop.Trainer` (its agent, config, device and run dir).
        settings: when and how long to record.
        out_dir: default ``<run_dir>/recordings``.
    """

    def __init__(self, trainer, settings: RecordSettings, out_dir: str | Path | None = None):
        if settings.every < 1:
            raise ValueError(f"TrainingRecorder needs record.every >= 1, got {settings.every} (0 means off: use "
                             "from_config)")
        if trainer.cfg["env"]["name"] != RECORDED_ENV:
            raise ValueError(f"record.every > 0 needs env.name={RECORDED_ENV} (the recorder draws that scene), got "
                             f"env.name={trainer.cfg['env']['name']}")
        if settings.every > trainer.episodes:
            raise ValueError(f"record.every={settings.every} exceeds train.episodes={trainer.episodes}: the run "
                             "would record nothing (record.every=0 switches recording off)")
        self.trainer, self.settings = trainer, settings
        self.out_dir = Path(out_dir) if out_dir is not None else Path(trainer.run_dir) / "recordings"
        self._env = None
        self.paths: list[Path] = []

    @classmethod
    def from_config(cls, trainer) -> "TrainingRecorder | None":
        """The hook for ``trainer.cfg["record"]``, or None when recording is off (``every: 0``)."""
        settings = RecordSettings.from_config(trainer.cfg.get("record"))
        return cls(trainer, settings) if settings.every > 0 else None

    def __call__(self, row: Mapping) -> None:
        n = int(row["episode"]) + 1
        # the update count of the last recording lives in the run's progress, so a resumed run
        # skips what an uninterrupted one would
        hooks = self.trainer.progress.hooks
        if n % self.settings.every == 0 and self.trainer.progress.updates != hooks.get("recorded_at_updates"):
            try:
                self.record(n)
            except Exception as e:  # a failed picture must not cost the training since the last checkpoint
                warnings.warn(f"record.every: the recording of episode {n} failed and training goes on "
                              f"({type(e).__name__}: {e})", stacklevel=2)
                return
            hooks["recorded_at_updates"] = self.trainer.progress.updates

    def record(self, n: int) -> Path:
        """Record now, to ``episode_<n>.rrd``, the episode of ``record.seed``; the agent's RNG states are
        left as they were."""
        agent = self.trainer.agent
        if self._env is None:
            self._env = _recording_env(self.trainer.cfg, self.settings.seed, self.trainer.device)
        self._env.set_seed(self.settings.seed)  # the next reset is the seed's first episode again
        with _kept_generators(_generators(agent)):
            proposals = _actor_generator(agent)
            if proposals is not None:
                proposals.manual_seed(self.settings.seed)
            path = record_episode(self._env, agent.eval_policy, self.out_dir / f"episode_{n:05d}.rrd",
                                  steps=self.settings.steps)
        self.paths.append(path)
        return path


def _recording_env(cfg: Mapping, seed: int, device):
    """One env of the run's config ``cfg`` with the agent's history encoding, to record on."""
    from oceandiv.training.builders import make_env, make_transformed_env

    return make_transformed_env(make_env(cfg, n_envs=1, seed=seed, device=device), int(cfg["agent"]["history_length"]))


def record_trained_episode(agent, cfg: Mapping, path: str | Path, *, seed: int, device=None) -> Path | None:
    """Record one deterministic episode of a trained ``agent`` to ``path``, on a fresh single env of
    its run's config ``cfg`` (seeded ``seed``, on ``device``, default the agent's) with the agent's
    history encoding.

    Returns None, recording nothing, when ``cfg``'s env is not the data-collection task (e.g.
    ``env=tracking``): the recordings draw that task's scene.
    """
    if cfg["env"]["name"] != RECORDED_ENV:
        return None
    if agent.diffusion_actor is not None:
        # the proposals are sampled even in deterministic mode: without a seed, what is recorded would
        # depend on what used the actor before (training, an evaluation)
        agent.diffusion_actor.manual_seed(int(seed))
    return record_episode(_recording_env(cfg, seed, agent.device if device is None else device),
                          agent.eval_policy, path)


def recording_summary(path: Path | None, cfg: Mapping, setting: str) -> str:
    """The line a recipe prints after :func:`record_trained_episode`: where the recording is, how to
    open it, and a still drawn from it (written beside it); or, for ``path=None``, why ``setting``
    recorded nothing."""
    if path is None:
        return (f"{setting}: rerun recordings are of the data-collection task; env={cfg['env']['name']} "
                "is not recorded")
    from oceandiv.viz.rrd_figure import plot_recording

    return f"recording: {path}  (open with: rerun {path}); a still drawn from it: {plot_recording(path)}"


@torch.no_grad()
def record_agent_episode(env, policy: Callable[[TensorDictBase], TensorDictBase], path: str | Path, *,
                         steps: int | None = None, agent=None, cfg: Mapping | None = None,
                         candidates_at: int | None = None, candidate_steps: int = 30,
                         stages: Sequence[float | int] = (0.0, 0.5, 1.0), stage_output: str = "x",
                         device=None) -> Path:
    """Record one episode of ``policy`` on a one-env ``env``; with ``candidates_at`` also the K
    candidates of a diffusion ``agent`` at each of ``stages``, executed for ``candidate_steps``
    steps from the state of step ``candidates_at`` (``cfg`` is the env's composed config).

    Without ``candidates_at`` this is :func:`~oceandiv.viz.rerun_log.record_episode`."""
    if candidates_at is None:
        return record_episode(env, policy, path, steps=steps)
    from oceandiv.experiments.fig3_candidates import execute_stage_candidates
    from oceandiv.envs.transforms import unwrap

    if agent is None or agent.diffusion_actor is None or cfg is None:
        lacks = ("agent=None" if agent is None else f"agent={agent.name} has no diffusion actor"
                 if agent.diffusion_actor is None else "cfg=None")
        raise ValueError(f"candidates_at needs a diffusion agent (agent=...) and its config (cfg=...); got {lacks}")
    base = unwrap(env)
    n = min(checked_steps(base, steps), base.cfg.max_steps)
    # the state after the last step of a full episode is terminal: no decision is taken there
    last = n if n < base.cfg.max_steps else n - 1
    if not (is_int(candidates_at) and 0 <= candidates_at <= last):
        raise ValueError(f"candidates_at must be an integer step in [0, {last}] (the recorded episode's {n} steps"
                         + (", the last one ending it" if last < n else "") + f"), got {candidates_at!r}")
    if candidates_at + candidate_steps > base.cfg.max_steps:  # the candidates would stop at the episode's end
        raise ValueError(f"candidates_at={candidates_at} + candidate_steps={candidate_steps} runs past the episode's "
                         f"{base.cfg.max_steps} steps: at most {base.cfg.max_steps - candidates_at} candidate steps "
                         "fit from there")
    logged = []

    def candidates(rec: EpisodeRecorder, i: int, td: TensorDictBase) -> None:
        if i == candidates_at:
            # the candidates draw from the actor's generator: the episode goes on as without them
            with _kept_generators(_generators(agent)):
                run = execute_stage_candidates(agent, cfg, base.snapshot(), td, stages, candidate_steps,
                                               stage_output=stage_output, device=device)
            rec.log_candidates(run.paths, run.stage_labels, run.first_q.mean(-1), env=env,
                               q_label="Q(first decision)")
            logged.append(i)

    with EpisodeRecorder(path, env) as rec:
        taken = run_recorded_episode(rec, env, policy, n, on_state=candidates)
        if not logged:  # raised inside the recorder: the file stays at its .part name
            raise ValueError(f"the episode ended after {taken} steps, before candidates_at={candidates_at}: "
                             "pick an earlier step")
    return Path(path)
