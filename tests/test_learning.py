"""Learning checks (slow): each agent beats a random policy on oceandiv/Tracking-v0's task.

Measured on the 2-core CPU VM (60 episodes of 60 s, 16 evaluation envs seeded 777), deterministic
evaluation after training. Since 419ad67 (the reward scores the targets the action was chosen for;
the agents' generators seeded by purpose, ``oceandiv.rng.stream_seed``; random -65.0):
diffusion_td3 -39.9 / -43.4 / -44.0 / -49.2 (seeds 0-3, mean -44.1), td3 -39.6 / -42.5 / -32.6
(seeds 0-2). From the eighth session's seeding and physics fixes to then (random -65.0):
diffusion_td3 (``q_best``) -58.0 / -49.3 / -40.5 / -51.0 (seeds 0-3, mean -49.7); td3 passes its
margin at seed 0. Before them (random -68.5, a proportional controller about -24):

- td3: -38.0 / -36.6 / -53.4 (seeds 0 / 1 / 2);
- diffusion_td3 with the default ``q_best`` diffusion target: -48.1 / -41.8 / -45.9 / -57.9
  (seeds 0-3); with the paper's ``replay`` target -48.2 / -66.0 / -53.9 / -50.3; with
  ``agent.diffusion.time_hidden=256`` (Table I's width) -58.3 / -45.9 / -52.4 / -47.1.

The seeds' spread is large at this budget for both agents, so the bar is a clear margin, not parity
with TD3; the td3 test runs seed 0, the diffusion_td3 test the mean over seeds 0-3.
"""

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oceandiv.config import compose_config
from oceandiv.training.builders import make_env, make_transformed_env
from oceandiv.training.loop import Trainer

BUDGET = ["env=tracking", "sea_state=ideal", "train.episodes=60", "train.warmup_frames=240", "train.progress=false",
          "train.checkpoint_every=0", "device=cpu", "agent.history_length=1"]


class RandomAction(torch.nn.Module):
    def __init__(self, seed):
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        td["action"] = torch.rand(td["observation"].shape[0], 2, generator=self.gen) * 2 - 1
        return td


def mean_return(env, policy, steps):
    with torch.no_grad():
        td = env.rollout(steps, policy)
    return td["next", "reward"].sum(1).mean().item()


def learned_and_random(agent, tmp_path, extra=()):
    """Train ``agent`` on the small budget (plus ``extra`` overrides, e.g. ``["seed=1"]``); mean
    evaluation return of it and of uniform random actions."""
    cfg = compose_config([f"agent={agent}", *BUDGET, *extra])
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    steps = trainer.base_env.cfg.episode_steps
    eval_env = make_transformed_env(make_env(cfg, n_envs=16, seed=777, device="cpu"), 1, keys=trainer.keys)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        learned = mean_return(eval_env, trainer.agent.eval_policy, steps)
    random = mean_return(make_env(cfg, n_envs=16, seed=777, device="cpu"), RandomAction(0), steps)
    return learned, random


@pytest.mark.slow
def test_td3_beats_random_on_tracking(tmp_path):
    learned, random = learned_and_random("td3", tmp_path)
    assert learned > random + 15.0, (learned, random)


@pytest.mark.slow
def test_diffusion_td3_beats_random_on_tracking(tmp_path):
    """The mean over seeds 0-3: one seed of diffusion-TD3 at this budget is a coin toss (seed 0
    alone: -58.0 against random -65.0, -55.2 after 80 episodes)."""
    runs = [learned_and_random("diffusion_td3", tmp_path / f"s{s}", [f"seed={s}"]) for s in range(4)]
    learned, random = sum(r[0] for r in runs) / len(runs), runs[0][1]
    assert learned > random + 10.0, runs
