"""Critic-based selection among diffusion candidates (the paper's §II-B, eq. 7).

``a_t = argmax_k Q(s_t, a_k)`` over the K candidates the diffusion actor proposes, with Q the TD3
critic ensemble reduced over its twins (min by default, as in the clipped double-Q target of
Fujimoto et al. 2018). Two extensions: softmax sampling ``P(k) ~ exp(Q_k / T)`` (the action selection
of Diffusion-QL, Wang, Hunt & Zhou 2023, ICLR, §4) and the TD3 actor's own action as an extra
candidate.

TD3Loss keeps the trained critics as one *stacked* parameter TensorDict ``[n_q, ...]``
(``loss.qvalue_network_params``) applied to a stateless copy of the critic with ``torch.vmap``; the
critic module that was passed to the loss is never updated. :class:`TwinQ` evaluates those stacked
parameters the same way (``params.to_module(module)`` inside ``torch.vmap``, TensorDict's public
functional API), holding the loss's parameter TensorDict by reference so it always sees the
current weights. For a critic that is a plain ``torchrl.modules.MLP`` (Linear layers and
parameter-free activations, what :func:`~oceandiv.modules.networks.make_twin_critic` builds) it
evaluates the stack with one ``baddbmm`` per layer instead: the same numbers, without the vmap and
functional-call overhead (1.65 -> 0.59 ms for the twins at 64 rows on CPU, BENCHMARKS.md), which matters because
Q-guided diffusion targets and every candidate selection call it.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.nn import InteractionType
from tensordict.nn.probabilistic import interaction_type
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from oceandiv.checks import is_real

__all__ = ["TwinQ", "CriticSelector", "DiffusionPolicy", "reduce_twins", "REDUCE_MODES", "SELECT_MODES"]

REDUCE_MODES = ("min", "mean", "first")
SELECT_MODES = ("argmax", "softmax")
_DETERMINISTIC = (InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN,
                  InteractionType.MEDIAN)


def reduce_twins(q: torch.Tensor, reduce: str) -> torch.Tensor:
    """Reduce ``[n_q, ...]`` critic values over the ensemble dimension: ``min``, ``mean`` or ``first``."""
    if reduce == "min":
        return q.amin(0)
    if reduce == "mean":
        return q.mean(0)
    if reduce == "first":
        return q[0]
    raise ValueError(f"reduce must be one of {REDUCE_MODES}, got {reduce!r}")


class TwinQ(nn.Module):
    """The Q-values of every critic of an ensemble, ``[n_q, *lead]``, from one batched call.

    Args:
        qvalue_network: a critic TensorDictModule (in keys: observation-like keys and ``action_key``;
            out key ``value_key`` ``[*lead, 1]``).
        params: stacked parameters ``[n_q, ...]`` for ``qvalue_network`` (``torch.vmap`` over them),
            held by reference (a loss module's ``TensorDictParams`` stay live through optimiser steps,
            ``.to()`` and ``load_state_dict``), or ``None`` to call ``qvalue_network`` with its own
            parameters (``n_q = 1``).
        action_key: the critic's action input key.
        value_key: the critic's output key.

    ``forward(inputs, action)`` reads the critic's non-action inputs from ``inputs`` (a TensorDict or
    a mapping of tensors ``[*lead, d]``) and returns ``[n_q, *lead]``. This module evaluates critics
    for selection and Q-guided diffusion targets and never trains them: stacked parameters are
    detached (gradients still flow to ``action``), and it owns no parameters, so it adds none to a
    policy or to a loss that holds it. A plain MLP critic with stacked parameters is evaluated by
    stacked matmuls (module docstring); ``stacked_matmul=False`` forces the vmap path.
    """

    def __init__(self, qvalue_network: TensorDictModule, params=None, *, action_key: NestedKey,
                 value_key: NestedKey, stacked_matmul: bool = True):
        super().__init__()
        if action_key not in qvalue_network.in_keys:
            raise ValueError(f"action_key {action_key!r} is not an input of the critic {qvalue_network.in_keys}")
        if value_key not in qvalue_network.out_keys:
            raise ValueError(f"value_key {value_key!r} is not an output of the critic {qvalue_network.out_keys}")
        # Kept out of the module tree: the weights belong to (and are trained by) the loss module.
        self.__dict__["qvalue_network"] = qvalue_network
        self.__dict__["_params"] = params
        self.action_key = action_key
        self.value_key = value_key
        self.input_keys = [k for k in qvalue_network.in_keys if k != action_key]
        self._layers = _mlp_layers(qvalue_network) if stacked_matmul and params is not None else None

    @classmethod
    def from_loss(cls, loss_module, *, target: bool = False) -> "TwinQ":
        """View on a ``TD3Loss`` (or any TorchRL loss with ``qvalue_network_params``) critics.

        ``target=True`` uses the Polyak-averaged target critics instead.
        """
        params = loss_module.target_qvalue_network_params if target else loss_module.qvalue_network_params
        return cls(loss_module.qvalue_network, params,
                   action_key=loss_module.tensor_keys.action,
                   value_key=loss_module.tensor_keys.state_action_value)

    @classmethod
    def from_modules(cls, *modules: TensorDictModule, action_key: NestedKey, value_key: NestedKey) -> "TwinQ":
        """An ensemble from independently built critics (same architecture); their parameters are copied."""
        if not modules:
            raise ValueError("from_modules needs at least one critic module")
        params = TensorDict.from_modules(*modules, as_module=True)
        return cls(modules[0], params, action_key=action_key, value_key=value_key)

    @property
    def params(self) -> TensorDictBase | None:
        """The stacked critic parameters (``None`` for a single plain critic)."""
        return self._params

    def _call(self, td: TensorDictBase, params: TensorDictBase) -> torch.Tensor:
        with params.to_module(self.qvalue_network):
            return self.qvalue_network(td).get(self.value_key)

    def forward(self, inputs, action: torch.Tensor) -> torch.Tensor:
        source = {k: inputs.get(k) for k in self.input_keys}
        source[self.action_key] = action
        td = TensorDict(source, batch_size=[])
        params = self.params
        if params is None:
            return self.qvalue_network(td).get(self.value_key).squeeze(-1).unsqueeze(0)
        if torch.is_grad_enabled():
            params = params.detach()
        if self._layers is not None:
            return self._stacked(td, params)
        # vmap wrapper built per call (a few microseconds) so the module stays picklable.
        return torch.vmap(self._call, in_dims=(0, 0))(td.expand(params.batch_size[0]), params).squeeze(-1)

    def _stacked(self, td: TensorDictBase, params: TensorDictBase) -> torch.Tensor:
        """``[n_q, *lead]`` from the MLP's layers applied to all ensemble members at once."""
        x = torch.cat([td.get(k) for k in self.qvalue_network.in_keys], dim=-1)  # MLP concatenates its inputs
        lead = x.shape[:-1]
        n_q = params.batch_size[0]
        h = x.reshape(1, -1, x.shape[-1]).expand(n_q, -1, -1)
        for name, layer in self._layers:
            if name is None:
                h = layer(h)
                continue
            weight = params.get(("module", name, "weight"))  # [n_q, out, in]
            bias = params.get(("module", name, "bias"), None)
            h = (torch.bmm(h, weight.transpose(1, 2)) if bias is None
                 else torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2)))
        return h.reshape(n_q, *lead)


