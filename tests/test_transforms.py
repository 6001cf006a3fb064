"""HistoryEncoding: encoded states against a hand-built reference, partial resets, specs, collectors."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, SerialEnv, TransformedEnv, check_env_specs
from torchrl.envs.utils import step_mdp

from oceandiv.envs.transforms import HistoryEncoding

MA_KEYS = dict(observation_key=("agents", "observation"), action_key=("agents", "action"),
               out_key=("agents", "state"))
SA_KEYS = dict(observation_key="observation", action_key="action", out_key="state")


class ToyTeamEnv(EnvBase):
    """Natively batched multi-agent toy env with distinct, known observations.

    ``o_{t+1} = o_t + sum(a_t)`` per agent (every component); a reset sets ``o = 100 * episode + 10 * env + agent`` (all
    components); env ``e`` is done after ``e + 2`` steps, so the envs reset at different times.
    """

    def __init__(self, n_envs=3, n_agents=2, obs_dim=2, act_dim=3, dtype=torch.float32):
        super().__init__(batch_size=torch.Size([n_envs]))
        E, n = n_envs, n_agents
        self.n_agents, self.obs_dim, self.dt = n, obs_dim, dtype
        self.full_observation_spec = Composite(
            agents=Composite(observation=Unbounded((E, n, obs_dim), dtype=dtype), shape=(E, n)), shape=(E,))
        self.full_action_spec = Composite(
            agents=Composite(action=Bounded(-1, 1, (E, n, act_dim), dtype=dtype), shape=(E, n)), shape=(E,))
        self.full_reward_spec = Composite(
            agents=Composite(reward=Unbounded((E, n, 1), dtype=dtype), shape=(E, n)), shape=(E,))
        self.full_done_spec = Composite(done=Categorical(2, (E, 1), dtype=torch.bool),
                                        terminated=Categorical(2, (E, 1), dtype=torch.bool), shape=(E,))
        self._obs = torch.zeros(E, n, obs_dim, dtype=dtype)
        self._t = torch.zeros(E, dtype=torch.long)
        self._ep = torch.zeros(E, dtype=dtype)
        self._max = torch.arange(E) + 2

    def _set_seed(self, seed):
        return seed

    def _reset(self, td):
        E, n = self.batch_size[0], self.n_agents
        mask = torch.ones(E, dtype=torch.bool)
        if td is not None and "_reset" in td.keys():
            mask = td["_reset"].reshape(E)
        base = 100 * self._ep[:, None] + 10 * torch.arange(E)[:, None] + torch.arange(n)[None]
        base = base.to(self.dt).unsqueeze(-1).expand(E, n, self.obs_dim)
        self._obs = torch.where(mask[:, None, None], base, self._obs)
        self._ep = self._ep + mask
        self._t = torch.where(mask, 0, self._t)
        z = torch.zeros(E, 1, dtype=torch.bool)
        return TensorDict({"agents": TensorDict({"observation": self._obs.clone()}, [E, n]),
                           "done": z, "terminated": z.clone()}, [E])

    def _step(self, td):
        E, n = self.batch_size[0], self.n_agents
        self._obs = self._obs + td["agents", "action"].sum(-1, keepdim=True)
        self._t = self._t + 1
        done = (self._t >= self._max).unsqueeze(-1)
        return TensorDict({"agents": TensorDict({"observation": self._obs.clone(),
                                                 "reward": self._obs.sum(-1, keepdim=True)}, [E, n]),
                           "done": done, "terminated": done.clone()}, [E])


def reference_states(obs, act, starts, L):
    """Hand-built s_t for one env's sequence: obs [T, *, d], act [T, *, a], starts [T] bool."""
    T = obs.shape[0]
    out = []
    for t in range(T):
        s = t
        while not starts[s]:
            s -= 1
        past_o, past_a = [], []
        for k in range(t - L, t):  # oldest first
            if k < s:
                past_o.append(torch.zeros_like(obs[t]))
                past_a.append(torch.zeros_like(act[t]))
            else:
                past_o.append(obs[k])
                past_a.append(act[k])
        out.append(torch.cat([obs[t], *past_o, *past_a], -1))
    return torch.stack(out)


def check_rollout(data, L, obs_key, act_key, state_key, done_key=("next", "done")):
    """data [E, T, ...]: every state equals the reference built from the rollout's own obs/actions."""
    for e in range(data.shape[0]):
        done = data[done_key][e].reshape(-1)
        starts = torch.cat([torch.ones(1, dtype=torch.bool), done[:-1]])
        ref = reference_states(data[obs_key][e], data[act_key][e], starts, L)
        torch.testing.assert_close(data[state_key][e], ref, rtol=0, atol=0)
        # the last step's next state (terminal or not) continues the same recursion
        nxt = reference_states(torch.cat([data[obs_key][e], data["next", *_t(obs_key)][e][-1:]]),
                               torch.cat([data[act_key][e], data[act_key][e][-1:]]),
                               torch.cat([starts, torch.zeros(1, dtype=torch.bool)]), L)[-1]
        torch.testing.assert_close(data["next", *_t(state_key)][e][-1], nxt, rtol=0, atol=0)


def _t(key):
    return key if isinstance(key, tuple) else (key,)


@pytest.mark.parametrize("L", [1, 3])
def test_rollout_states_match_hand_built_concatenation(L):
    torch.manual_seed(0)
    env = TransformedEnv(ToyTeamEnv(), HistoryEncoding(L, **MA_KEYS))
    data = env.rollout(9, break_when_any_done=False)
    assert data.shape == (3, 9)
    assert data["agents", "state"].shape == (3, 9, 2, 2 * (L + 1) + 3 * L)
    assert data["next", "done"].any(), "the rollout must contain resets"
    check_rollout(data, L, ("agents", "observation"), ("agents", "action"), ("agents", "state"))


