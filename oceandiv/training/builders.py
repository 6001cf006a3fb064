"""``make_*`` factories that turn a composed Hydra config into library objects.

Recipes call these; every piece is also usable by hand (see the README and notebooks).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import Compose, DoubleToFloat, TransformedEnv
from torchrl.modules import AdditiveGaussianModule
from torchrl.record.loggers import get_logger

from oceandiv.config import (ABSENT_MEANS, check_against, controller_from_cfg, int_setting, resolve_device, run_seed,
                             sea_state_from_cfg, time_hidden_of, to_dict)
from oceandiv.envs.data_collection import DataCollectionEnv, config_from_dict
from oceandiv.envs.tracking import TrackingConfig, TrackingEnv
from oceandiv.envs.transforms import HistoryEncoding
from oceandiv.modules.diffusion_actor import DiffusionActor, NoiseScaleSchedule
from oceandiv.modules.networks import make_td3_actor, make_td3_loss, make_twin_critic
from oceandiv.modules.precondition import GaussianPriorDenoiser
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.selection import CriticSelector, DiffusionPolicy, TwinQ
from oceandiv.modules.unet1d import ConditionalUnet1D
from oceandiv.objectives.diffusion import DiffusionLoss
from oceandiv.physics.acoustics import AcousticChannel
from oceandiv.rng import stream_seed
from oceandiv.training.agent_settings import AGENTS, check_agent_config

__all__ = ["Keys", "Agent", "AGENTS", "ENVS", "keys_for", "resolve_dtype", "make_env", "make_transformed_env", "make_agent",
           "make_adam", "make_collector", "make_replay_buffer", "make_logger"]


@dataclass(frozen=True)
class Keys:
    """TensorDict keys the agent pieces use; the defaults are the multi-agent ``("agents", ...)`` ones.

    For a plain single-agent env use ``Keys.single_agent()``."""

    observation: Any = ("agents", "observation")
    state: Any = ("agents", "state")
    action: Any = ("agents", "action")
    reward: Any = ("agents", "reward")
    done: Any = ("agents", "done")
    terminated: Any = ("agents", "terminated")
    value: Any = ("agents", "state_action_value")
    candidates: Any = ("agents", "candidates")
    candidate_actions: Any = ("agents", "candidate_actions")
    candidate_index: Any = ("agents", "candidate_index")
    candidate_q: Any = ("agents", "candidate_q")
    group: Any = "agents"

    @classmethod
    def single_agent(cls) -> "Keys":
        return cls("observation", "state", "action", "reward", "done", "terminated", "state_action_value",
                   "candidates", "candidate_actions", "candidate_index", "candidate_q", None)

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def resolve_dtype(name: str) -> torch.dtype:
    if name not in _DTYPES:
        raise ValueError(f"env.dtype must be one of {sorted(_DTYPES)}, got {name!r}")
    return _DTYPES[name]


ENVS = ("data_collection", "tracking")


def make_env(cfg: Mapping[str, Any], n_envs: int | None = None, seed: int | None = None,
             device: str | torch.device | None = None, first_env: int = 0):
    """The env of a composed config: ``env.name`` = ``data_collection`` (the paper's task) or
    ``tracking`` (single-AUV reference tracking), with the ``sea_state`` and ``controller`` groups.

    ``n_envs``, ``seed`` and ``device`` override ``env.n_envs``, ``seed`` and ``device``; ``first_env``
    is the index of the batch's first env among the run's (a collection worker's offset, so its envs
    are those of one larger batch)."""
    env_cfg = to_dict(cfg["env"])
    name = env_cfg.pop("name", "data_collection")
    if name not in ENVS:
        raise ValueError(f"env.name must be one of {list(ENVS)}, got {name!r}")
    n = int_setting({"env.n_envs": env_cfg.pop("n_envs", 1) if n_envs is None else n_envs}, "env.n_envs",
                    minimum=1)
    env_cfg.pop("n_envs", None)
    dtype = resolve_dtype(env_cfg.pop("dtype", "float32"))
    compile_ = env_cfg.pop("compile_physics", False)
    if not isinstance(compile_, bool):
        raise ValueError(f"env.compile_physics must be true or false, got {compile_!r}")
    if name == "tracking" and compile_:
        raise ValueError("env.compile_physics is only available for env.name=data_collection")
    common = dict(sea_state=sea_state_from_cfg(cfg["sea_state"]), batch_size=(n,),
                  seed=run_seed(cfg) if seed is None else int(seed),
                  device=resolve_device(cfg.get("device", "auto") if device is None else device), dtype=dtype)
    if name == "tracking":
        if "episode_s" in env_cfg:  # the experiment presets (demo, quick, paper) set it for data collection
            raise ValueError("env.episode_s is the data-collection task's episode length (experiment=demo, quick "
                             "and paper set it); env=tracking counts env.episode_steps instead: drop the "
                             "experiment preset or the key")
        tcfg = TrackingConfig(**check_against(TrackingConfig, env_cfg, "env"))
        return TrackingEnv(tcfg, controller=controller_from_cfg(cfg["controller"], dt=tcfg.physics_dt_s),
                           first_env=int(first_env), **common)
    channel = AcousticChannel(**check_against(AcousticChannel, env_cfg.pop("channel", {}) or {}, "env.channel"))
    # a run saved before the key existed keeps the autopilot it was trained with
    env_cfg.setdefault("hold_when_stopped", ABSENT_MEANS["env.hold_when_stopped"])
    task = config_from_dict(env_cfg)
    return DataCollectionEnv(task, controller=controller_from_cfg(cfg["controller"], dt=task.physics_dt_s),
                             channel=channel, compile_physics=compile_, first_env=int(first_env), **common)


# ----------------------------------------------------------------------------------------- agent
@dataclass
class Agent:
    """Everything an algorithm needs, built from ``cfg.agent`` for one env.

    policy: acts during collection (diffusion proposal + critic selection, or TD3 actor + noise).
    eval_policy: what evaluation runs, in DETERMINISTIC exploration mode (same modules): TD3's actor
    without its noise; for diffusion-TD3 the collection policy itself, whose proposals still sample
    at the noise scale training reached (from a seeded generator: repeatable, not noise-free) and
    whose selector then takes the argmax.
    td3_loss / target_updater: ``TD3Loss`` and its ``SoftUpdate``.
    diffusion_loss: the diffusion ``LossModule`` (None for plain TD3).
    optimizers: name -> optimizer (``critic``, ``actor``, ``diffusion``).
    diffusion_actor: the proposal module (None for TD3); exploration: the Gaussian noise module (TD3).
    noise_schedule: the linear decay over collected frames of diffusion-TD3's proposal noise scale or
    of TD3's exploration sigma.
    """

    name: str
    policy: nn.Module
    eval_policy: nn.Module
    td3_loss: nn.Module
    target_updater: object
    optimizers: dict
    diffusion_actor: nn.Module | None = None
    diffusion_loss: nn.Module | None = None
    exploration: nn.Module | None = None
    noise_schedule: NoiseScaleSchedule | None = None
    cfg: dict = field(default_factory=dict)

    @property
    def device(self) -> torch.device:
        """Where the agent's parameters are: the device its envs and rollouts must share."""
        return next(self.td3_loss.parameters()).device

    def modules(self) -> dict[str, nn.Module]:
        """The trainable modules, by name (what a checkpoint stores)."""
        out = {"td3_loss": self.td3_loss}
        if self.diffusion_actor is not None:
            out["diffusion_actor"] = self.diffusion_actor
        return out


def keys_for(env) -> Keys:
    """Multi-agent keys for envs with an ``"agents"`` group, plain keys otherwise."""
    return Keys() if ("agents", "observation") in env.observation_spec.keys(True) else Keys.single_agent()


def make_transformed_env(env, history_length: int, keys: Keys | None = None):
    """Wrap ``env`` with the paper's history encoding (eq. 3) writing ``keys.state`` (default keys:
    :func:`keys_for` the env, multi-agent or single-agent).

    A float64 simulation (``env.dtype=float64``) is cast at its boundary: the agents' networks are
    float32, so observation and reward reach them as float32 and their actions go back as float64."""
    keys = keys or keys_for(env)
    if history_length < 1:
        raise ValueError(f"agent.history_length must be >= 1, got {history_length}")
    history = HistoryEncoding(history_length, observation_key=keys.observation, action_key=keys.action,
                              out_key=keys.state)
    if env.full_observation_spec[keys.observation].dtype != torch.float64:
        return TransformedEnv(env, history)
    cast = DoubleToFloat(in_keys=[keys.observation, keys.reward], in_keys_inv=[keys.action])
    return TransformedEnv(env, Compose(cast, history))


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (CPU and CUDA): one kernel over all parameters instead of a
    loop of small per-tensor ops, ~5x faster on the 1.2 M-parameter U-Net on CPU (11.4 -> 2.3 ms a
    step, a one-off measurement recorded in BENCHMARKS.md); the same update as the default one."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def _check_unit_box(spec, key) -> None:
    """The agents act in [-1, 1] (tanh actor, diffusion clip, Q-improved targets), so an env whose
    action spec has other bounds is refused rather than clipped inconsistently."""
    low, high = getattr(spec, "low", None), getattr(spec, "high", None)
    if low is None or high is None or not (bool((low == -1).all()) and bool((high == 1).all())):
        bounds = "unbounded" if low is None else f"[{low.min().item()}, {high.max().item()}]"
        raise ValueError(f"the env's action spec at {key!r} must be bounded to [-1, 1] (the agents' tanh actor, "
                         f"diffusion clip and targets act there), got {type(spec).__name__} {bounds}; rescale the "
                         "env's actions (e.g. torchrl.envs.ActionScaling / a Bounded(-1, 1) spec)")


def make_agent(cfg: Mapping[str, Any], env, keys: Keys | None = None, seed: int = 0) -> Agent:
    """Build the agent ``cfg["name"]`` (one of :data:`AGENTS`) for a (history-encoded) env.

    The networks read ``keys.state``; actions are ``keys.action`` in [-1, 1] (default keys:
    :func:`keys_for` the env). ``seed`` is the run's
    seed: the diffusion actor's, the selector's and the diffusion loss's generators each take a seed
    derived from it by purpose (:func:`oceandiv.rng.stream_seed`), so no two of them, in this run or
    in a run of another seed, share a stream."""
    a = check_agent_config(cfg)
    name = a["name"]
    keys = keys or keys_for(env)
    device = env.device
    state_dim = env.observation_spec[keys.state].shape[-1]
    action_spec = env.full_action_spec[keys.action]
    action_dim = action_spec.shape[-1]
    _check_unit_box(action_spec, keys.action)
    actor = make_td3_actor(state_dim, action_dim, hidden=tuple(a["actor_hidden"]), in_key=keys.state,
                           out_key=keys.action, device=device)
    critic = make_twin_critic(state_dim, action_dim, hidden=tuple(a["critic_hidden"]), observation_key=keys.state,
                              action_key=keys.action, out_key=keys.value, device=device)
    td3_loss, updater = make_td3_loss(
        actor, critic, action_spec=action_spec, gamma=float(a["gamma"]), policy_noise=float(a["policy_noise"]),
        noise_clip=float(a["noise_clip"]), tau=float(a["tau"]), action_key=keys.action, reward_key=keys.reward,
        done_key=keys.done, terminated_key=keys.terminated, state_action_value_key=keys.value)
    optim = {
        "critic": make_adam(td3_loss.qvalue_network_params.values(True, True), float(a["lr_critic"])),
        "actor": make_adam(td3_loss.actor_network_params.values(True, True), float(a["lr_actor"])),
    }
    twin = TwinQ.from_loss(td3_loss)
    if name == "td3":
        noise = AdditiveGaussianModule(spec=action_spec, sigma_init=float(a["exploration_sigma"]),
                                       sigma_end=float(a["exploration_sigma_end"]),
                                       annealing_num_steps=int(a["exploration_anneal_frames"]),
                                       action_key=keys.action, device=device)
        policy = TensorDictSequential(actor, noise)
        # the loop sets sigma from this closed form: the module's own step(frames) loops once per frame
        sched = NoiseScaleSchedule(float(a["exploration_sigma"]), float(a["exploration_sigma_end"]),
                                   int(a["exploration_anneal_frames"]))
        return Agent(name, policy, actor, td3_loss, updater, optim, exploration=noise, noise_schedule=sched, cfg=a)

    d = a["diffusion"]
    if int(d["horizon"]) != 1:
        raise ValueError(f"agent.diffusion.horizon must be 1, got {d['horizon']!r}: the agent's replay buffer and "
                         "losses take one action per step, not chunks (DiffusionActor and DiffusionLoss take "
                         "H > 1 chunks in a recipe that stores them)")
    denoiser = ConditionalUnet1D(action_dim, int(d["horizon"]), state_dim, channels=tuple(d["channels"]),
                                 embed_dim=int(d["embed_dim"]), time_hidden=time_hidden_of(d)).to(device)
    schedule = DDPMSchedule(int(d["train_steps"]), float(d["beta_start"]), float(d["beta_end"])).to(device)
    # a config without the key predates the preconditioner (f06370e): its U-Net was trained without it
    precondition = d.get("precondition", "none")
    if precondition == "gaussian_prior":
        denoiser = GaussianPriorDenoiser(denoiser, schedule, float(d.get("prior_std", 0.5))).to(device)
    dactor = DiffusionActor(denoiser, schedule, n_candidates=int(d["n_candidates"]), n_steps=int(d["n_steps"]),
                            method=str(d["method"]), eta=float(d.get("ddim_eta", 0.0)),
                            noise_scale=float(d["noise_scale_start"]),
                            observation_key=keys.state, candidates_key=keys.candidates,
                            candidate_actions_key=keys.candidate_actions, seed=stream_seed(seed, "diffusion_actor"),
                            compile=bool(d.get("compile", False)))
    selector = CriticSelector(twin, candidates_key=keys.candidate_actions, action_key=keys.action,
                              index_key=keys.candidate_index, q_key=keys.candidate_q,
                              reduce=str(d["select_reduce"]), mode=str(d["select_mode"]),
                              temperature=float(d["select_temperature"]),
                              include_actor=actor if bool(d["include_actor"]) else None,
                              generator=torch.Generator(device=device).manual_seed(stream_seed(seed, "selector")))
    policy = DiffusionPolicy(dactor, selector)
    dloss = DiffusionLoss(dactor, target=str(d["target"]), critic=twin if d["target"] != "replay" else None,
                          observation_key=keys.state, action_key=keys.action, eta=float(d["q_eta"]),
                          baseline_actor=actor if d["target"] in ("q_weighted", "q_best") else None,
                          generator=torch.Generator(device=device).manual_seed(stream_seed(seed, "diffusion_loss")))
    optim["diffusion"] = make_adam(denoiser.parameters(), float(d["lr"]))
    sched = NoiseScaleSchedule(float(d["noise_scale_start"]), float(d["noise_scale_end"]),
                               int(d["noise_decay_frames"]))
    return Agent(name, policy, policy, td3_loss, updater, optim, diffusion_actor=dactor, diffusion_loss=dloss,
                 noise_schedule=sched, cfg=a)


def make_collector(env, policy, frames_per_batch: int, total_frames: int, init_random_frames: int = 0,
                   device=None, *, cfg: Mapping[str, Any] | None = None, frames_done: int = 0, on_failure=None):
    """A single-process TorchRL ``Collector`` over the batched env, or, when ``cfg`` has
    ``collector.backend=process`` or ``ray``, workers that each run a copy of ``env``
    (``frames_per_batch`` per worker; :mod:`oceandiv.training.distributed`, which also explains
    ``frames_done`` and ``on_failure``)."""
    from oceandiv.training.distributed import collector_settings, make_remote_collector

    settings = collector_settings(cfg)
    if settings.backend != "local":
        return make_remote_collector(cfg, env, policy, frames_per_batch, total_frames, init_random_frames,
                                     settings=settings, frames_done=frames_done, on_failure=on_failure, device=device)
    return Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                     init_random_frames=init_random_frames, device=device, storing_device=device,
                     auto_register_policy_transforms=False)


