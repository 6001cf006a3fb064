"""Denoising loss of the diffusion actor and its Q-guided variants.

``target="replay"`` (the paper, Algorithm 1, eq. 10; Ho, Jain & Abbeel 2020, "Denoising Diffusion
Probabilistic Models", eq. 14, the simplified epsilon objective)::

    L = E_{t ~ U{0..T-1}, eps ~ N(0, I)} || eps - eps_theta(sqrt(abar_t) a + sqrt(1 - abar_t) eps, t, s) ||^2

on replay actions ``a``. Two better-than-paper options:

* ``"q_improved"`` (DIPO: Yang et al. 2023, "Policy Representation via Diffusion Probability Model
  for Reinforcement Learning", §4.3 action gradient): the target is ``a' = clip(a + eta grad_a Q(s, a))``
  (``steps`` ascent steps), with the critic frozen (gradients reach the action only). The improved
  action is written into the input tensordict at ``improved_action_key``, from where a caller could
  store it in the replay buffer as DIPO does; the training loop (:mod:`oceandiv.training.loop`) does
  not, so there each replayed action is improved afresh from its behaviour action every time it is
  sampled, not cumulatively over training as in DIPO.
* ``"q_weighted"`` (QVPO: Ding et al. 2024, "Diffusion-based Reinforcement Learning via Q-weighted
  Variational Policy Optimization", §4.1): per-sample weights from the advantage
  ``A = Q(s, a) - V(s)``. ``weighting="qadv"`` is QVPO's ``w = max(A, 0)``; ``"exp"`` is the
  exponential advantage weight ``w = min(exp(A / temperature), max_weight)`` (AWR, Peng et al. 2019).
  ``V(s)`` is ``Q(s, mu(s))`` of a ``baseline_actor`` (e.g. the TD3 actor) when given, else the batch
  mean of Q. Weights are normalised to mean 1 over the batch (uniform if they are all zero).
* ``"q_best"`` (ours): the target is whichever of the replay action and the TD3 actor's action
  ``mu(s)`` (``baseline_actor``) the frozen critic scores higher, ``a' = a if Q(s, a) >= Q(s, mu(s))
  else mu(s)``: the binary advantage filter of CRR (Wang et al. 2020, "Critic Regularized
  Regression", eq. 3, ``1[A(s, a) > 0]``) with the actor's action offered in place of the filtered
  sample instead of dropping it. The proposals then follow the gradient-trained actor wherever the
  critic prefers it and keep the data's modes where those score higher; with the paper's plain
  replay target the proposals only improve through the 1-of-K choice of the behaviour they imitate.
  The chosen action is written to ``improved_action_key`` as for ``"q_improved"``.

Batches are ``[B, n_auv, ...]`` (multi-agent) or ``[B, ...]``: every leading dimension of the
conditioning entry is flattened into the denoiser batch ``N``. Actions ``[*lead, A]`` are chunks of
horizon 1 (``[N, 1, A]``); ``[*lead, H, A]`` are used as chunks. The critic sees the first action of
a chunk. Random draws: ``t`` then ``eps``, from ``generator`` (global RNG if None).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from oceandiv.modules.selection import REDUCE_MODES, TwinQ, reduce_twins

__all__ = ["DiffusionLoss", "DIFFUSION_TARGETS", "WEIGHTINGS"]

DIFFUSION_TARGETS = ("replay", "q_improved", "q_weighted", "q_best")
WEIGHTINGS = ("qadv", "exp")
REDUCTIONS = ("mean", "sum", "none")


class DiffusionLoss(LossModule):
    """Epsilon-prediction loss for a diffusion actor (see the module docstring for the targets).

    Args:
        actor: the diffusion actor; needs ``actor.denoiser(x_t [N, H, A], t [N] long, state [N, D])
            -> eps [N, H, A]`` and ``actor.schedule`` with an ``alphas_cumprod`` buffer ``[T]`` and
            ``q_sample(x0, t, noise)``. Its parameters are this loss's parameters.
        target: ``"replay"``, ``"q_improved"``, ``"q_weighted"`` or ``"q_best"``.
        critic: a :class:`~oceandiv.modules.selection.TwinQ` (e.g. ``TwinQ.from_loss(td3_loss)``) or
            a critic TensorDictModule; required by the Q-guided targets, never trained here.
        observation_key: conditioning entry ``[*lead, D]`` (e.g. the history-encoded state).
        action_key: replay action ``[*lead, A]`` or chunk ``[*lead, H, A]``.
        improved_action_key: where ``"q_improved"`` / ``"q_best"`` write ``a'`` ``[*lead, A]`` in the input; default
            ``action_key`` with its last name replaced by ``"action_improved"``.
        critic_action_key: the critic's action input key (plain critic module only).
        eta: DIPO action step size (``"q_improved"``), in action units per unit of dQ/da.
        steps: number of DIPO ascent steps.
        action_low, action_high: clip bounds for ``a'``.
        reduce: critic ensemble reduction (``"min"``, ``"mean"``, ``"first"``).
        weighting: ``"qadv"`` or ``"exp"`` (``"q_weighted"``).
        temperature: ``"exp"`` weighting temperature, in units of Q.
        max_weight: cap of the ``"exp"`` weights before normalisation.
        baseline_actor: deterministic actor TensorDictModule ``mu``: ``V(s) = Q(s, mu(s))`` for
            ``"q_weighted"`` (optional), the alternative action for ``"q_best"`` (required).
        generator: torch.Generator on the data's device for ``t`` and ``eps``.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` (per-sample ``[*lead]`` loss).

    ``forward`` returns a TensorDict with ``loss_diffusion`` and detached diagnostics:
    ``diffusion_mse`` (unweighted), plus ``action_shift`` and ``q_data`` (``"q_improved"``) or
    ``weight_max`` and ``weight_ess`` (effective sample size / N, ``"q_weighted"``) or
    ``actor_fraction`` (share of targets that are ``mu(s)``, ``"q_best"``).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``set_keys`` or the constructor arguments).

        Attributes:
            observation: conditioning entry. Defaults to ``("agents", "observation")``.
            action: replay action or chunk. Defaults to ``("agents", "action")``.
            improved_action: DIPO-improved action output. Defaults to ``("agents", "action_improved")``.
        """

        observation: NestedKey = ("agents", "observation")
        action: NestedKey = ("agents", "action")
        improved_action: NestedKey = ("agents", "action_improved")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_diffusion", "diffusion_mse"]

    def __init__(
        self,
        actor: TensorDictModuleBase,
        *,
        target: str = "replay",
        critic: TwinQ | TensorDictModule | None = None,
        observation_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
        improved_action_key: NestedKey | None = None,
        critic_action_key: NestedKey | None = None,
        eta: float = 0.05,
        steps: int = 1,
        action_low: float = -1.0,
        action_high: float = 1.0,
        reduce: str = "min",
        weighting: str = "qadv",
        temperature: float = 1.0,
        max_weight: float = 100.0,
        baseline_actor: TensorDictModule | None = None,
        generator: torch.Generator | None = None,
        reduction: str = "mean",
    ):
        super().__init__()
        if target not in DIFFUSION_TARGETS:
            raise ValueError(f"target must be one of {DIFFUSION_TARGETS}, got {target!r}")
        if reduce not in REDUCE_MODES:
            raise ValueError(f"reduce must be one of {REDUCE_MODES}, got {reduce!r}")
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
        if not eta > 0.0:
            raise ValueError(f"eta must be > 0, got {eta!r}")
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
        if not action_low < action_high:
            raise ValueError(f"action_low must be < action_high, got {action_low!r}, {action_high!r}")
        if not temperature > 0.0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}")
        if not max_weight > 0.0:
            raise ValueError(f"max_weight must be > 0, got {max_weight!r}")
        for attr in ("denoiser", "schedule"):
            if not hasattr(actor, attr):
                raise ValueError(f"actor must have a .{attr} attribute (got {type(actor).__name__})")
        if target != "replay" and critic is None:
            raise ValueError(f"target={target!r} needs a critic (TwinQ or critic TensorDictModule)")
        if target == "q_best" and baseline_actor is None:
            raise ValueError("target='q_best' needs baseline_actor (the deterministic TD3 actor mu(s))")
        if critic is not None and not isinstance(critic, TwinQ):
            critic = TwinQ(critic, None, action_key=critic_action_key or action_key,
                           value_key=critic.out_keys[0])
        self.actor_network = actor
        # Not registered: the critic's weights belong to the TD3 loss, not to this optimiser.
        self.__dict__["critic"] = critic
        self.__dict__["baseline_actor"] = baseline_actor
        self.target = target
        self.eta = float(eta)
        self.steps = int(steps)
        self.action_low = float(action_low)
        self.action_high = float(action_high)
        self.reduce = reduce
        self.weighting = weighting
        self.temperature = float(temperature)
        self.max_weight = float(max_weight)
        self.generator = generator
        self.reduction = reduction
        if improved_action_key is None:
            improved_action_key = ((*action_key[:-1], "action_improved") if isinstance(action_key, tuple)
                                   else "action_improved")
        self.set_keys(observation=observation_key, action=action_key, improved_action=improved_action_key)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """No value estimator: nothing to forward."""

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = [self.tensor_keys.observation, self.tensor_keys.action]
        if self.critic is not None:
            keys += self.critic.input_keys
        if self.baseline_actor is not None:
            keys += list(self.baseline_actor.in_keys)
        return list(dict.fromkeys(keys))

    def _q(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        return reduce_twins(self.critic(tensordict, action), self.reduce)

    def _improve(self, tensordict: TensorDictBase, action: torch.Tensor, out: dict) -> torch.Tensor:
        """DIPO action gradient ascent on the frozen critic; returns ``a'`` ``[*lead, A]``."""
        a = action.detach()
        with torch.enable_grad():
            for i in range(self.steps):
                a = a.requires_grad_(True)
                q = self._q(tensordict, a)
                if i == 0:
                    out["q_data"] = q.detach().mean()
                (grad,) = torch.autograd.grad(q.sum(), a)
                a = (a.detach() + self.eta * grad).clamp(self.action_low, self.action_high)
        out["action_shift"] = (a - action).norm(dim=-1).mean().detach()
        tensordict.set(self.tensor_keys.improved_action, a)
        return a

    @torch.no_grad()
    def _best(self, tensordict: TensorDictBase, action: torch.Tensor, out: dict) -> torch.Tensor:
        """The better of the replay action and ``mu(s)`` by the frozen critic, ``[*lead, A]``."""
        own = self.baseline_actor(tensordict.select(*self.baseline_actor.in_keys))
        own = own.get(self.baseline_actor.out_keys[0]).to(action.dtype)
        better = (self._q(tensordict, own) > self._q(tensordict, action)).unsqueeze(-1)
        out["actor_fraction"] = better.to(action.dtype).mean()
        a = torch.where(better, own, action)
        tensordict.set(self.tensor_keys.improved_action, a)
        return a

    @torch.no_grad()
    def _weights(self, tensordict: TensorDictBase, action: torch.Tensor, out: dict) -> torch.Tensor:
        """Normalised (mean-1) per-sample weights ``[*lead]`` from the advantage (QVPO / AWR)."""
        q = self._q(tensordict, action)
        if self.baseline_actor is not None:
            own = self.baseline_actor(tensordict.select(*self.baseline_actor.in_keys))
            value = self._q(tensordict, own.get(self.baseline_actor.out_keys[0]).to(action.dtype))
        else:
            value = q.mean()
        adv = q - value
        if self.weighting == "qadv":
            w = adv.clamp_min(0.0)
        else:
            w = torch.exp(adv / self.temperature).clamp_max(self.max_weight)
        mean = w.mean()
        w = torch.where(mean > 0, w / mean.clamp_min(torch.finfo(w.dtype).tiny), torch.ones_like(w))
        out["weight_max"] = w.max()
        out["weight_ess"] = w.sum().square() / w.square().sum() / w.numel()
        return w

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.tensor_keys.observation)
        action = tensordict.get(self.tensor_keys.action)
        lead = obs.shape[:-1]
        if action.shape[:-1] == lead:
            chunk = action.unsqueeze(-2)
        elif action.shape[:-2] == lead:
            chunk = action
        else:
            raise ValueError(
                f"action {self.tensor_keys.action!r} must be [*lead, A] or [*lead, H, A] with lead = "
                f"{tuple(lead)} (from {self.tensor_keys.observation!r}), got {tuple(action.shape)}"
            )
        out: dict[str, torch.Tensor] = {}
        weights = None
        if self.target in ("q_improved", "q_best"):
            improve = self._improve if self.target == "q_improved" else self._best
            first = improve(tensordict, chunk[..., 0, :], out)
            chunk = torch.cat([first.unsqueeze(-2).to(chunk.dtype), chunk[..., 1:, :]], -2)
        elif self.target == "q_weighted":
            weights = self._weights(tensordict, chunk[..., 0, :], out)

        n = lead.numel()
        first = next(self.actor_network.denoiser.parameters(), None)
        dtype = first.dtype if first is not None else chunk.dtype  # as DiffusionActor.propose casts
        x0 = chunk.reshape(n, *chunk.shape[-2:]).to(dtype)
        state = obs.reshape(n, obs.shape[-1]).to(dtype)
        schedule = self.actor_network.schedule
        t = torch.randint(schedule.alphas_cumprod.shape[0], (n,), generator=self.generator, device=x0.device)
        noise = torch.randn(x0.shape, generator=self.generator, dtype=x0.dtype, device=x0.device)
        x_t = schedule.q_sample(x0, t, noise)
        eps = self.actor_network.denoiser(x_t, t, state)
        per_sample = (eps - noise).square().flatten(1).mean(-1).reshape(lead)
        out["diffusion_mse"] = per_sample.detach().mean()
        loss = per_sample if weights is None else per_sample * weights
        if self.reduction == "mean":
            loss = loss.mean()
        elif self.reduction == "sum":
            loss = loss.sum()
        return TensorDict({"loss_diffusion": loss, **out}, batch_size=[])
