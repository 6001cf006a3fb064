"""The training loop of diffusion-augmented TD3 and plain TD3 (paper Algorithm 1), top to bottom.

    collector (batched env + policy) --> replay buffer --> TD3 critic / delayed actor + target updates
                                                      \\-> diffusion denoising loss (diffusion_td3)

One ``train(cfg)`` call: build env, agent, collector, buffer and logger from the composed config;
seed the buffer (diffusion-generated transitions for ``diffusion_td3``, uniform random actions for
``td3``); then for every collected batch add it to the buffer, take ``updates_per_step`` gradient
updates per collected frame, decay the exploration noise, log, and checkpoint every
``checkpoint_every`` episodes. A non-finite loss stops the run with a :class:`NonFiniteError`
naming the tensor (and any non-finite parameters); the last good checkpoint stays on disk. ``resume=<checkpoint>`` continues a run
exactly where the checkpoint left it (networks, optimisers, replay buffer, env and RNG states),
with the checkpoint's own config (:func:`resume_config`): only :data:`RESUMABLE_KEYS` may change.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tqdm import tqdm

from oceandiv.checks import is_int, is_real
from oceandiv.config import (ABSENT_MEANS, RUN_INDEPENDENT_KEYS, check_against, check_top_level_keys, config_differences,
                             config_get, config_pop, config_set, resolve_device, run_seed, set_threads, to_dict, under)
from oceandiv.modules.networks import expand_done_to_group
from oceandiv.rng import resumed_first_env, stream_seed
from oceandiv.training.builders import (Agent, Keys, keys_for, make_agent, make_collector, make_env,
                                        make_logger, make_replay_buffer, make_transformed_env)
from oceandiv.training.agent_settings import AgentSettings, check_agent_config
from oceandiv.training.checkpoint import (CheckpointError, buffer_state, checkpoint_path, load_buffer_state,
                                         load_checkpoint, restore_part, save_checkpoint)
from oceandiv.training.distributed import collector_settings
from oceandiv.training.evaluation import EvalSettings

__all__ = ["TrainSettings", "NonFiniteError", "Trainer", "train", "check_run_config", "RESUMABLE_KEYS", "resume_config"]


class NonFiniteError(RuntimeError):
    """A loss became NaN/Inf; the message names it, any non-finite parameters (the trace of a
    non-finite gradient, found at the next update's loss) and the last good checkpoint."""


@dataclass(frozen=True)
class TrainSettings:
    """``cfg.train``: budget and schedule of one run (validated)."""

    episodes: int = 300  # total episodes, counted over all envs of the batch
    steps_per_batch: int = 10  # env steps per collector batch (frames = n_envs x this)
    warmup_frames: int = 1000  # frames collected before the first update (replay seeding)
    updates_per_step: float = 1.0  # gradient updates per collected frame
    buffer_size: int = 300_000
    checkpoint_every: int = 10  # episodes; 0 disables periodic checkpoints (a final one is written)
    checkpoint_buffer: bool = True  # store the replay buffer in checkpoints (exact resume)
    progress: bool = True

    def __post_init__(self):
        for key in ("episodes", "steps_per_batch", "buffer_size"):
            v = getattr(self, key)
            if not (is_int(v) and v >= 1):
                raise ValueError(f"train.{key} must be an integer >= 1, got {v!r}")
        for key in ("warmup_frames", "checkpoint_every"):
            v = getattr(self, key)
            if not (is_int(v) and v >= 0):
                raise ValueError(f"train.{key} must be an integer >= 0, got {v!r}")
        if not (is_real(self.updates_per_step) and self.updates_per_step >= 0):
            raise ValueError(f"train.updates_per_step must be a finite number >= 0, got {self.updates_per_step!r}")


# Keys stored in the replay buffer: what the losses read (everything else is dropped to save memory).
def _buffer_keys(keys: Keys) -> list:
    return [keys.state, keys.action, ("next", keys.state), ("next", keys.reward), ("next", keys.done),
            ("next", keys.terminated)]


def _finite(name: str, value: torch.Tensor, where: str, modules: Mapping[str, torch.nn.Module] | None = None) -> None:
    """Raise :class:`NonFiniteError` if ``value`` (a loss) is not finite, naming the parameters of
    ``modules`` that are non-finite too: a non-finite gradient of a finite loss shows there."""
    if bool(torch.isfinite(value).all()):
        return
    bad = [f"{m}.{k}" for m, mod in (modules or {}).items() for k, v in mod.named_parameters()
           if not bool(torch.isfinite(v).all())]
    cause = (f"; non-finite parameters {bad[:4]}{' ...' if len(bad) > 4 else ''} (written by an earlier "
             "update from a non-finite gradient)") if bad else ""
    raise NonFiniteError(f"non-finite {name} ({value.detach().flatten()[:4].tolist()}) {where}{cause}")



#: TD3's Gaussian exploration settings, which diffusion_td3 inherits from conf/agent/td3.yaml and ignores.
TD3_EXPLORATION_KEYS = ("exploration_sigma", "exploration_sigma_end", "exploration_anneal_frames")


def _warn_ignored_exploration(agent_cfg: Mapping[str, Any]) -> None:
    """A diffusion_td3 run given TD3's exploration settings is told they do nothing (its proposals'
    noise is ``agent.diffusion.noise_scale_start / noise_scale_end / noise_decay_frames``); a
    warning, not an error, so that a sweep over both agents may set them for TD3."""
    if agent_cfg.get("name") != "diffusion_td3":
        return
    changed = [f"agent.{k}={agent_cfg[k]!r}" for k in TD3_EXPLORATION_KEYS
               if k in agent_cfg and agent_cfg[k] != getattr(AgentSettings, k)]
    if changed:
        warnings.warn(f"{', '.join(changed)}: TD3's Gaussian exploration, which diffusion_td3 does not use (it explores "
                      "by its proposals' noise, agent.diffusion.noise_scale_start / noise_scale_end / "
                      "noise_decay_frames)", stacklevel=3)


def _cuda_index(device: torch.device) -> int:
    return device.index if device.index is not None else torch.cuda.current_device()


def cuda_rng_restores(states: Sequence[torch.Tensor], saved_index: int | None, index: int,
                      count: int) -> list[tuple[int, torch.Tensor]]:
    """The ``(GPU index, generator state)`` pairs a resume sets from a checkpoint's
    ``get_rng_state_all()`` ``states``: each GPU both machines have gets its saved state, and the
    run's GPU ``index`` the state of the GPU the checkpointed run drew on (``saved_index``), so a
    run moved from ``cuda:0`` to ``cuda:1`` continues its streams rather than replaying the start of
    one. Checkpoints without ``saved_index`` restore by position."""
    out = dict(enumerate(states[:count]))
    if saved_index is not None and saved_index < len(states) and index < count:
        out[index] = states[saved_index]
    return sorted(out.items(), key=lambda kv: kv[0])


@dataclass
class Progress:
    frames: int = 0
    episodes: int = 0
    updates: int = 0
    critic_updates: int = 0
    update_credit: float = 0.0  # fractional updates owed (updates_per_step x frames not yet spent)
    episode_rows: list = field(default_factory=list)  # per finished episode: metrics + episode index
    returns: list = field(default_factory=list)  # running return of each env's current episode
    wall_s: float = 0.0  # seconds spent in run() up to this state, over all resumes (0 in older checkpoints)
    # the last update's losses, which a batch without an update logs again ({} in older checkpoints)
    losses: dict = field(default_factory=dict)
    # state of run()'s on_episode hook, resumed with the run (e.g. TrainingRecorder's last recording)
    hooks: dict = field(default_factory=dict)

    def __post_init__(self):
        # a checkpoint's progress entry is read back into this: a wrong type would fail much later
        for name in ("frames", "episodes", "updates", "critic_updates"):
            v = getattr(self, name)
            if not (is_int(v) and v >= 0):
                raise TypeError(f"progress.{name} must be an integer >= 0, got {v!r}")
        if is_real(self.update_credit) and -1e-9 < self.update_credit < 0:
            # a rounding below zero, as checkpoints before Progress.owe could hold (-4e-16)
            self.update_credit = 0.0
        for name in ("update_credit", "wall_s"):
            if not (is_real(getattr(self, name)) and getattr(self, name) >= 0):
                raise TypeError(f"progress.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        for name in ("episode_rows", "returns"):
            if not isinstance(getattr(self, name), list):
                raise TypeError(f"progress.{name} must be a list, got {type(getattr(self, name)).__name__}")
        if not (isinstance(self.losses, dict) and all(isinstance(k, str) and is_real(v)
                                                      for k, v in self.losses.items())):
            raise TypeError(f"progress.losses must be a dict of loss names to numbers, got {self.losses!r}")
        if not isinstance(self.hooks, dict):
            raise TypeError(f"progress.hooks must be a dict, got {type(self.hooks).__name__}")

    def owe(self, frames: int, per_frame: float) -> int:
        """Add the updates ``frames x per_frame`` owes and return the whole ones due; the fraction
        carries over, so a run takes exactly ``per_frame`` updates per frame. A sum a rounding below a
        whole number (3 x 10/3) counts as that number, and the carry stays >= 0 (a checkpoint's
        progress is refused otherwise)."""
        self.update_credit += frames * per_frame
        due = int(self.update_credit + 1e-9)
        self.update_credit = max(0.0, self.update_credit - due)
        return due


#: What may change when a run continues from its checkpoint: the keys that do not change what it
#: computes (:data:`oceandiv.config.RUN_INDEPENDENT_KEYS`, ``train.episodes`` among them, to extend
#: it), where and how it is collected (e.g. a Ray run continued locally after its cluster went) and
#: whether later checkpoints hold the replay buffer (a resume from one without it warns).
RESUMABLE_KEYS = (*RUN_INDEPENDENT_KEYS, "collector", "device", "train.checkpoint_buffer")

_MISSING = object()


def resume_config(checkpoint: str | Path, requested: Mapping[str, Any], overrides: Sequence[str] = ()) -> dict:
    """The config that continues the run of ``checkpoint``: the checkpoint's own, with the values
    of ``requested`` (the composed command-line config) at the keys the command line's Hydra
    ``overrides`` set (e.g. ``["resume=...", "train.episodes=600"]``) where those are
    :data:`RESUMABLE_KEYS`.

    Any other override must leave the run as the checkpoint has it (repeating the run's own
    ``sea_state=ves`` is fine); one that changes it raises a ValueError naming the keys, so a
    resumed run never quietly continues with another sea, agent or budget per frame. Overrides of
    keys the composed config does not hold (``experiment=...``, which sets others) are checked by
    comparing the whole requested config. A group override (``collector=process``) brings that
    group's values as a fresh run would get them, not merged into the checkpoint's; ``~key``
    drops a resumable key (its default applies)."""
    saved = load_checkpoint(checkpoint, mmap=True)["config"]
    requested = to_dict(requested)
    out = copy.deepcopy(saved)
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~").split("@", 1)[0]
        if key == "resume":
            continue
        if under(key, RESUMABLE_KEYS):
            value = config_get(requested, key, _MISSING)
            if value is _MISSING:  # ~key: as on a fresh run, the key goes (its default applies)
                config_pop(out, key)
            else:
                config_set(out, key, value)
            continue
        new, old = config_get(requested, key, _MISSING), config_get(saved, key, _MISSING)
        if new is _MISSING:
            diff = config_differences(saved, requested, ignore=RESUMABLE_KEYS)
        else:
            # a group repeated (agent=diffusion_td3) may differ from the run at its resumable keys
            # a key the run was saved without matches what its absence means (ABSENT_MEANS)
            diff = config_differences({} if old is _MISSING else {key: old}, {key: new}, ignore=RESUMABLE_KEYS)
        if diff:
            added = [f"{k}={str(ABSENT_MEANS[k]).lower()}" for k in diff if k in ABSENT_MEANS]
            hint = (f"; {added} keep what the run had: keys added to conf/ since it was saved" if added else "")
            raise ValueError(f"resume: {o!r} changes {diff} of the run in {checkpoint}; a continued run keeps "
                             f"its config except {list(RESUMABLE_KEYS)} (start a new run for another config)"
                             + hint)
    return out


class Trainer:
    """Holds the pieces of one run; :meth:`run` trains, :meth:`checkpoint` / :meth:`load` persist it.

    Args:
        cfg: the composed config (groups env, sea_state, controller, agent, logger; ``train``;
            ``seed``, ``device``).
        run_dir: where logs and checkpoints go.
    """

    def __init__(self, cfg: Mapping[str, Any], run_dir: str | Path):
        self.cfg = to_dict(cfg)
        check_top_level_keys(self.cfg)
        self.run_dir = Path(run_dir)
        self.settings = TrainSettings(**check_against(TrainSettings, self.cfg.get("train", {}), "train"))
        # checked here, before hours of training, though only the recipe's evaluation afterwards reads it
        self.eval_settings = EvalSettings(**check_against(EvalSettings, self.cfg.get("eval", {}), "eval"))
        self.seed = run_seed(self.cfg)
        set_threads(self.cfg.get("threads", 1))
        torch.manual_seed(stream_seed(self.seed, "torch"))  # network init, replay sampling, TD3 noise
        self.device = resolve_device(self.cfg.get("device", "auto"))
        self.base_env = make_env(self.cfg, device=self.device)
        self.keys = keys_for(self.base_env)
        # checked before the env is wrapped with its history_length (make_agent checks it again)
        agent_cfg = check_agent_config(self.cfg["agent"])
        _warn_ignored_exploration(agent_cfg)
        self.env = make_transformed_env(self.base_env, int(agent_cfg["history_length"]), self.keys)
        self.agent: Agent = make_agent(agent_cfg, self.env, self.keys, seed=self.seed)
        self.buffer = make_replay_buffer(self.settings.buffer_size, self.device)
        self.progress = Progress()
        cfg_env = self.base_env.cfg
        self.steps_per_episode = getattr(cfg_env, "max_steps", None) or cfg_env.episode_steps
        self.frames_per_batch = self.base_env.n_envs * self.settings.steps_per_batch
        coll = collector_settings(self.cfg)
        workers = 1 if coll.backend == "local" else coll.num_workers
        self._workers_reset_envs = coll.backend != "local"  # remote workers start from their own reset
        envs = self.base_env.n_envs * workers
        where = f"env.n_envs={self.base_env.n_envs}" + (f" x collector.num_workers={workers}" if workers > 1 else "")
        episodes = self.settings.episodes
        if episodes < envs:
            raise ValueError(f"train.episodes={episodes} must be >= {where}: the run's "
                             f"{episodes * self.steps_per_episode} frames are shared by the envs side by side, "
                             "so none would finish an episode")
        if episodes % envs:
            # The envs finish their episodes in rounds of `envs`; a partial round would leave the run
            # short of the episodes asked for (e.g. 288 of 300 with 32 envs), so run the next round out.
            rounded = math.ceil(episodes / envs) * envs
            warnings.warn(f"train.episodes={episodes} is not a multiple of the {envs} envs collecting side by "
                          f"side ({where}): training {rounded} episodes, the next multiple", stacklevel=2)
            episodes = rounded
        self.episodes = episodes
        self.total_frames = episodes * self.steps_per_episode
        self._check_learning_budget(int(agent_cfg["batch_size"]))
        self.logger = None
        self.last_checkpoint: Path | None = None
        self._carrier: TensorDict | None = None
        self._runtime: dict | None = None

    def _check_learning_budget(self, batch_size: int) -> None:
        """Refuse a run that asks for updates (``train.updates_per_step > 0``) but could never make
        one: updates start once ``train.warmup_frames`` frames are in and the buffer holds a batch."""
        s = self.settings
        if s.updates_per_step == 0:
            return  # a collection-only run, asked for
        budget = (f"the run's {self.total_frames} frames ({self.episodes} episodes x "
                  f"{self.steps_per_episode} steps per episode)")
        if s.warmup_frames > self.total_frames:
            raise ValueError(f"train.warmup_frames={s.warmup_frames} exceeds {budget}: no update would run; "
                             "lower train.warmup_frames or raise train.episodes (or set train.updates_per_step=0 "
                             "for a run without learning)")
        if s.buffer_size < batch_size:
            raise ValueError(f"train.buffer_size={s.buffer_size} is smaller than agent.batch_size={batch_size}: "
                             "the buffer could never hold a batch, so no update would run")
        if self.total_frames < batch_size:
            raise ValueError(f"agent.batch_size={batch_size} exceeds {budget}: the buffer could never hold a "
                             "batch, so no update would run")

    # ------------------------------------------------------------------ persistence
    def _rng_state(self) -> dict:
        a = self.agent
        out = {"torch": torch.get_rng_state(), "device_type": self.device.type}
        if self.device.type == "cuda":  # replay sampling, TD3 target and exploration noise draw here
            out["cuda"] = torch.cuda.get_rng_state_all()
            out["cuda_index"] = _cuda_index(self.device)
        if a.diffusion_actor is not None:
            out["diffusion_actor"] = a.diffusion_actor.generator(self.device).get_state()
            out["selector"] = a.policy.selector.generator.get_state()
            out["diffusion_loss"] = a.diffusion_loss.generator.get_state()
        return out

    def checkpoint(self, name: str = "last.pt") -> Path:
        """Write the full run state to ``<run_dir>/checkpoints/<name>`` (atomic)."""
        a = self.agent
        for mod_name, m in a.modules().items():
            for k, v in m.state_dict().items():
                if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all()):
                    raise NonFiniteError(f"non-finite parameter {mod_name}.{k}; not overwriting the last good "
                                         f"checkpoint {self.last_checkpoint}")
        modules = {k: m.state_dict() for k, m in a.modules().items()}
        env_state = self.base_env.snapshot() if hasattr(type(self.base_env), "snapshot") else None
        carrier = self._carrier if env_state is not None else None
        if a.exploration is not None:
            modules["exploration"] = a.exploration.state_dict()
        payload = {
            "config": self.cfg,
            "modules": modules,
            "optimizers": {k: o.state_dict() for k, o in a.optimizers.items()},
            "rng": self._rng_state(),
            "progress": vars(self.progress).copy(),
            # envs without snapshot() (a plain TorchRL env) resume from a fresh reset instead, and
            # the in-flight step belongs to the state it came from
            # the env's state only with the step in flight from it: a worker collector's learner env
            # never ran, and a resume continues from both or neither
            "env": env_state if carrier is not None else None,
            "carrier": carrier,
            "buffer": buffer_state(self.buffer) if self.settings.checkpoint_buffer else None,
            "noise_scale": None if a.diffusion_actor is None else a.diffusion_actor.noise_scale,
        }
        path = save_checkpoint(checkpoint_path(self.run_dir, name), payload)
        self.last_checkpoint = path
        return path

    def load(self, path: str | Path) -> None:
        """Restore a checkpoint written by :meth:`checkpoint` into this run, whose config must be the
        checkpoint's except :data:`RESUMABLE_KEYS` (else a ValueError names the keys that differ)."""
        data = load_checkpoint(path, map_location=self.device)
        a = self.agent
        for part in ("config", "modules", "optimizers", "rng", "progress"):
            if not isinstance(data[part], Mapping):
                raise CheckpointError(f"checkpoint: {str(path)!r} entry {part!r} must be a mapping, got "
                                      f"{type(data[part]).__name__}")
        for part in ("env", "carrier"):
            if data.get(part) is not None and not isinstance(data[part], TensorDictBase):
                raise CheckpointError(f"checkpoint: {str(path)!r} entry {part!r} must be a TensorDict or None, got "
                                      f"{type(data[part]).__name__}")
        diff = config_differences(data["config"], self.cfg, ignore=RESUMABLE_KEYS)
        if diff:
            raise ValueError(f"resume: {path} is a run of another config (differs at {diff}); build the "
                             "Trainer from resume_config(path, ...) or the run's own config")
        for k, m in a.modules().items():
            restore_part(path, "module", k, m.load_state_dict, data["modules"].get(k))
        if a.exploration is not None and "exploration" in data["modules"]:
            restore_part(path, "module", "exploration", a.exploration.load_state_dict, data["modules"]["exploration"])
        for k, o in a.optimizers.items():
            restore_part(path, "optimizer", k, o.load_state_dict, data["optimizers"].get(k))
        if a.diffusion_actor is not None:
            restore_part(path, "entry", "noise_scale", a.diffusion_actor.set_noise_scale, data.get("noise_scale"))
        restore_part(path, "entry", "progress", lambda v: setattr(self, "progress", Progress(**v)), data["progress"])
        if a.exploration is not None and "exploration" not in data["modules"]:
            # a checkpoint from before the noise module was saved: its annealed sigma, as run() sets it,
            # not the initial one for the first batch after the resume
            a.exploration.sigma.fill_(a.noise_schedule.value(self.progress.frames))
        restore_part(path, "entry", "rng", self._check_rng, data["rng"])
        if config_get(data["config"], "train.checkpoint_buffer", True):
            restore_part(path, "entry", "buffer", lambda b: load_buffer_state(self.buffer, b), data.get("buffer"))
        elif self.progress.frames:
            warnings.warn(f"{path} was written with train.checkpoint_buffer=false: the run continues from an empty "
                          f"replay buffer (the {self.progress.frames} frames collected before are not in it), "
                          "not as it would have run uninterrupted", stacklevel=2)
        env, carrier = data.get("env"), data.get("carrier")
        if (self.progress.frames and hasattr(type(self.base_env), "snapshot")
                and config_get(data["config"], "collector.backend", "local") == "local"):
            # a local collector's checkpoint holds the env's state and the step in flight from it
            restore_part(path, "entry", "env", lambda v: None, env)
            restore_part(path, "entry", "carrier", lambda v: None, carrier)
        if carrier is None:
            # the env's state without the step in flight from it (a worker collector's checkpoint: the
            # learner's own env never ran) is no state to continue from: the collector's reset stands
            env = None
        # RNG streams, env state and the collector's in-flight step are applied by run() once the
        # new collector exists: building a collector resets the env and runs the policy once.
        self._runtime = {"rng": data["rng"], "env": env, "carrier": carrier,
                         "by_workers": config_get(data["config"], "collector.backend", "local") != "local"}
        _trim_csv_logs(self.run_dir / "train" / "scalars", self.progress.frames, self.progress.episodes)
        self.last_checkpoint = Path(path)

    def _check_rng(self, rng: Mapping) -> None:
        """The generator states :meth:`_restore_runtime` reads (KeyError naming the missing ones)."""
        need = ["torch"]
        saved = rng.get("device_type", "cuda" if "cuda" in rng else "cpu")  # as _restore_runtime reads it
        if self.agent.diffusion_actor is not None and saved == self.device.type:
            need += ["diffusion_actor", "selector", "diffusion_loss"]
        missing = [k for k in need if k not in rng]
        if missing:
            raise KeyError(f"no generator state {missing}")
        for k in need:  # else a garbled state fails only in run(), with a bare torch error
            if not (isinstance(rng[k], torch.Tensor) and rng[k].dtype == torch.uint8):
                raise TypeError(f"generator state {k!r} must be a uint8 tensor, got {rng[k]!r:.80}")
            if k == "torch" or saved == "cpu":  # a trial on a scratch generator of its kind
                torch.Generator().set_state(rng[k].cpu())

    def _restore_runtime(self, collector) -> None:
        rt, a = self._runtime, self.agent
        rng = rt["rng"]
        # Generator states are CPU byte tensors whatever the generator's device (load() maps
        # the checkpoint to the run's device)
        torch.set_rng_state(rng["torch"].cpu())
        if "cuda" in rng and self.device.type == "cuda":
            for i, state in cuda_rng_restores(rng["cuda"], rng.get("cuda_index"), _cuda_index(self.device),
                                              torch.cuda.device_count()):
                torch.cuda.set_rng_state(state.cpu(), i)
        frames = self.progress.frames
        fresh = lambda purpose: stream_seed(self.seed, f"{purpose} after frame {frames}")  # noqa: E731
        # checkpoints before the key: a CUDA run's also holds the CUDA generator states
        saved = rng.get("device_type", "cuda" if "cuda" in rng else "cpu")
        if saved != self.device.type:
            # a CPU generator's state does not fit a CUDA (Philox) generator, nor the reverse
            warnings.warn(f"resume: the checkpoint's noise streams are {saved} generator states and this run is on "
                          f"{self.device.type}; they restart from seed {self.seed} at frame {self.progress.frames} "
                          "(the diffusion proposals, and on CUDA also replay sampling and the TD3 noise), so the "
                          f"continued run differs from one that stayed on {saved}", stacklevel=2)
            self._reseed_proposals(fresh)
            if a.diffusion_actor is not None:
                a.diffusion_loss.generator.manual_seed(fresh("diffusion_loss"))
            if self.device.type == "cuda":  # else the CUDA streams would replay the first run's from its seed
                torch.cuda.manual_seed_all(fresh("cuda"))
        elif a.diffusion_actor is not None:
            a.diffusion_actor.generator(self.device).set_state(rng["diffusion_actor"].cpu())
            a.policy.selector.generator.set_state(rng["selector"].cpu())
            a.diffusion_loss.generator.set_state(rng["diffusion_loss"].cpu())
        if rt["env"] is not None:
            self.base_env.restore(rt["env"].to(self.device))
        if rt["carrier"] is not None:
            collector._carrier = self._carrier_for(rt["carrier"].to(self.device).clone(), collector._carrier)
        elif rt.get("by_workers") and frames and collector._carrier is not None:
            # Workers collected the run: this learner's env and proposal streams never ran, so from
            # their fresh states they would replay the run's first envs and noise. New envs, as
            # resumed workers get (oceandiv.training.distributed.RemoteCollection), and new streams.
            self._reseed_proposals(fresh)
            if hasattr(self.base_env, "first_env"):
                self.base_env.first_env = resumed_first_env(frames, self.base_env.n_envs)
                self.base_env.set_seed(self.seed)
                collector._carrier.update(self.env.reset())
        self._runtime = None

    def _reseed_proposals(self, fresh) -> None:
        """The diffusion proposal and selection streams from ``fresh(purpose)`` seeds (no-op for TD3)."""
        a = self.agent
        if a.diffusion_actor is not None:
            a.diffusion_actor.manual_seed(fresh("diffusion_actor"))
            a.policy.selector.generator.manual_seed(fresh("selector"))

    def _carrier_for(self, saved: TensorDict, fresh: TensorDict | None) -> TensorDict:
        """The checkpoint's in-flight step, completed with the entries this code's env writes that
        it lacks (an episode metric added since it was written): they take the collector's reset
        value, as the restored env's state does, with a warning. Its other entries (the policy's
        outputs, which a fresh carrier has not yet) stay."""
        if fresh is None:
            return saved
        missing = sorted(set(fresh.keys(True, True)) - set(saved.keys(True, True)), key=str)
        if missing:
            for k in missing:
                saved.set(k, fresh.get(k).clone())
            warnings.warn(f"resume: the checkpoint's in-flight step lacks {missing} (written by older code); they "
                          "start from their reset values", stacklevel=3)
        return saved

    # ------------------------------------------------------------------ updates
    def _update(self) -> dict[str, torch.Tensor]:
        """One gradient update: critic; actor + targets every ``policy_delay``; diffusion. Returns the
        detached losses as tensors: the run reads only a batch's last update's values, so a host copy
        per update would stall CUDA for nothing (the finiteness checks are the only syncs)."""
        a, p = self.agent, self.progress
        where = f"at update {p.updates}; last good checkpoint: {self.last_checkpoint}"
        sample = self.buffer.sample(int(a.cfg["batch_size"]))
        q_loss, _ = a.td3_loss.value_loss(sample)
        _finite("loss_qvalue", q_loss, where, a.modules())
        a.optimizers["critic"].zero_grad(set_to_none=True)
        q_loss.backward()
        a.optimizers["critic"].step()
        out = {"loss_qvalue": q_loss.detach()}
        p.critic_updates += 1
        if p.critic_updates % int(a.cfg["policy_delay"]) == 0:
            actor_loss, _ = a.td3_loss.actor_loss(sample)
            _finite("loss_actor", actor_loss, where, a.modules())
            a.optimizers["actor"].zero_grad(set_to_none=True)
            actor_loss.backward()
            a.optimizers["actor"].step()
            a.target_updater.step()
            out["loss_actor"] = actor_loss.detach()
        if a.diffusion_loss is not None:
            dsample = self.buffer.sample(int(a.cfg["diffusion"]["batch_size"]))
            d_loss = a.diffusion_loss(dsample)["loss_diffusion"]
            _finite("loss_diffusion", d_loss, where, a.modules())
            a.optimizers["diffusion"].zero_grad(set_to_none=True)
            d_loss.backward()
            a.optimizers["diffusion"].step()
            out["loss_diffusion"] = d_loss.detach()
        p.updates += 1
        return out

    def store(self, batch) -> TensorDict:
        """Add a collected batch ``[n_envs, steps]`` to the replay buffer (the keys the losses read,
        done flags broadcast to the agent group); returns the flattened batch ``[n_envs x steps]``."""
        batch = batch.reshape(-1)
        if self.keys.group is not None:
            expand_done_to_group(batch, group=self.keys.group)
        kept = batch.select(*_buffer_keys(self.keys))
        floats = [(k, v) for k, v in kept.items(True, True) if v.is_floating_point()]
        # one host sync a batch: a NaN stored would surface updates later, and in every checkpoint since
        if floats and not bool(torch.stack([torch.isfinite(v).all() for _, v in floats]).all()):
            bad = [k for k, v in floats if not bool(torch.isfinite(v).all())]
            raise NonFiniteError(f"non-finite {bad} in the batch collected after frame {self.progress.frames}; it "
                                 f"was not stored (last good checkpoint: {self.last_checkpoint})")
        self.buffer.extend(kept)
        return batch

    def _episode_returns(self, batch, rows: slice | None = None, num_envs: int | None = None) -> list[float]:
        """Accumulate rewards per env over the batch ``[n_envs, steps]``; returns finished returns
        in the order the flattened batch lists their ends.

        ``rows``: which of the collector's ``num_envs`` envs the batch rows are (an unsynchronised
        worker's batch holds only its own envs); default all of them."""
        # On the host: tiny tensors, and a float cumsum on CUDA is not deterministic. Team reward
        # over AUVs in float64, so that long episodes' sums do not drift.
        reward = batch["next", self.keys.reward].cpu()
        reward = reward.reshape(*batch.batch_size, -1).sum(-1, dtype=torch.float64)
        done = batch["next", "done"].cpu().reshape(*batch.batch_size)
        n_envs, steps = batch.batch_size
        num_envs = n_envs if num_envs is None else num_envs
        first = 0 if rows is None else rows.start
        own = slice(first, first + n_envs)
        running = torch.tensor(self.progress.returns or [0.0] * num_envs, dtype=torch.float64)
        reward[:, 0] += running[own]
        total = reward.cumsum(1)  # the running return at every step
        # An episode's return is the running total at its end minus the total at the env's previous
        # end in this batch (0 for its first end). Boolean indexing lists ends in row-major (env,
        # step) order, the order of the flattened batch.
        at_end = total[done]
        env_of_end = done.nonzero()[:, 0]
        before = torch.zeros_like(at_end)
        same_env = env_of_end[1:] == env_of_end[:-1]
        before[1:] = torch.where(same_env, at_end[:-1], torch.zeros_like(at_end[:-1]))
        step = torch.arange(steps).expand_as(done)
        last_end = torch.where(done, step, -1).amax(1, keepdim=True)
        at_last_end = torch.where(last_end >= 0, total.gather(1, last_end.clamp(min=0)), 0.0)
        running[own] = (total[:, -1:] - at_last_end).squeeze(1)
        self.progress.returns = running.tolist()
        return (at_end - before).tolist()

    def _check_fresh_run_dir(self) -> None:
        """A run started from scratch refuses a directory holding another run's checkpoint (it would
        be overwritten, and the CSV logger appends to that run's logs) and clears the logs of an
        attempt that stopped before its first checkpoint, with a warning."""
        ckpt = checkpoint_path(self.run_dir)
        if ckpt.exists():
            raise ValueError(f"{self.run_dir} already holds a run ({ckpt}): continue it with resume={ckpt}, or "
                             "train into another directory (train.py: hydra.run.dir=...)")
        scalars = self.run_dir / "train" / "scalars"
        stale = sorted(scalars.rglob("*.csv")) if scalars.is_dir() else []
        if stale:
            warnings.warn(f"{self.run_dir} holds the CSV logs of a run that stopped before its first checkpoint "
                          f"({len(stale)} files under {scalars}): cleared, so this run's CSV logs are its own "
                          "(other loggers' files are left)", stacklevel=3)
            for path in stale:
                path.unlink()

    # ------------------------------------------------------------------ main loop
    def run(self, on_episode=None) -> Progress:
        """Train until ``train.episodes`` episodes are done (continuing after :meth:`load`)."""
        s, a, p = self.settings, self.agent, self.progress
        if self.logger is None:
            if self.last_checkpoint is None:
                self._check_fresh_run_dir()
            self.logger = make_logger(self.cfg.get("logger", {}), str(self.run_dir), "train")
        remaining = self.total_frames - p.frames
        if p.frames and (self._workers_reset_envs or self._runtime is not None and self._runtime["carrier"] is None):
            # The envs start new episodes (workers from their own reset; a checkpoint without the
            # in-flight step): the episodes cut short are not counted, so the frames left are those of
            # the episodes left, or the run would end short of train.episodes.
            remaining = max(0, self.episodes - p.episodes) * self.steps_per_episode
        if remaining <= 0:
            return p
        warm = s.warmup_frames if a.cfg.get("warmup") == "random" else 0
        # TorchRL picks the random policy per batch, so the batch in which the warm-up ends is all
        # random; asking for whole batches states that count instead of TorchRL warning about it
        # (worker collectors round to their own batches, RemoteCollection._random_frames_arg).
        fpb = self.frames_per_batch
        random_frames = -(-max(0, warm - p.frames) // fpb) * fpb
        collector = make_collector(self.env, a.policy, fpb, remaining,
                                   init_random_frames=random_frames, device=self.device,
                                   cfg=self.cfg, frames_done=p.frames, on_failure=self.checkpoint)
        bar = tqdm(total=p.frames + remaining, initial=p.frames, disable=not s.progress, unit="frame",
                   dynamic_ncols=True, desc=f"{a.name}")
        try:
            if collector._carrier is None:  # collector=process / ray: the workers start fresh episodes
                p.returns = []
            env_rows = getattr(collector, "env_rows", lambda batch: None)
            num_envs = getattr(collector, "num_envs", None)
            if self._runtime is not None:
                if self._runtime["carrier"] is None:
                    # A checkpoint without the in-flight step (from collector=process / ray, or written
                    # before the first batch): this collector's episodes start from its own reset, so
                    # returns accumulated before it do not belong to them.
                    p.returns = []
                self._restore_runtime(collector)
            next_ckpt = (p.episodes // s.checkpoint_every + 1) * s.checkpoint_every if s.checkpoint_every else None
            losses: dict[str, float] = dict(p.losses)
            t0, frames0, wall0 = time.perf_counter(), p.frames, p.wall_s
            for batch in collector:
                self._carrier = None if collector._carrier is None else collector._carrier.clone()
                finished = self._episode_returns(batch, env_rows(batch), num_envs)
                batch = self.store(batch)
                n = batch.numel()
                p.frames += n
                if a.diffusion_actor is not None:
                    a.diffusion_actor.set_noise_scale(a.noise_schedule.value(p.frames))
                if a.exploration is not None:
                    a.exploration.sigma.fill_(a.noise_schedule.value(p.frames))
                if p.frames >= s.warmup_frames and len(self.buffer) >= int(a.cfg["batch_size"]):
                    due = p.owe(n, s.updates_per_step)
                    if due:
                        for _ in range(due):
                            last_losses = self._update()
                        losses = p.losses = {k: v.item() for k, v in last_losses.items()}
                done = batch["next", "done"].reshape(-1)
                if bool(done.any()):
                    has_metrics = "episode" in batch["next"].keys()
                    # one host copy of the finished episodes' metrics, not a read per metric and env
                    ends = {k: v.tolist() for k, v in batch["next", "episode"][done].cpu().items()} \
                        if has_metrics else {}
                    for i, ret in enumerate(finished):
                        row = {k: float(v[i]) for k, v in ends.items()}
                        row["return"] = ret
                        row["episode"] = p.episodes
                        p.episode_rows.append(row)
                        for k, v in row.items():
                            self.logger.log_scalar(f"episode/{k}", v, step=p.episodes)
                        p.episodes += 1
                        if on_episode is not None:
                            on_episode(row)
                    last = p.episode_rows[-1]
                    shown = {k: f"{last[k]:.3g}" for k in ("return", "sdr_mbps", "ssn", "ec_w") if k in last}
                    bar.set_postfix(ep=p.episodes, q=f"{losses.get('loss_qvalue', float('nan')):.3g}", **shown)
                for k, v in losses.items():
                    self.logger.log_scalar(f"train/{k}", v, step=p.frames)
                elapsed = time.perf_counter() - t0
                p.wall_s = wall0 + elapsed
                # frames of this run() call: a resumed run's earlier frames took earlier time
                self.logger.log_scalar("train/fps", (p.frames - frames0) / max(elapsed, 1e-9), step=p.frames)
                bar.update(n)
                if next_ckpt is not None and p.episodes >= next_ckpt:
                    self.checkpoint()
                    # from the episode count, as a resumed run computes it
                    next_ckpt = (p.episodes // s.checkpoint_every + 1) * s.checkpoint_every
                if p.episodes >= self.episodes:
                    # the frame budget assumes full episodes: ones cut short (env.terminate_on_collision)
                    # would leave frames for more episodes than train.episodes
                    break
        finally:  # also on a stop (a failed resume, NaN guard, failed worker, Ctrl-C): no worker outlives it
            bar.close()
            collector.shutdown()
        self.checkpoint()
        return p


def _trim_csv_logs(scalars: Path, frames: int, episodes: int) -> None:
    """Drop the CSV logger's rows past a checkpoint being resumed (``train/*`` are logged at frame
    counts, ``episode/*`` at episode indices): TorchRL's CSV logger appends, so the steps run again
    after a stop past the checkpoint would be in its files twice."""
    for path in scalars.rglob("*.csv") if scalars.is_dir() else ():
        last = episodes - 1 if path.parent.name == "episode" else frames
        lines = path.read_text().splitlines(keepends=True)
        kept = [ln for ln in lines if ln.strip() and int(float(ln.split(",", 1)[0])) <= last]
        if len(kept) != len(lines):
            path.write_text("".join(kept))


def check_run_config(cfg: Mapping[str, Any], what: str = "the run") -> None:
    """Refuse ``cfg`` now as :class:`Trainer` would when the run starts: builds its settings, env and
    agent on the CPU (its ``device`` is only resolved: no CUDA context is started here; nothing runs,
    nothing is written). torch's global RNG states (CPU, and CUDA when initialised) and thread count
    are left as they were; the Trainer's warnings are not shown twice. A ``ValueError`` names ``what``."""
    rng, threads = torch.get_rng_state(), torch.get_num_threads()
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None
    try:
        resolve_device(cfg.get("device", "auto"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Trainer({**to_dict(cfg), "device": "cpu"}, Path("unused-run-dir"))
    except ValueError as e:
        raise ValueError(f"{what}: {e}") from e
    finally:
        torch.set_rng_state(rng)
        torch.set_num_threads(threads)
        if cuda is not None:
            torch.cuda.set_rng_state_all(cuda)


def train(cfg: Mapping[str, Any], run_dir: str | Path, resume: str | Path | None = None) -> Trainer:
    """Build a :class:`Trainer` for ``cfg``, optionally restore ``resume``, run it, return it."""
    trainer = Trainer(cfg, run_dir)
    if resume is not None:
        trainer.load(resume)
    trainer.run()
    return trainer