def test_known_steps_exact_values():
    """Two steps with known actions, L = 2: values written out by hand."""
    env = TransformedEnv(ToyTeamEnv(n_envs=1, n_agents=1, obs_dim=1, act_dim=1), HistoryEncoding(2, **MA_KEYS))
    td = env.reset()
    o0 = td["agents", "observation"][0, 0, 0].item()
    torch.testing.assert_close(td["agents", "state"][0, 0], torch.tensor([o0, 0, 0, 0, 0]))
    td["agents", "action"] = torch.full((1, 1, 1), 0.5)
    td = step_mdp(env.step(td))
    torch.testing.assert_close(td["agents", "state"][0, 0], torch.tensor([o0 + 0.5, 0, o0, 0, 0.5]))
    assert td["agents", "observation"][0, 0, 0].item() == o0 + 0.5
    td["agents", "action"] = torch.full((1, 1, 1), -0.25)
    td = step_mdp(env.step(td))
    torch.testing.assert_close(td["agents", "state"][0, 0],
                               torch.tensor([o0 + 0.25, o0, o0 + 0.5, 0.5, -0.25]))


def test_the_action_history_holds_the_action_as_the_policy_gave_it():
    """Out of [-1, 1] too: the history is what the policy decided, not what the env applied (the
    data-collection env clips and records that)."""
    env = TransformedEnv(ToyTeamEnv(n_envs=1, n_agents=1, obs_dim=1, act_dim=1), HistoryEncoding(2, **MA_KEYS))
    td = env.reset()
    td["agents", "action"] = torch.full((1, 1, 1), 3.0)
    td = step_mdp(env.step(td))
    assert td["agents", "state"][0, 0, -1].item() == 3.0


def test_partial_reset_zeroes_only_the_reset_env():
    torch.manual_seed(1)
    env = TransformedEnv(ToyTeamEnv(n_envs=3), HistoryEncoding(2, **MA_KEYS))
    td = env.reset()
    for _ in range(2):
        td = step_mdp(env.step(env.rand_action(td)))
    before = td["agents", "state"].clone()
    assert (before[..., 2:] != 0).all(dim=-1).any(), "histories must be non-zero before the reset"
    td["_reset"] = torch.tensor([[False], [True], [False]])
    td = env.reset(td)
    after = td["agents", "state"]
    torch.testing.assert_close(after[[0, 2]], before[[0, 2]], rtol=0, atol=0)
    assert (after[1, :, 2:] == 0).all()
    torch.testing.assert_close(after[1, :, :2], td["agents", "observation"][1], rtol=0, atol=0)
    assert not torch.equal(after[1, :, :2], before[1, :, :2])  # a fresh observation, not the old one


def test_specs_multi_agent_and_float64():
    env = TransformedEnv(ToyTeamEnv(), HistoryEncoding(10, **MA_KEYS))
    check_env_specs(env, seed=0)
    spec = env.observation_spec["agents", "state"]
    assert spec.shape == (3, 2, 2 * 11 + 3 * 10)
    env64 = TransformedEnv(ToyTeamEnv(dtype=torch.float64), HistoryEncoding(10, **MA_KEYS))
    check_env_specs(env64, seed=0)
    assert env64.rollout(3)["agents", "state"].dtype == torch.float64


def test_single_agent_gym_inside_and_outside_serial_env():
    gym = pytest.importorskip("gymnasium")  # noqa: F841
    from torchrl.envs import GymEnv

    L = 4
    env = TransformedEnv(GymEnv("Pendulum-v1"), HistoryEncoding(L, **SA_KEYS))
    check_env_specs(env, seed=0)
    assert env.observation_spec["state"].shape == (3 * (L + 1) + 1 * L,)
    data = env.rollout(7)
    check_rollout(data.unsqueeze(0), L, "observation", "action", "state")

    outside = TransformedEnv(SerialEnv(2, lambda: GymEnv("Pendulum-v1")), HistoryEncoding(L, **SA_KEYS))
    inside = SerialEnv(2, lambda: TransformedEnv(GymEnv("Pendulum-v1"), HistoryEncoding(L, **SA_KEYS)))
    for batched in (outside, inside):
        check_env_specs(batched, seed=0)
        data = batched.rollout(6)
        check_rollout(data, L, "observation", "action", "state")
        batched.close()


def test_collector_records_taken_actions_and_resets():
    torch.manual_seed(2)
    env = TransformedEnv(ToyTeamEnv(n_envs=3), HistoryEncoding(3, **MA_KEYS))
    collector = Collector(env, policy=None, frames_per_batch=24, total_frames=48)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    first = batches[0]
    assert first.shape == (3, 8)
    assert first["next", "done"].any()
    check_rollout(first, 3, ("agents", "observation"), ("agents", "action"), ("agents", "state"))
    # across batches: envs not done at the end of batch 1 start batch 2 from the carried state
    second = batches[1]
    going = ~first["next", "done"][:, -1, 0]
    assert going.any()
    torch.testing.assert_close(second["agents", "state"][going, 0], first["next", "agents", "state"][going, -1],
                               rtol=0, atol=0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="history_length"):
        HistoryEncoding(0)
    env = TransformedEnv(ToyTeamEnv(), HistoryEncoding(2, **MA_KEYS))
    with pytest.raises(NotImplementedError):
        env.transform(TensorDict({}, []))
