"""TD3 actor, critic and loss factories (Fujimoto, van Hoof & Meger 2018, "Addressing Function
Approximation Error in Actor-Critic Methods", ICML) sized as in the paper's Table I.

Multi-agent layout follows TorchRL's IDDPG example (``sota-implementations/multiagent``): every AUV
runs the same decentralised actor and critic on its own ``[n_auv, ...]`` slice. With shared
parameters (the default) that is exactly a plain MLP applied over the agent dimension, which is what
we build: one matmul per layer for all envs x AUVs (x candidates), no parameter-TensorDict or vmap
overhead, and the same module serves single-agent envs (no agent dimension). Unshared or centralised
(MADDPG-style) networks use :class:`torchrl.modules.MultiAgentMLP`, which needs ``n_agents`` and
the agent dimension at ``-2``.

Actions are normalised to ``[-1, 1]`` (tanh output); the environment maps them to physical
set-points.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.modules import MLP, MultiAgentMLP
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

__all__ = ["make_td3_actor", "make_twin_critic", "make_td3_loss", "expand_done_to_group"]


def _check_dims(**dims: int) -> None:
    for name, value in dims.items():
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def _check_hidden(hidden: Sequence[int], name: str) -> tuple[int, ...]:
    hidden = tuple(hidden)
    if any(int(h) != h or h < 1 for h in hidden):
        raise ValueError(f"{name} must be a sequence of integers >= 1, got {hidden!r}")
    return hidden


def _mlp(
    in_dim: int,
    out_dim: int,
    hidden: tuple[int, ...],
    activation: type[nn.Module],
    n_agents: int | None,
    share_params: bool,
    centralised: bool,
    device,
) -> nn.Module:
    if share_params and not centralised:
        return MLP(in_features=in_dim, out_features=out_dim, num_cells=list(hidden),
                   activation_class=activation, device=device)
    if n_agents is None:
        raise ValueError(
            "n_agents must be given when share_params=False or centralised=True "
            f"(got share_params={share_params}, centralised={centralised})"
        )
    _check_dims(n_agents=n_agents)
    return MultiAgentMLP(n_agent_inputs=in_dim, n_agent_outputs=out_dim, n_agents=n_agents,
                         centralized=centralised, share_params=share_params, num_cells=list(hidden),
                         activation_class=activation, device=device)


def make_td3_actor(
    obs_dim: int,
    action_dim: int,
    *,
    hidden: Sequence[int] = (128, 128, 128),
    activation: type[nn.Module] = nn.Tanh,
    in_key: NestedKey = ("agents", "observation"),
    out_key: NestedKey = ("agents", "action"),
    n_agents: int | None = None,
    share_params: bool = True,
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """Deterministic TD3 actor ``mu(o) = tanh(MLP(o))`` in ``[-1, 1]^action_dim`` (paper Table I: 3 x 128, tanh).

    Reads ``in_key`` ``[*batch, (n_agents,) obs_dim]`` and writes ``out_key`` ``[*batch, (n_agents,)
    action_dim]``. ``share_params=False`` gives every AUV its own weights (needs ``n_agents``).
    """
    _check_dims(obs_dim=obs_dim, action_dim=action_dim)
    hidden = _check_hidden(hidden, "hidden")
    net = _mlp(obs_dim, action_dim, hidden, activation, n_agents, share_params, False, device)
    return TensorDictModule(nn.Sequential(net, nn.Tanh()), in_keys=[in_key], out_keys=[out_key])


def make_twin_critic(
    obs_dim: int,
    action_dim: int,
    *,
    hidden: Sequence[int] = (128, 128),
    activation: type[nn.Module] = nn.ReLU,
    observation_key: NestedKey = ("agents", "observation"),
    action_key: NestedKey = ("agents", "action"),
    out_key: NestedKey = ("agents", "state_action_value"),
    n_agents: int | None = None,
    share_params: bool = True,
    centralised: bool = False,
    device: torch.device | str | None = None,
) -> TensorDictModule:
    """One TD3 critic ``Q(o, a) = MLP([o, a])`` (paper Table I: 2 x 128, ReLU), shape ``[..., 1]``.

    Pass it to :func:`make_td3_loss`: ``TD3Loss(num_qvalue_nets=2)`` stacks two independently
    re-initialised copies of its parameters (the twins) and evaluates them with ``torch.vmap``.
    The module itself is *not* trained afterwards (TD3Loss holds the twins' parameters); use
    :class:`oceandiv.modules.selection.TwinQ` to evaluate the trained twins.

    ``centralised=True`` (MADDPG, Lowe et al. 2017) lets each AUV's Q see all AUVs' observations and
    actions; it needs ``n_agents``.
    """
    _check_dims(obs_dim=obs_dim, action_dim=action_dim)
    hidden = _check_hidden(hidden, "hidden")
    net = _mlp(obs_dim + action_dim, 1, hidden, activation, n_agents, share_params, centralised, device)
    return TensorDictModule(net, in_keys=[observation_key, action_key], out_keys=[out_key])


def _action_bounds(action_spec: TensorSpec | None, action_key: NestedKey,
                   device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-component ``(low, high)`` of shape ``[A]`` from a (possibly Composite, batched) spec;
    without a spec, [-1, 1] on ``device`` (TD3Loss clamps the actor's actions to them)."""
    if action_spec is None:
        return torch.tensor(-1.0, device=device), torch.tensor(1.0, device=device)
    if isinstance(action_spec, Composite):
        action_spec = action_spec[action_key]
    if not isinstance(action_spec, Bounded):
        raise ValueError(f"action_spec must be Bounded (or a Composite holding one at {action_key!r}), "
                         f"got {type(action_spec).__name__}")
    low, high = action_spec.space.low, action_spec.space.high
    a = low.shape[-1] if low.ndim else 1
    low, high = low.reshape(-1, a), high.reshape(-1, a)
    if not (torch.equal(low, low[:1].expand_as(low)) and torch.equal(high, high[:1].expand_as(high))):
        raise ValueError("action_spec bounds must be the same for every env and agent; "
                         f"got low {action_spec.space.low.tolist()} high {action_spec.space.high.tolist()}")
    return low[0], high[0]


def make_td3_loss(
    actor: TensorDictModule,
    critic: TensorDictModule,
    *,
    action_spec: TensorSpec | None = None,
    gamma: float = 0.97,
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    tau: float = 0.005,
    loss_function: str = "l2",
    num_qvalue_nets: int = 2,
    action_key: NestedKey = ("agents", "action"),
    reward_key: NestedKey = ("agents", "reward"),
    done_key: NestedKey = ("agents", "done"),
    terminated_key: NestedKey = ("agents", "terminated"),
    state_action_value_key: NestedKey = ("agents", "state_action_value"),
) -> tuple[TD3Loss, SoftUpdate]:
    """``torchrl.objectives.TD3Loss`` wired for our keys, with TD(0) targets and a Polyak updater.

    Critic target (Fujimoto et al. 2018, eq. 15; the paper's Algorithm 1):
    ``y = r + gamma (1 - terminated) min_i Q'_i(s', clip(mu'(s') + clip(N(0, policy_noise), -c, c), low, high))``
    with ``c = noise_clip``. TorchRL draws that noise from the global torch RNG (``torch.manual_seed``).
    ``loss_function="l2"`` is the MSE of Fujimoto's reference code (TorchRL defaults to smooth-L1).
    Actor and target updates are delayed by the training loop (step the actor optimiser and the
    returned ``SoftUpdate(tau)`` every ``policy_delay`` critic steps).

    Multi-agent batches need the done/terminated flags at the reward's ``[*batch, n_auv, 1]`` shape;
    see :func:`expand_done_to_group`. For single-agent envs pass ``action_key="action"``,
    ``reward_key="reward"``, ``done_key="done"``, ``terminated_key="terminated"``,
    ``state_action_value_key="state_action_value"`` (and build the networks with the same keys).

    Returns ``(loss_module, target_updater)``. ``action_spec`` defaults to ``[-1, 1]``.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    if not policy_noise >= 0.0:
        raise ValueError(f"policy_noise must be >= 0, got {policy_noise!r}")
    if not noise_clip >= 0.0:
        raise ValueError(f"noise_clip must be >= 0, got {noise_clip!r}")
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be in (0, 1], got {tau!r}")
    if actor.out_keys[0] != action_key or action_key not in critic.in_keys:
        raise ValueError(f"action_key {action_key!r} must be the actor's out key (got {actor.out_keys}) "
                         f"and one of the critic's in keys (got {critic.in_keys})")
    if state_action_value_key not in critic.out_keys:
        raise ValueError(f"state_action_value_key {state_action_value_key!r} must be the critic's out key, "
                         f"got {critic.out_keys}")
    low, high = _action_bounds(action_spec, action_key, device=next(actor.parameters()).device)
    loss = TD3Loss(actor, critic, bounds=(low, high), num_qvalue_nets=num_qvalue_nets,
                   policy_noise=policy_noise, noise_clip=noise_clip, loss_function=loss_function)
    loss.set_keys(action=action_key, reward=reward_key, done=done_key, terminated=terminated_key,
                  state_action_value=state_action_value_key)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def expand_done_to_group(
    tensordict: TensorDictBase,
    group: NestedKey = "agents",
    keys: Sequence[str] = ("done", "terminated"),
    like: str = "reward",
) -> TensorDictBase:
    """Copy root ``("next", k)`` flags ``[*batch, 1]`` to ``("next", group, k)`` ``[*batch, n, 1]``, in place.

    TD(0) targets broadcast the done flag against the per-AUV reward; a root flag ``[B, 1]`` would
    broadcast wrongly against ``[B, n, 1]``, so it is expanded to the shape of ``("next", group, like)``
    (as in TorchRL's multi-agent examples). Returns the same tensordict.
    """
    group = group if isinstance(group, tuple) else (group,)
    shape = tensordict.get(("next", *group, like)).shape
    for k in keys:
        flag = tensordict.get(("next", k))
        tensordict.set(("next", *group, k), flag.unsqueeze(-2).expand(shape))
    return tensordict