_ACTIVATIONS = (nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.Mish, nn.SiLU, nn.GELU, nn.Sigmoid, nn.Softplus,
                nn.Identity)


def _mlp_layers(qvalue_network: TensorDictModule) -> list | None:
    """``[(index or None, layer)]`` of a plain ``MLP`` critic with one output (Linear layers by
    their Sequential index, parameter-free activations with ``None``), or ``None`` if it is not one."""
    net = getattr(qvalue_network, "module", None)
    if type(net) is not MLP or net.out_features != 1:
        return None
    layers = []
    for name, layer in net.named_children():
        if type(layer) is nn.Linear:
            layers.append((name, layer))
        elif type(layer) in _ACTIVATIONS:
            layers.append((None, layer))
        else:
            return None
    return layers


class CriticSelector(TensorDictModuleBase):
    """Pick one of K candidate actions per AUV by their critic value (paper eq. 7).

    Args:
        critic: a :class:`TwinQ` (e.g. ``TwinQ.from_loss(td3_loss)``) or a plain critic
            TensorDictModule (treated as a one-member ensemble; then give ``action_key`` of the critic
            via ``critic_action_key`` if it differs from ``action_key``).
        candidates_key: candidates ``[*batch, (n_auv,) K, A]``.
        action_key: where the chosen action ``[*batch, (n_auv,) A]`` is written.
        index_key: chosen candidate index (long ``[*batch, (n_auv,)]``; ``K`` means the actor's action
            when ``include_actor`` is set).
        q_key: all candidates' reduced Q ``[*batch, (n_auv,) K(+1)]``.
        reduce: ensemble reduction, ``"min"`` (clipped double-Q), ``"mean"`` or ``"first"``.
        mode: ``"argmax"`` or ``"softmax"`` (sample ``k ~ softmax(Q / temperature)`` by the Gumbel-max
            trick; under a deterministic exploration type, e.g. ``set_exploration_type("deterministic")``
            for evaluation, it falls back to argmax).
        temperature: softmax temperature (> 0), in units of Q.
        include_actor: optional deterministic actor TensorDictModule whose action (its first out key)
            is appended as candidate ``K``.
        generator: torch.Generator (on the data's device) for softmax sampling.
        critic_value_key, critic_action_key: keys of a plain critic module (ignored for TwinQ).
        joint: one candidate index per env for all AUVs, ranked by the mean of the AUVs' Qs (the
            softmax mode samples it from ``softmax(mean Q / temperature)``). A
            centralised critic (MADDPG) scores candidate ``k`` of every AUV jointly with the other
            AUVs' candidate ``k``: without ``joint`` each AUV would take its own argmax and the fleet
            execute a joint action the critic never scored. Needs an agent dim (``[*batch, n_auv, K, A]``).

    The critic sees every candidate in one call: candidates are laid out ``[K, *batch, (n_auv,) A]``
    with the observation entries expanded (views) to match, so networks that expect the agent dim at
    ``-2`` (``MultiAgentMLP``) work unchanged. With a centralised critic, candidate ``k`` of every AUV
    is scored jointly with the other AUVs' candidate ``k``: pass ``joint=True``. Runs under ``torch.no_grad``. The selector
    owns no parameters: critic and actor are referenced, their weights stay with their losses.
    """

    def __init__(
        self,
        critic: TwinQ | TensorDictModule,
        *,
        candidates_key: NestedKey = ("agents", "candidate_actions"),
        action_key: NestedKey = ("agents", "action"),
        index_key: NestedKey = ("agents", "candidate_index"),
        q_key: NestedKey = ("agents", "candidate_q"),
        reduce: str = "min",
        mode: str = "argmax",
        temperature: float = 1.0,
        include_actor: TensorDictModule | None = None,
        generator: torch.Generator | None = None,
        critic_value_key: NestedKey | None = None,
        critic_action_key: NestedKey | None = None,
        joint: bool = False,
    ):
        super().__init__()
        if not isinstance(joint, bool):
            raise ValueError(f"joint must be true or false, got {joint!r}")
        if reduce not in REDUCE_MODES:
            raise ValueError(f"reduce must be one of {REDUCE_MODES}, got {reduce!r}")
        if mode not in SELECT_MODES:
            raise ValueError(f"mode must be one of {SELECT_MODES}, got {mode!r}")
        if not (is_real(temperature) and temperature > 0.0):
            raise ValueError(f"temperature must be a finite number > 0, got {temperature!r}")
        if not isinstance(critic, TwinQ):
            if not isinstance(critic, TensorDictModuleBase):
                raise ValueError(f"critic must be a TwinQ or a TensorDictModule, got {type(critic).__name__}")
            critic = TwinQ(critic, None, action_key=critic_action_key or action_key,
                           value_key=critic_value_key or critic.out_keys[0])
        self.critic = critic
        # Not a submodule: the TD3 actor is trained by its loss; the selector only queries it.
        self.__dict__["actor"] = include_actor
        self.candidates_key = candidates_key
        self.action_key = action_key
        self.index_key = index_key
        self.q_key = q_key
        self.reduce = reduce
        self.mode = mode
        self.temperature = float(temperature)
        self.generator = generator
        self.joint = joint
        actor_in = list(include_actor.in_keys) if include_actor is not None else []
        self.in_keys = list(dict.fromkeys([candidates_key, *critic.input_keys, *actor_in]))
        self.out_keys = [action_key, index_key, q_key]

    def candidate_values(self, tensordict: TensorDictBase, candidates: torch.Tensor) -> torch.Tensor:
        """Reduced Q of every candidate: ``[*batch, (n_auv,) K]`` for candidates ``[*batch, (n_auv,) K, A]``."""
        k = candidates.shape[-2]
        inputs = {}
        for key in self.critic.input_keys:
            v = tensordict.get(key)
            inputs[key] = v.expand(k, *v.shape)
        q = self.critic(inputs, candidates.movedim(-2, 0))
        return reduce_twins(q, self.reduce).movedim(0, -1)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        candidates = tensordict.get(self.candidates_key)
        if candidates.ndim < 2 or candidates.shape[-2] < 1:
            raise ValueError(f"{self.candidates_key!r} must be [*batch, K, A] with K >= 1, got shape "
                             f"{tuple(candidates.shape)}")
        for key in self.critic.input_keys:
            lead = tensordict.get(key).shape[:-1]
            if lead != candidates.shape[:-2]:
                raise ValueError(f"{self.candidates_key!r} {tuple(candidates.shape)} must be [*lead, K, A] with the "
                                 f"leading shape {tuple(lead)} of the critic's input {key!r}")
        if self.joint and candidates.ndim < 3:
            raise ValueError(f"joint selection needs an agent dim: {self.candidates_key!r} must be "
                             f"[*batch, n_auv, K, A], got shape {tuple(candidates.shape)}")
        if self.actor is not None:
            own = self.actor(tensordict.select(*self.actor.in_keys)).get(self.actor.out_keys[0])
            candidates = torch.cat([candidates, own.unsqueeze(-2).to(candidates.dtype)], -2)
        q = self.candidate_values(tensordict, candidates)
        # one k for the fleet under joint: the joint action the centralised critic scored, ranked by
        # the fleet's mean Q (and sampled from softmax(mean Q / T): one Gumbel draw per env and candidate)
        score = q.mean(-2, keepdim=True) if self.joint else q
        if self.mode == "softmax" and interaction_type() not in _DETERMINISTIC:
            u = torch.rand(score.shape, generator=self.generator, dtype=q.dtype, device=q.device)
            score = score / self.temperature - torch.log(-torch.log(u))
        index = score.argmax(-1).expand(q.shape[:-1])
        gather = index[..., None, None].expand(*index.shape, 1, candidates.shape[-1])
        action = candidates.gather(-2, gather).squeeze(-2)
        tensordict.set(self.action_key, action)
        tensordict.set(self.index_key, index)
        tensordict.set(self.q_key, q)
        return tensordict


class DiffusionPolicy(TensorDictSequential):
    """The paper's hybrid policy pi_phi: diffusion proposals, then critic selection (Algorithm 1).

    ``DiffusionPolicy(diffusion_actor, selector, *extra)``; ``extra`` modules (e.g. exploration
    noise) run after the selector. The selector's critic weights are not part of this module's
    parameters (they live in the TD3 loss), so an optimiser built on it only sees the actor.
    """

    def __init__(self, actor: TensorDictModuleBase, selector: CriticSelector, *extra: TensorDictModuleBase):
        super().__init__(actor, selector, *extra)

    @property
    def actor(self) -> TensorDictModuleBase:
        return self.module[0]

    @property
    def selector(self) -> CriticSelector:
        return self.module[1]
