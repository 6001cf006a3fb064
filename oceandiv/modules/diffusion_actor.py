"""Diffusion proposal actor: K candidate action chunks per state, denoised in one batched pass.

The proposal phase of the paper (§II-B, eq. 5, Algorithm 1 line "Generate candidate actions"): for every
state ``s_t`` draw ``K`` samples ``a^(k) ~ p_theta(a | s_t)`` by reverse diffusion with the conditional
U-Net (``oceandiv.modules.unet1d``) and a DDPM schedule (``oceandiv.modules.schedule``). The initial
and ancestral noise are scaled by ``sigma_t`` (``noise_scale``), which decays over training for broad
exploration first and finer refinement later (§II-B, after eq. 5).

All envs x AUVs x candidates are one batch of ``N = prod(batch) * n_auv * K`` rows for every denoising
step; the state MLP and the time MLP run once per decision (``ConditionalUnet1D.conditioned``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from oceandiv.checks import checked_seed, is_real
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.unet1d import ConditionalUnet1D

__all__ = ["DiffusionActor", "NoiseScaleSchedule"]


class NoiseScaleSchedule:
    """Linear decay of the proposal noise scale ``sigma`` from ``start`` to ``end`` over ``decay_steps``.

    ``value(step) = end + (start - end) * max(0, 1 - step / decay_steps)`` (constant ``end`` afterwards).
    The paper (§II-B) only states that ``sigma_t`` decreases over time; linear is the simplest such law.
    TD3's exploration sigma follows the same law (TorchRL's ``AdditiveGaussianModule`` annealing, in
    closed form).
    """

    def __init__(self, start: float = 1.0, end: float = 0.1, decay_steps: int = 100_000):
        if not start >= 0.0 or not end >= 0.0:
            raise ValueError(f"noise scale start and end must be >= 0, got start={start}, end={end}")
        if int(decay_steps) != decay_steps or decay_steps < 1:
            raise ValueError(f"decay_steps must be an integer >= 1, got {decay_steps!r}")
        self.start, self.end, self.decay_steps = float(start), float(end), int(decay_steps)

    def value(self, step: int) -> float:
        """Noise scale after ``step`` (>= 0) environment or update steps."""
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        return self.end + (self.start - self.end) * max(0.0, 1.0 - step / self.decay_steps)


class DiffusionActor(TensorDictModuleBase):
    """Writes ``K`` denoised candidate action chunks per state into a TensorDict.

    Reads ``observation_key`` ``[*lead, state_dim]`` (e.g. ``("agents", "observation")`` shaped
    ``[*batch, n_auv, state_dim]``, or plain ``"observation"`` ``[*batch, state_dim]``) and writes

    - ``candidates_key``: ``[*lead, K, H, A]`` chunks in ``[-clip, clip]``;
    - ``candidate_actions_key`` (unless None): the first action of each chunk, ``[*lead, K, A]``;
    - ``stages_key`` when ``return_stages`` is set: a sub-TensorDict with ``x`` and ``x0``
      ``[*lead, K, S, H, A]`` (the sample after each kept step and its clean prediction), ``step``
      and ``timestep`` ``[*lead, S]`` (paper Figs. 3 and 7).

    Args:
        denoiser: the noise predictor; ``actor.denoiser(x_t [N,H,A], t [N] long, state [N,S]) -> eps``
            is also the training call of the diffusion loss.
        schedule: the DDPM schedule (``actor.schedule``); default ``DDPMSchedule()``, or for a
            :class:`~oceandiv.modules.precondition.GaussianPriorDenoiser` the schedule its prior was
            built for (another one is refused).
        n_candidates: K.
        n_steps, method, eta, clip: sampler settings (see ``DDPMSchedule.sample``).
        noise_scale: initial sigma; change it with ``set_noise_scale``.
        return_stages: False, True (every step) or the step indices to record.
        seed: an integer seeding the actor's own ``torch.Generator`` (created on the denoiser's
            device); None draws from torch's global generator.
        compile: denoise through the denoiser's compiled body (``conditioned(..., compiled=True)``,
            inductor): about 2x faster decisions on CPU, ~15 s of compilation for each new number of
            rows (envs x AUVs x K). Used without autograd only (``forward``, or ``propose`` under
            ``torch.no_grad()``); with gradients the eager body runs.

    ``forward`` samples under ``torch.no_grad()``; ``propose`` is the same computation on plain
    tensors and follows the ambient grad mode.
    """

    def __init__(
        self,
        denoiser: ConditionalUnet1D,
        schedule: DDPMSchedule | None = None,
        *,
        n_candidates: int = 5,
        n_steps: int = 50,
        method: str = "ddpm",
        eta: float = 0.0,
        clip: float | None = 1.0,
        noise_scale: float = 1.0,
        observation_key: NestedKey = ("agents", "observation"),
        candidates_key: NestedKey = ("agents", "candidates"),
        candidate_actions_key: NestedKey | None = ("agents", "candidate_actions"),
        stages_key: NestedKey = ("agents", "diffusion_stages"),
        return_stages: bool | Sequence[int] = False,
        seed: int | None = None,
        compile: bool = False,
    ):
        super().__init__()
        if int(n_candidates) != n_candidates or n_candidates < 1:
            raise ValueError(f"n_candidates must be an integer >= 1, got {n_candidates!r}")
        if clip is not None and not clip > 0.0:
            raise ValueError(f"clip must be > 0 or None, got {clip!r}")
        self.denoiser = denoiser
        # a Gaussian-prior denoiser's c(t) was built from one schedule: the actor samples (and the loss
        # trains) on that one, by default, and refuses another
        prior = getattr(denoiser, "schedule_args", None)
        if schedule is None:
            # a default schedule lives with the denoiser: training indexes its buffers on the data's device
            first = next(denoiser.parameters(), None)
            schedule = DDPMSchedule(*(prior or ())).to(first.device if first is not None else "cpu")
        elif prior is not None and tuple(prior) != schedule.args:
            raise ValueError(f"the denoiser's Gaussian prior was built for the schedule {tuple(prior)} (num_train_steps, "
                             f"beta_start, beta_end), the actor was given {schedule.args}; pass the same schedule "
                             "to both")
        self.schedule = schedule
        if seed is not None:
            checked_seed(seed, "seed")
        self.schedule.step_coefficients(n_steps, method, eta)  # validates n_steps, method and eta
        self.n_candidates, self.n_steps, self.method = int(n_candidates), int(n_steps), method
        self.eta, self.clip = float(eta), clip
        self.set_noise_scale(noise_scale)
        self.observation_key = observation_key
        self.candidates_key = candidates_key
        self.candidate_actions_key = candidate_actions_key
        self.stages_key = stages_key
        self.in_keys = [observation_key]
        self.return_stages = return_stages
        self.seed = seed
        self._generator: torch.Generator | None = None
        if not isinstance(compile, bool):
            raise ValueError(f"compile must be True or False, got {compile!r}")
        self.compiled_sampler = compile  # not `compile`: that name is nn.Module.compile()

    @property
    def return_stages(self) -> bool | Sequence[int]:
        """False, True or step indices; setting it updates ``out_keys``."""
        return self._return_stages

    @return_stages.setter
    def return_stages(self, value: bool | Sequence[int]) -> None:
        keep = self.schedule.stage_indices(value, self.n_steps)  # validates indices
        # kept as the sorted indices: an iterator would be spent by the check, an array is ambiguous as a bool
        self._return_stages = value if isinstance(value, bool) else sorted(keep)
        keys = [self.candidates_key]
        if self.candidate_actions_key is not None:
            keys.append(self.candidate_actions_key)
        if keep:
            stage = self.stages_key if isinstance(self.stages_key, tuple) else (self.stages_key,)
            keys += [(*stage, name) for name in ("x", "x0", "step", "timestep")]
        self.out_keys = keys

    def set_noise_scale(self, noise_scale: float) -> None:
        """Set sigma, the multiplier of the initial and ancestral sampling noise (>= 0)."""
        if not (is_real(noise_scale) and noise_scale >= 0.0):
            raise ValueError(f"noise_scale must be finite and >= 0, got {noise_scale!r}")
        self.noise_scale = float(noise_scale)

    def manual_seed(self, seed: int) -> None:
        """Restart the actor's generator from ``seed`` (an integer)."""
        self.seed = checked_seed(seed, "seed")
        self._generator = None

    def generator(self, device: torch.device) -> torch.Generator | None:
        """The actor's generator on ``device`` (re-created from ``seed`` if the device changed;
        ``cuda`` means the current CUDA device, as ``cuda:<current>``)."""
        if self.seed is None:
            return None
        device = torch.device(device)
        if device.type == "cuda" and device.index is None:
            device = torch.device("cuda", torch.cuda.current_device())
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device=device).manual_seed(self.seed)
        return self._generator

    def propose(
        self,
        state: torch.Tensor,
        *,
        noise: torch.Tensor | None = None,
        return_stages: bool | Sequence[int] | None = None,
    ):
        """Sample candidates for ``state [*lead, state_dim]`` -> ``[*lead, K, H, A]``.

        ``noise`` (optional) is the sampler's standard-normal noise ``[1 + n_sigma, N, H, A]`` with rows
        ordered as ``(*lead, K)`` flattened (see ``DDPMSchedule.sample``). With ``return_stages`` truthy
        (default: the actor's setting) returns ``(candidates, stages)`` with ``stages["x"]`` and
        ``stages["x0"]`` shaped ``[*lead, K, S, H, A]``.
        """
        return_stages = self._return_stages if return_stages is None else return_stages
        net, k = self.denoiser, self.n_candidates
        lead = state.shape[:-1]
        flat = state.reshape(-1, state.shape[-1])
        param = next(net.parameters())
        timesteps = self.schedule.timestep_list(self.n_steps)
        state_emb = net.encode_state(flat.to(param.dtype))
        # compiled for inference only: a sampler differentiated through stays eager (no backward graphs)
        denoise = net.conditioned(state_emb, timesteps, repeats=k,
                                  compiled=self.compiled_sampler and not torch.is_grad_enabled())
        out = self.schedule.sample(
            denoise,
            (flat.shape[0] * k, net.horizon, net.action_dim),
            self.n_steps,
            self.method,
            generator=self.generator(param.device) if noise is None else None,
            return_stages=return_stages,
            noise_scale=self.noise_scale,
            eta=self.eta,
            clip=self.clip,
            noise=noise,
            dtype=param.dtype,
            device=param.device,
        )
        chunk = (k, net.horizon, net.action_dim)
        if not isinstance(out, tuple):
            return out.view(*lead, *chunk)
        x, stages = out
        n_stage = stages["step"].shape[0]
        for name in ("x", "x0"):
            stages[name] = stages[name].view(n_stage, *lead, *chunk).movedim(0, -3)
        return x.view(*lead, *chunk), stages

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.observation_key)
        with torch.no_grad():
            out = self.propose(state)
        candidates, stages = out if isinstance(out, tuple) else (out, None)
        tensordict.set(self.candidates_key, candidates)
        if self.candidate_actions_key is not None:
            tensordict.set(self.candidate_actions_key, candidates[..., 0, :])
        if stages is not None:
            lead = state.shape[:-1]
            stage = self.stages_key if isinstance(self.stages_key, tuple) else (self.stages_key,)
            for name in ("x", "x0"):
                tensordict.set((*stage, name), stages[name])
            for name in ("step", "timestep"):
                tensordict.set((*stage, name), stages[name].expand(*lead, -1))
        return tensordict
