"""The ``agent`` config group (``conf/agent/{td3,diffusion_td3}.yaml``): its schema and value checks.

:func:`check_agent_config` runs before an agent is built (:func:`oceandiv.training.builders.make_agent`),
so a misspelt key (``agent.diffusion.n_candiates``), a wrong type or an out-of-range value fails with
a ``ValueError`` naming ``agent.<key>`` instead of being ignored or failing deep inside a module.
Defaults are Table I's (the paper) where it gives them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, List, Optional

import torch

from oceandiv.checks import is_int, is_real
from oceandiv.config import check_against, to_dict
from oceandiv.modules.schedule import ABAR_FLOOR, SAMPLING_METHODS
from oceandiv.modules.selection import REDUCE_MODES, SELECT_MODES
from oceandiv.objectives.diffusion import DIFFUSION_TARGETS

__all__ = ["AGENTS", "WARMUPS", "PRECONDITIONS", "AgentSettings", "DiffusionSettings", "check_agent_config"]

AGENTS = ("diffusion_td3", "td3")
#: ``agent.warmup``: replay seeding with uniform random actions (``td3``) or the agent's own policy
#: (``diffusion_td3``: diffusion-generated transitions, Algorithm 1 line 1).
WARMUPS = ("random", "policy")
#: ``agent.diffusion.precondition``: ``gaussian_prior`` (default, :mod:`oceandiv.modules.precondition`)
#: or ``none`` (the paper's plain epsilon network, whose untrained proposals sit on the box corners).
PRECONDITIONS = ("gaussian_prior", "none")


def _positive_int(group: str, key: str, v: Any) -> None:
    if not (is_int(v) and v >= 1):
        raise ValueError(f"{group}.{key} must be an integer >= 1, got {v!r}")


def _finite(group: str, key: str, v: Any, low: float, *, strict: bool) -> None:
    ok = is_real(v) and (v > low if strict else v >= low)
    if not ok:
        raise ValueError(f"{group}.{key} must be a finite number {'>' if strict else '>='} {low}, got {v!r}")


def _widths(group: str, key: str, v: Any) -> None:
    if not (len(v) >= 1 and all(is_int(w) and w >= 1 for w in v)):
        raise ValueError(f"{group}.{key} must be a non-empty list of integers >= 1, got {list(v)!r}")


@dataclass(frozen=True)
class DiffusionSettings:
    """``agent.diffusion``: the proposal actor, its denoising loss and the critic's selection
    (field meanings in ``conf/agent/diffusion_td3.yaml``)."""

    n_candidates: int = 5
    horizon: int = 1
    n_steps: int = 50
    method: str = "ddpm"
    train_steps: int = 1000
    beta_start: float = 1.0e-4
    beta_end: float = 0.02
    channels: List[int] = field(default_factory=lambda: [64, 128])
    embed_dim: int = 256
    time_hidden: Optional[int] = None  # configs written before the key existed: 4 x embed_dim
    precondition: Optional[str] = None  # configs written before the key existed: none (the builder's reading)
    prior_std: float = 0.5
    ddim_eta: float = 0.0  # configs written before the key existed: 0 (what the builder passed)
    lr: float = 1.0e-4
    batch_size: int = 32
    target: str = "q_best"
    q_eta: float = 0.05
    noise_scale_start: float = 1.0
    noise_scale_end: float = 0.2
    noise_decay_frames: int = 200_000
    select_reduce: str = "min"
    select_mode: str = "argmax"
    select_temperature: float = 1.0
    include_actor: bool = False
    compile: bool = False

    def __post_init__(self):
        g = "agent.diffusion"
        for key in ("n_candidates", "horizon", "n_steps", "train_steps", "embed_dim", "batch_size",
                    "noise_decay_frames"):
            _positive_int(g, key, getattr(self, key))
        if self.time_hidden is not None:
            _positive_int(g, "time_hidden", self.time_hidden)
        for key, allowed in (("method", SAMPLING_METHODS), ("precondition", PRECONDITIONS), ("target", DIFFUSION_TARGETS),
                             ("select_reduce", REDUCE_MODES), ("select_mode", SELECT_MODES)):
            if getattr(self, key) not in allowed and not (key == "precondition" and self.precondition is None):
                raise ValueError(f"{g}.{key} must be one of {list(allowed)}, got {getattr(self, key)!r}")
        if self.n_steps > self.train_steps:
            raise ValueError(f"{g}.n_steps ({self.n_steps}) must be <= {g}.train_steps ({self.train_steps})")
        if not 0.0 < self.beta_start <= self.beta_end < 1.0:  # equal: constant betas, as DDPMSchedule takes
            raise ValueError(f"{g}.beta_start and beta_end must satisfy 0 < beta_start <= beta_end < 1, got "
                             f"{self.beta_start!r}, {self.beta_end!r}")
        abar_t = float(torch.linspace(self.beta_start, self.beta_end, self.train_steps, dtype=torch.float64)
                       .neg().log1p().sum().exp())
        if not abar_t >= ABAR_FLOOR:
            raise ValueError(f"{g}.train_steps={self.train_steps}, beta_start={self.beta_start!r} and beta_end="
                             f"{self.beta_end!r} give abar_T = {abar_t:.3g}, below {ABAR_FLOOR:g}: the first "
                             "denoising step divides by sqrt(abar_T), which leaves nothing of a float32 prediction; "
                             "use fewer train_steps or smaller betas")
        if self.embed_dim % 2 or self.embed_dim < 4:
            raise ValueError(f"{g}.embed_dim must be an even integer >= 4 (sinusoidal embedding), got {self.embed_dim!r}")
        _widths(g, "channels", self.channels)
        if len(self.channels) != 2:
            raise ValueError(f"{g}.channels must be two widths (the U-Net's two levels), got {list(self.channels)!r}")
        for key in ("lr", "prior_std", "q_eta", "select_temperature"):
            _finite(g, key, getattr(self, key), 0.0, strict=True)
        for key in ("noise_scale_start", "noise_scale_end"):
            _finite(g, key, getattr(self, key), 0.0, strict=False)
        _finite(g, "ddim_eta", self.ddim_eta, 0.0, strict=False)
        if self.ddim_eta > 1.0:  # above 1, sigma^2 can exceed 1 - abar_s: the step loses the forward marginals
            raise ValueError(f"{g}.ddim_eta must be in [0, 1], got {self.ddim_eta!r}")


@dataclass(frozen=True)
class AgentSettings:
    """``agent``: the TD3 part shared by both agents (Table I: batch 64, lr 1e-3, gamma 0.97, hidden
    128) and, for ``diffusion_td3``, ``diffusion``."""

    name: str = "diffusion_td3"
    history_length: int = 10
    gamma: float = 0.97
    lr_actor: float = 1.0e-3
    lr_critic: float = 1.0e-3
    batch_size: int = 64
    policy_delay: int = 2
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    actor_hidden: List[int] = field(default_factory=lambda: [128, 128, 128])
    critic_hidden: List[int] = field(default_factory=lambda: [128, 128])
    exploration_sigma: float = 0.3
    exploration_sigma_end: float = 0.05
    exploration_anneal_frames: int = 200_000
    warmup: Optional[str] = None  # absent: no random warm-up (the agent's own policy seeds the buffer)
    diffusion: Optional[DiffusionSettings] = None

    def __post_init__(self):
        if self.name not in AGENTS:
            raise ValueError(f"agent.name must be one of {list(AGENTS)}, got {self.name!r}")
        if self.warmup is not None and self.warmup not in WARMUPS:
            raise ValueError(f"agent.warmup must be one of {list(WARMUPS)}, got {self.warmup!r}")
        for key in ("history_length", "batch_size", "policy_delay", "exploration_anneal_frames"):
            _positive_int("agent", key, getattr(self, key))
        for key in ("lr_actor", "lr_critic"):
            _finite("agent", key, getattr(self, key), 0.0, strict=True)
        for key in ("policy_noise", "noise_clip", "exploration_sigma", "exploration_sigma_end"):
            _finite("agent", key, getattr(self, key), 0.0, strict=False)
        if self.exploration_sigma_end > self.exploration_sigma:  # TorchRL's noise module only anneals down
            raise ValueError(f"agent.exploration_sigma_end ({self.exploration_sigma_end!r}) must be <= "
                             f"agent.exploration_sigma ({self.exploration_sigma!r}): the exploration noise "
                             "anneals from exploration_sigma down to exploration_sigma_end")
        if not (is_real(self.gamma) and 0.0 <= self.gamma <= 1.0):
            raise ValueError(f"agent.gamma must be in [0, 1], got {self.gamma!r}")
        if not (is_real(self.tau) and 0.0 < self.tau <= 1.0):
            raise ValueError(f"agent.tau must be in (0, 1], got {self.tau!r}")
        _widths("agent", "actor_hidden", self.actor_hidden)
        _widths("agent", "critic_hidden", self.critic_hidden)
        # td3 ignores a diffusion block (checked all the same): a sweep over both agents shares its overrides
        if self.name == "diffusion_td3" and self.diffusion is None:
            raise ValueError("agent.diffusion is required with agent.name='diffusion_td3'")


#: the keys an ``agent`` config may lack, each with the meaning the code gives its absence (configs
#: saved before the key existed); every other field of the settings is required
OPTIONAL_AGENT_KEYS = ("warmup", "diffusion")
OPTIONAL_DIFFUSION_KEYS = ("time_hidden", "precondition", "prior_std", "ddim_eta", "compile")


def _require(schema: type, cfg: Mapping[str, Any], optional: tuple, group: str) -> None:
    missing = [f.name for f in fields(schema) if f.name not in cfg and f.name not in optional]
    if missing:
        raise ValueError(f"{group} lacks {missing}: required keys (their defaults are in conf/agent/; a `~key` "
                         "override removes a key, it does not restore its default)")


def check_agent_config(cfg: Mapping[str, Any]) -> dict:
    """Validate an ``agent`` config (schema: required and unknown keys, types; then values) and return it
    as a plain dict, unchanged: the keys of :data:`OPTIONAL_AGENT_KEYS` / :data:`OPTIONAL_DIFFUSION_KEYS`
    it lacks keep the meaning the code gives their absence (configs saved before a key existed),
    rather than being filled in here; any other missing key is refused by name."""
    a = to_dict(cfg)
    _require(AgentSettings, a, OPTIONAL_AGENT_KEYS, "agent")
    d = a.get("diffusion")
    if d is not None and a.get("name") == "diffusion_td3":  # td3 ignores the block (a sweep's shared overrides)
        _require(DiffusionSettings, d, OPTIONAL_DIFFUSION_KEYS, "agent.diffusion")
    diffusion = None if d is None else DiffusionSettings(**check_against(DiffusionSettings, d, "agent.diffusion"))
    top = check_against(AgentSettings, {k: v for k, v in a.items() if k != "diffusion"}, "agent")
    AgentSettings(**{**top, "diffusion": diffusion})
    return a
