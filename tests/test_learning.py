"""Learning check (slow): an agent beats a random policy on oceandiv/Tracking-v0's task.

TD3 clears the bar within 60 episodes. diffusion_td3 does not yet, reliably, within a small budget
(measured, 60 episodes, 16 evaluation envs, random -68.5): with the Gaussian-prior denoiser (the
default) -52.2 for seed 0 but -66.0 for seed 1; q_improved -58.7, q_weighted -61.5, include_actor
-55.3 (seed 0); with the plain epsilon network no gain. The test therefore checks TD3 and the shared
training machinery; see the README's Status section for the open item.
"""

import pytest
import torch

from oceandiv.config import compose_config
from oceandiv.training.builders import make_env, make_transformed_env
from oceandiv.training.loop import Trainer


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


@pytest.mark.slow
def test_td3_beats_random_on_tracking(tmp_path):
    over = ["agent=td3", "env=tracking", "sea_state=ideal", "train.episodes=60", "train.warmup_frames=240",
            "train.progress=false", "train.checkpoint_every=0", "device=cpu", "agent.history_length=1"]
    cfg = compose_config(over)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    steps = trainer.base_env.cfg.episode_steps
    eval_env = make_transformed_env(make_env(cfg, n_envs=16, seed=777, device="cpu"), 1,
                                    keys=trainer.keys)
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        learned = mean_return(eval_env, trainer.agent.eval_policy, steps)
    random_env = make_env(cfg, n_envs=16, seed=777, device="cpu")
    random = mean_return(random_env, RandomAction(0), steps)
    # random is about -69 per episode, a proportional controller about -24 (both measured)
    assert learned > random + 15.0, (learned, random)
