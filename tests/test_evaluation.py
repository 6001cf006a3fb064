"""Evaluation plumbing: summary statistics, episode returns against the env's rewards, and a trained
agent rebuilt from its checkpoint (the entry point of evaluate, Table II and Figs. 5 and 6)."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oceandiv.config import compose_config
from oceandiv.envs.baselines import GreedyPolicy
from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv
from oceandiv.training.builders import keys_for, make_env, make_transformed_env
from oceandiv.training.checkpoint import load_checkpoint
from oceandiv.training.evaluation import load_trained_agent, run_episodes, summarize
from oceandiv.training.loop import Trainer

from test_training import tiny_cfg


def test_summarize_is_mean_and_population_std_skipping_rows_without_the_metric():
    rows = [{"x": 1.0, "y": 5.0}, {"x": 2.0}, {"x": 4.0}]
    s = summarize(rows, ["x", "y", "z"])
    assert s["x"]["mean"] == pytest.approx(7 / 3) and s["x"]["n"] == 3
    assert s["x"]["std"] == pytest.approx(math.sqrt(14 / 9))  # population, not sample (sqrt(7/3))
    assert s["y"] == {"mean": 5.0, "std": 0.0, "n": 1}
    assert "z" not in s


def test_episode_return_is_the_sum_of_the_env_rewards_over_steps_and_auvs():
    cfg = DataCollectionConfig(episode_s=30.0)
    policy = GreedyPolicy(cfg)
    rows = run_episodes(DataCollectionEnv(cfg, sea_state="es", batch_size=(2,), seed=0), policy, 2, seed=3)
    assert [(r["episode"], r["env"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    env = DataCollectionEnv(cfg, sea_state="es", batch_size=(2,), seed=0)
    env.set_seed(3)
    for ep in range(2):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(30, policy)
        assert td["next", "done"][:, -1].all()
        returns = td["next", "agents", "reward"].sum((1, 2, 3))
        for i in range(2):
            row = rows[2 * ep + i]
            # float32 sums in another order (step by step vs at once): about 1e-6 apart
            assert row["return"] == pytest.approx(returns[i].item(), rel=1e-5)
            assert row["ssn"] == td["next", "episode", "ssn"][i, -1].item()
            assert row["ec_w"] == pytest.approx(td["next", "episode", "ec_w"][i, -1].item())
    assert rows[0]["return"] != rows[2]["return"]  # the second episode is a new one


class _EndsAtItsOwnStep:
    """Three envs whose episodes end at steps 2, 4 and 3; rewards are 10 x env + step, and a metric
    records the step, so whatever the batch does after an env's end would show."""
    batch_size = torch.Size([3])
    reward_keys = ["reward"]
    ends = torch.tensor([2, 4, 3])

    def set_seed(self, seed):
        pass

    def reset(self):
        self.t = 0
        return TensorDict({"obs": torch.zeros(3, 1)}, batch_size=[3])

    def step(self, td):
        self.t += 1
        td["next"] = TensorDict({
            "obs": torch.zeros(3, 1), "reward": (10.0 * torch.arange(3) + self.t).reshape(3, 1),
            # done only at its own step: the envs do not stay done (as a collision that clears)
            "done": (self.ends == self.t).reshape(3, 1),
            "episode": TensorDict({"step": torch.full((3,), float(self.t))}, batch_size=[3]),
        }, batch_size=[3])
        return td


def test_an_env_that_ends_early_keeps_its_own_return_and_metrics():
    rows = run_episodes(_EndsAtItsOwnStep(), lambda td: td, n_episodes=2)
    assert [(r["episode"], r["env"]) for r in rows] == [(e, i) for e in range(2) for i in range(3)]
    assert [r["step"] for r in rows[:3]] == [2.0, 4.0, 3.0]
    assert [r["return"] for r in rows[:3]] == [1 + 2, 10 * 4 + 1 + 2 + 3 + 4, 20 * 3 + 1 + 2 + 3]
    assert rows[3:] == [{**r, "episode": 1} for r in rows[:3]]


@pytest.mark.parametrize("agent", ["td3", "diffusion_td3"])
def test_a_loaded_agent_is_the_trained_one(agent, tmp_path):
    tr = Trainer(tiny_cfg(agent, episodes=2), tmp_path)
    tr.run()
    path = tmp_path / "checkpoints" / "last.pt"
    loaded, cfg = load_trained_agent(path)
    for name, module in tr.agent.modules().items():
        want, got = module.state_dict(), loaded.modules()[name].state_dict()
        assert want.keys() == got.keys()
        assert all(torch.equal(want[k], got[k]) for k in want), name
    if agent == "diffusion_td3":
        noise = load_checkpoint(path)["noise_scale"]
        assert noise < 1.0  # it decayed over the run
        assert loaded.diffusion_actor.noise_scale == pytest.approx(noise)
        assert tr.agent.diffusion_actor.noise_scale == pytest.approx(noise)
    base = make_env(cfg, n_envs=1)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    td = env.reset()
    actions = []
    for a in (tr.agent, loaded):
        if a.diffusion_actor is not None:
            a.diffusion_actor.manual_seed(11)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            actions.append(a.eval_policy(td.clone())["agents", "action"])
    assert torch.equal(actions[0], actions[1])

    es = compose_config(["sea_state=es"])["sea_state"]
    _, cfg_es = load_trained_agent(path, overrides={"sea_state": es})
    assert cfg_es["sea_state"]["name"] == "es" and cfg["sea_state"]["name"] == "ideal"
    assert make_env(cfg_es, n_envs=1).sea.name == "es"


def test_an_evaluation_under_other_conditions_gets_a_folder_of_its_own():
    from oceandiv.training.evaluation import eval_dir_name

    assert eval_dir_name("run/checkpoints/last.pt") == "eval"  # the run's own: its evaluation again
    assert eval_dir_name("run/checkpoints/last.pt", {"sea_state": {"name": "ves"}, "controller": {"name": "pid"}},
                         seed=7, episode_s=200.0) == "eval_ves_pid_seed7_200s"
    assert eval_dir_name("run/checkpoints/ep100.pt") == "eval_ep100"


def test_the_policy_acts_in_deterministic_mode_and_without_gradients():
    """A softmax selector samples outside DETERMINISTIC mode: an evaluation outside it would not
    repeat. Nothing in the other tests saw the mode (argmax and TD3's eval policy ignore it)."""
    from torchrl.envs.utils import exploration_type

    seen = []

    def policy(td):
        seen.append((exploration_type(), torch.is_grad_enabled()))
        return td

    run_episodes(_EndsAtItsOwnStep(), policy, n_episodes=1)
    assert len(seen) == 4 and set(seen) == {(ExplorationType.DETERMINISTIC, False)}
