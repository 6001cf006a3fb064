"""Policies that execute a chosen diffusion candidate instead of the critic's pick.

- :class:`StageCandidatePolicy`: env ``e`` executes candidate ``k[e]`` as it stands after denoising
  step ``stage[e]`` (paper Figs. 3 and 7: the K candidates at three denoising stages, executed).
- :class:`RankedCandidatePolicy`: env ``e`` executes the candidate ranked ``rank[e]`` by the critic
  (rank 0 = the argmax, the paper's OA; ranks 1..K-1 = CA1..CA4 of Fig. 6).
- :class:`ExecutedQ`: appends the critic's value of the executed action (for any policy, e.g. TD3).

Each policy re-samples the K candidates at every decision from the env's own state, with one
batched diffusion pass for all envs x AUVs x candidates, then picks per env by indexing (no loop
over envs or candidates).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from oceandiv.modules.diffusion_actor import DiffusionActor
from oceandiv.modules.selection import CriticSelector, TwinQ, reduce_twins

__all__ = ["stage_steps", "StageCandidatePolicy", "RankedCandidatePolicy", "ExecutedQ", "STAGE_OUTPUTS", "shared_noise"]

STAGE_OUTPUTS = ("x", "x0")


def shared_noise(actor: DiffusionActor, state: torch.Tensor, copies: int) -> torch.Tensor:
    """The sampler noise of ``actor.propose(state, noise=...)`` (``[1 + n_sigma, N, H, A]``) drawn once
    for every group of ``copies`` consecutive envs of ``state [E, *rest, state_dim]`` and repeated
    over the group: copies of one start then propose the same K candidates from the same state (a
    figure's "candidate k" is one sample, not a fresh draw per env executing it), and common random
    numbers once their states part. From the actor's generator."""
    lead = state.shape[:-1]
    if copies < 1 or lead[0] % copies:
        raise ValueError(f"copies must divide the batch of {lead[0]} envs, got {copies}")
    net, k = actor.denoiser, actor.n_candidates
    param = next(net.parameters())
    per = k * math.prod(lead[1:])  # the rows of one env: (*rest, K) flattened, as propose lays them out
    draws = actor.schedule.noise_draws(actor.n_steps, actor.method, actor.eta)
    z = torch.randn((draws, lead[0] // copies, per, net.horizon, net.action_dim),
                    generator=actor.generator(param.device), dtype=param.dtype, device=param.device)
    return z.repeat_interleave(copies, dim=1).reshape(draws, lead[0] * per, net.horizon, net.action_dim)


def stage_steps(stages: Sequence[float | int], n_steps: int) -> list[int]:
    """Denoising step indices from ``stages``: floats in [0, 1] are fractions of the way through the
    ``n_steps`` steps (``0.0`` = the first step, ``1.0`` = the last), ints are step indices.
    Returns sorted, distinct indices; raises ValueError naming a bad entry."""
    if not stages:
        raise ValueError("stages must name at least one denoising stage")
    kinds = {type(s) for s in stages}
    if {int, float} <= kinds:
        # [0, 0.5, 1] reads 0 and 1 as step indices: the user meant fractions (or indices) throughout
        raise ValueError(f"stages {list(stages)} mixes step indices (ints) and fractions (floats); use one form, "
                         "e.g. [0.0, 0.5, 1.0] (fractions of the denoising steps) or [0, 24, 49] (step indices)")
    out = []
    for s in stages:
        if isinstance(s, bool):
            raise ValueError(f"stages entries must be fractions in [0, 1] or step indices, got {s!r}")
        if isinstance(s, int):
            if not 0 <= s < n_steps:
                raise ValueError(f"stages: step index {s} outside [0, {n_steps - 1}] for n_steps={n_steps}")
            out.append(s)
        elif isinstance(s, float):
            if not 0.0 <= s <= 1.0:
                raise ValueError(f"stages: fraction {s} outside [0, 1]")
            out.append(round(s * (n_steps - 1)))
        else:
            raise ValueError(f"stages entries must be fractions in [0, 1] or step indices, got {s!r}")
    steps = sorted(set(out))
    if len(steps) != len(out):
        raise ValueError(f"stages {list(stages)} map to repeated denoising steps {out} (n_steps={n_steps})")
    return steps


def _per_env_index(value, n: int, name: str, high: int, device) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.long, device=device).reshape(-1)
    if t.numel() != n:
        raise ValueError(f"{name} must hold one index per env ({n}), got {t.numel()}")
    if bool(((t < 0) | (t >= high)).any()):
        raise ValueError(f"{name} entries must be in [0, {high - 1}], got {t.tolist()}")
    return t


class StageCandidatePolicy(TensorDictModuleBase):
    """Env ``e`` executes candidate ``candidate_index[e]`` after denoising step ``stage_steps[stage_index[e]]``.

    Args:
        actor: the agent's :class:`DiffusionActor` (its K, sampler and noise scale are used).
        stage_steps: sorted denoising step indices (:func:`stage_steps`).
        stage_index, candidate_index: per env ``[E]``.
        output: ``"x"`` (the partially denoised sample after that step, what the sampler holds;
            at the first step it is still mostly noise) or ``"x0"`` (the step's clean prediction).
        action_key: where the executed action goes.
        selector: optional :class:`CriticSelector`; then the critic's value of the executed action
            is written to ``q_key`` (``[*batch, (n_auv,)]``).
        clip: actions are clamped to ``[-clip, clip]`` (the env's action range).
        copies: consecutive envs that are copies of one start (Figs. 3/7: all of them); they share
            the proposals' noise (:func:`shared_noise`), so "candidate k at stage s" is one sample.
    """

    def __init__(self, actor: DiffusionActor, stage_steps: Sequence[int], stage_index, candidate_index, *,
                 output: str = "x", action_key: NestedKey = ("agents", "action"),
                 selector: CriticSelector | None = None, q_key: NestedKey = ("agents", "executed_q"),
                 clip: float = 1.0, copies: int = 1):
        super().__init__()
        self.copies = int(copies)
        if output not in STAGE_OUTPUTS:
            raise ValueError(f"output must be one of {STAGE_OUTPUTS}, got {output!r}")
        steps = [int(s) for s in stage_steps]
        if steps != sorted(set(steps)):
            raise ValueError(f"stage_steps must be sorted and distinct, got {steps}")
        actor.schedule.stage_indices(steps, actor.n_steps)  # validates the indices
        self.actor, self.stage_steps, self.output = actor, steps, output
        dev = next(actor.denoiser.parameters()).device
        n = len(torch.as_tensor(stage_index).reshape(-1))
        self.stage_index = _per_env_index(stage_index, n, "stage_index", len(steps), dev)
        self.candidate_index = _per_env_index(candidate_index, n, "candidate_index", actor.n_candidates, dev)
        self.action_key, self.q_key, self.clip = action_key, q_key, float(clip)
        self.selector = selector
        self.in_keys = [actor.observation_key, *([] if selector is None else selector.critic.input_keys)]
        self.out_keys = [action_key] + ([] if selector is None else [q_key])

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.actor.observation_key)
        if state.shape[0] != self.stage_index.numel():
            raise ValueError(f"StageCandidatePolicy was built for {self.stage_index.numel()} envs, "
                             f"got a batch of {state.shape[0]}")
        _, stages = self.actor.propose(state, noise=shared_noise(self.actor, state, self.copies),
                                       return_stages=self.stage_steps)
        x = stages[self.output][..., 0, :]  # [E, *rest, K, S, A]: first action of each chunk
        x = x.movedim((-3, -2), (1, 2))  # [E, K, S, *rest, A]
        env = torch.arange(x.shape[0], device=x.device)
        action = x[env, self.candidate_index, self.stage_index].clamp(-self.clip, self.clip)
        tensordict.set(self.action_key, action)
        if self.selector is not None:
            q = self.selector.candidate_values(tensordict, action.unsqueeze(-2)).squeeze(-1)
            tensordict.set(self.q_key, q)
        return tensordict