def make_replay_buffer(size: int, device=None) -> TensorDictReplayBuffer:
    """Uniform replay over ``LazyTensorStorage(size)`` on ``device``; sample with an explicit size
    (the RL and diffusion updates use different batch sizes, 64 and 32)."""
    if size < 1:
        raise ValueError(f"train.buffer_size must be >= 1, got {size}")
    storage = LazyTensorStorage(size) if device is None else LazyTensorStorage(size, device=device)
    return TensorDictReplayBuffer(storage=storage, sampler=RandomSampler())


#: The package each optional logger backend needs (the pins leave them out).
LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def make_logger(cfg: Mapping[str, Any], run_dir: str, name: str):
    """A TorchRL logger: ``csv`` (default), ``tensorboard`` or ``wandb``.

    ``csv`` and ``tensorboard`` take no other keys. The ``wandb`` group's other keys (``offline``,
    ``project``, or any other ``wandb.init`` argument) go to ``WandbLogger`` (TorchRL's
    ``get_logger`` forwards them only as ``wandb_kwargs``; passed loose, it drops them).
    """
    c = to_dict(cfg)
    backend = c.pop("backend", "csv")
    if backend not in ("csv", "tensorboard", "wandb"):
        raise ValueError(f"logger.backend must be one of ['csv', 'tensorboard', 'wandb'], got {backend!r}")
    if c and backend != "wandb":
        raise ValueError(f"unknown logger key(s) {sorted(c)} for logger.backend={backend}; it takes only 'backend'")
    kwargs = {"wandb_kwargs": c} if backend == "wandb" else {}
    try:
        return get_logger(backend, logger_name=run_dir, experiment_name=name, **kwargs)
    except ImportError as e:
        if backend not in LOGGER_PACKAGES:
            raise
        raise ImportError(f"logger={backend} needs the {LOGGER_PACKAGES[backend]} package, which the pins leave out: "
                          f".venv/bin/pip install {LOGGER_PACKAGES[backend]} ({e})") from e