class RankedCandidatePolicy(TensorDictModuleBase):
    """Env ``e`` executes the candidate the critic ranks ``rank[e]`` (0 = the best, the paper's OA).

    The K candidates of every env and AUV are proposed by ``actor`` and valued by ``selector``'s
    critic exactly as in :class:`~oceandiv.modules.selection.DiffusionPolicy`; rank ``r`` picks
    the ``r``-th largest value per AUV (of the fleet's mean value, one index for all AUVs, under the
    selector's ``joint``), ties broken as argmax breaks them, so rank 0 is the agent's choice. Writes the action, the chosen index, every candidate's Q
    (``selector``'s keys) and the executed action's Q at ``q_key``. ``copies`` consecutive envs are
    copies of one start (Fig. 6: the K strategies of a start) and share the proposals' noise
    (:func:`shared_noise`): at the start they rank the very candidates OA chose from.
    """

    def __init__(self, actor: DiffusionActor, selector: CriticSelector, rank, *,
                 q_key: NestedKey = ("agents", "executed_q"), copies: int = 1):
        super().__init__()
        self.copies = int(copies)
        if getattr(selector, "actor", None) is not None:
            # the agent would also offer the TD3 actor's action: rank 0 would not be the agent's choice
            raise ValueError("RankedCandidatePolicy ranks the K diffusion candidates only; the selector has "
                             "include_actor set (agent.diffusion.include_actor=true), which it does not support")
        dev = next(actor.denoiser.parameters()).device
        n = len(torch.as_tensor(rank).reshape(-1))
        self.rank = _per_env_index(rank, n, "rank", actor.n_candidates, dev)
        self.actor, self.selector, self.q_key = actor, selector, q_key
        self.in_keys = list(dict.fromkeys([actor.observation_key, *selector.critic.input_keys]))
        self.out_keys = [selector.action_key, selector.index_key, selector.q_key, q_key]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        sel = self.selector
        state = tensordict.get(self.actor.observation_key)
        chunks = self.actor.propose(state, noise=shared_noise(self.actor, state, self.copies), return_stages=False)
        cand = chunks[..., 0, :]  # [E, *rest, K, A]: the first action of each chunk, as the agent executes
        tensordict.set(sel.candidates_key, cand)
        if cand.shape[0] != self.rank.numel():
            raise ValueError(f"RankedCandidatePolicy was built for {self.rank.numel()} envs, got a batch of "
                             f"{cand.shape[0]}")
        q = sel.candidate_values(tensordict, cand)  # [E, *rest, K]
        # ranked as the selector chooses: by the fleet's mean Q under joint, and ties in the order
        # argmax breaks them (the first index), so that rank 0 is the agent's own choice
        score = q.mean(-2, keepdim=True).expand_as(q) if getattr(sel, "joint", False) else q
        order = score.argsort(dim=-1, descending=True, stable=True)
        rank = self.rank.view(-1, *([1] * (q.ndim - 1))).expand(*q.shape[:-1], 1)
        index = order.gather(-1, rank)  # [E, *rest, 1]
        action = cand.gather(-2, index.unsqueeze(-1).expand(*index.shape, cand.shape[-1])).squeeze(-2)
        tensordict.set(sel.action_key, action)
        tensordict.set(sel.index_key, index.squeeze(-1))
        tensordict.set(sel.q_key, q)
        tensordict.set(self.q_key, q.gather(-1, index).squeeze(-1))
        return tensordict


class ExecutedQ(TensorDictModuleBase):
    """Writes ``reduce_k Q_k(s, a)`` of the action already in the TensorDict (e.g. after a TD3 actor).

    Args:
        critic: a :class:`TwinQ` (``TwinQ.from_loss(td3_loss)``).
        action_key: the executed action; q_key: output ``[*batch, (n_auv,)]``; reduce: over the twins.
    """

    def __init__(self, critic: TwinQ, *, action_key: NestedKey = ("agents", "action"),
                 q_key: NestedKey = ("agents", "executed_q"), reduce: str = "min"):
        super().__init__()
        self.critic, self.action_key, self.q_key, self.reduce = critic, action_key, q_key, reduce
        reduce_twins(torch.zeros(1, 1), reduce)  # validates reduce
        self.in_keys = list(dict.fromkeys([*critic.input_keys, action_key]))
        self.out_keys = [q_key]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = self.critic(tensordict, tensordict.get(self.action_key))
        tensordict.set(self.q_key, reduce_twins(q, self.reduce))
        return tensordict
