"""Training loop: one tiny run of each agent, checkpoints, exact resume, NaN guard, bad checkpoints."""

import pytest
import torch

from oceandiv.config import compose_config
from oceandiv.rng import stream_seed
from oceandiv.training.checkpoint import CheckpointError, load_checkpoint
from oceandiv.training.loop import NonFiniteError, Trainer

TINY = ["sea_state=ideal", "env.episode_s=20", "env.n_envs=2", "train.warmup_frames=20",
        "train.steps_per_batch=10", "train.checkpoint_every=2", "train.buffer_size=2000", "train.progress=false",
        "device=cpu", "eval.episodes=0"]
TINY_DIFFUSION = ["agent.diffusion.n_steps=3", "agent.diffusion.channels=[16,32]", "agent.diffusion.embed_dim=32"]


def tiny_cfg(agent="diffusion_td3", episodes=4, extra=()):
    # a batch that fits the 40 frames of a 2-episode run (a run that could never update is refused)
    batch = [] if any(e.startswith("agent.batch_size=") for e in extra) else ["agent.batch_size=16"]
    over = [f"agent={agent}", f"train.episodes={episodes}", *TINY, *batch, *extra]
    if agent == "diffusion_td3":
        over += TINY_DIFFUSION
    return compose_config(over)


def params(trainer):
    out = {f"td3.{k}": v.clone() for k, v in trainer.agent.td3_loss.state_dict().items()}
    if trainer.agent.diffusion_actor is not None:
        out.update({f"diff.{k}": v.clone() for k, v in trainer.agent.diffusion_actor.state_dict().items()})
    return out


@pytest.mark.parametrize("agent", ["diffusion_td3", "td3"])
def test_one_training_run_of_each_agent(agent, tmp_path):
    tr = Trainer(tiny_cfg(agent), tmp_path)
    # the global RNG (network init, replay sampling, TD3 noise) has its own stream of the run seed
    assert torch.initial_seed() == stream_seed(tr.seed, "torch") != tr.seed
    before = params(tr)
    p = tr.run()
    assert p.frames == 80 and p.episodes == 4 and len(p.episode_rows) == 4
    assert p.updates > 0
    after = params(tr)
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("td3.qvalue") for k in changed)
    if agent == "diffusion_td3":
        assert any(k.startswith("diff.") for k in changed)
    ck = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ck["progress"]["episodes"] == 4
    scalars = list((tmp_path).rglob("*.csv"))
    assert scalars, "the CSV logger wrote nothing"


def test_random_warmup_is_whole_collector_batches_without_a_torchrl_warning(tmp_path, recwarn, monkeypatch):
    import oceandiv.training.loop as loop

    asked = []

    def spy(*args, **kwargs):
        asked.append(kwargs["init_random_frames"])
        return make_collector(*args, **kwargs)

    make_collector = loop.make_collector
    monkeypatch.setattr(loop, "make_collector", spy)
    tr = Trainer(tiny_cfg("td3", episodes=4, extra=["train.warmup_frames=25", "agent.batch_size=16"]), tmp_path)
    p = tr.run()
    assert asked == [40]  # batches of 20 frames: the warm-up ends in the second
    assert not [w for w in recwarn if "init_random_frames" in str(w.message)]
    assert p.updates == 60  # from frame 40 on


@pytest.mark.parametrize("agent", ["td3", "diffusion_td3"])
def test_update_schedule_delayed_actor_and_targets_and_noise_decay_per_frame(agent, tmp_path, monkeypatch):
    """4 batches of 20 frames, 40 of warm-up, 1 update per frame: 60 critic (and diffusion) updates,
    the actor and the targets at every 2nd (policy_delay); the exploration / proposal noise decays
    linearly in frames (100 here), not in updates or batches; diffusion-TD3 seeds its buffer with
    its own proposals (no random warm-up), TD3 with random actions (Algorithm 1, line 1)."""
    import oceandiv.training.loop as loop

    asked = []
    make_collector = loop.make_collector
    monkeypatch.setattr(loop, "make_collector",
                        lambda *a, **k: asked.append(k["init_random_frames"]) or make_collector(*a, **k))
    extra = ["train.warmup_frames=40", "agent.policy_delay=2", "agent.batch_size=16"]
    extra += (["agent.exploration_anneal_frames=100", "agent.exploration_sigma=0.3", "agent.exploration_sigma_end=0.05"]
              if agent == "td3" else
              ["agent.diffusion.noise_decay_frames=100", "agent.diffusion.noise_scale_start=1.0",
               "agent.diffusion.noise_scale_end=0.2", "agent.diffusion.batch_size=24"])
    tr = Trainer(tiny_cfg(agent, episodes=4, extra=extra), tmp_path)
    a = tr.agent
    calls = {k: 0 for k in [*a.optimizers, "targets"]}
    order = []

    def counted(name, fn):
        def step(*args, **kwargs):
            calls[name] += 1
            order.append(name)
            return fn(*args, **kwargs)
        return step

    for name, opt in a.optimizers.items():
        monkeypatch.setattr(opt, "step", counted(name, opt.step))
    monkeypatch.setattr(a.target_updater, "step", counted("targets", a.target_updater.step))
    sizes = []
    sample = tr.buffer.sample
    monkeypatch.setattr(tr.buffer, "sample", lambda n: sizes.append(n) or sample(n))
    before = params(tr)
    p = tr.run()
    assert asked == ([40] if agent == "td3" else [0])
    assert p.frames == 80 and p.updates == 60 and p.critic_updates == 60
    want = {"critic": 60, "actor": 30, "targets": 30}
    if agent == "diffusion_td3":
        want["diffusion"] = 60
    assert calls == want
    # TD3's order (Fujimoto et al. 2018, Algorithm 1): the critic first, then on every 2nd update the
    # actor against the updated critic, then the targets; the diffusion step last, on the new critic
    one = ["critic", *(["diffusion"] if agent == "diffusion_td3" else [])]
    two = ["critic", "actor", "targets", *(["diffusion"] if agent == "diffusion_td3" else [])]
    assert order == (one + two) * 30
    # the critic's (and actor's) batch, then the diffusion loss's own
    assert sizes == ([16] * 60 if agent == "td3" else [16, 24] * 60)
    after = params(tr)
    for part in ("actor_network_params", "target_actor_network_params", "target_qvalue_network_params"):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(f"td3.{part}.")), part
    if agent == "td3":  # 80 frames of the 100: sigma 0.3 - 0.25 * 0.8
        assert a.exploration.sigma.item() == pytest.approx(0.1, rel=1e-7)
    else:  # 0.2 + 0.8 * (1 - 80 / 100)
        assert a.diffusion_actor.noise_scale == pytest.approx(0.36, rel=1e-12)


@pytest.mark.parametrize("backend, workers, expected", [("process", 2, 20), ("ray", 2, 40), ("process", 3, 20)])
def test_worker_collectors_get_the_random_warmup_of_all_workers_together(backend, workers, expected):
    from oceandiv.training.distributed import CollectorSettings, RemoteCollection

    rc = RemoteCollection.__new__(RemoteCollection)  # only the arithmetic: no workers started
    rc.n_envs, rc.settings = 2, CollectorSettings(backend=backend, num_workers=workers)
    # 25 frames over `workers` workers in batches of 2 envs x 10 steps: one batch each; a process worker
    # is given its own count, TorchRL's Ray collector divides what it is given by the workers
    assert rc._random_frames_arg(25, 10) == expected
    assert rc._random_frames_arg(0, 10) == 0


@pytest.mark.parametrize("agent", ["diffusion_td3", "td3"])
def test_resume_gives_the_same_parameters_as_an_uninterrupted_run(agent, tmp_path):
    full = Trainer(tiny_cfg(agent, episodes=6), tmp_path / "full")
    full.run()
    half = Trainer(tiny_cfg(agent, episodes=4), tmp_path / "half")
    half.run()
    resumed = Trainer(tiny_cfg(agent, episodes=6), tmp_path / "half")
    resumed.load(tmp_path / "half" / "checkpoints" / "last.pt")
    resumed.run()
    a, b = params(full), params(resumed)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert full.progress.frames == resumed.progress.frames
    rows_a = [r["sdr_mbps"] for r in full.progress.episode_rows]
    rows_b = [r["sdr_mbps"] for r in resumed.progress.episode_rows]
    assert rows_a == rows_b


def test_a_checkpoint_without_the_noise_module_resumes_at_the_annealed_sigma(tmp_path):
    """Checkpoints from before the exploration module was saved: the first batch after the resume
    explores with the sigma annealed to the checkpoint's frames, not the initial one."""
    extra = ["agent.exploration_anneal_frames=100", "agent.exploration_sigma=0.3", "agent.exploration_sigma_end=0.05"]
    half = Trainer(tiny_cfg("td3", episodes=2, extra=extra), tmp_path / "half")
    half.run()
    data = torch.load(tmp_path / "half" / "checkpoints" / "last.pt", weights_only=False)
    del data["modules"]["exploration"]
    old = tmp_path / "old" / "checkpoints" / "last.pt"
    old.parent.mkdir(parents=True)
    torch.save(data, old)
    resumed = Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path / "old")
    assert resumed.agent.exploration.sigma.item() == pytest.approx(0.3)
    resumed.load(old)
    assert resumed.agent.exploration.sigma.item() == pytest.approx(0.3 - 0.25 * 40 / 100, rel=1e-6)


@pytest.mark.parametrize("agent", ["diffusion_td3", "td3"])
def test_resume_from_a_checkpoint_written_mid_episode_continues_exactly(agent, tmp_path):
    """25-step episodes in batches of 10 steps: the 2-episode run stops (and checkpoints) 5 steps into
    each env's second episode; the resumed run must pick the episodes up where they were."""
    extra = ["env.episode_s=25"]
    full = Trainer(tiny_cfg(agent, episodes=4, extra=extra), tmp_path / "full")
    full.run()
    half = Trainer(tiny_cfg(agent, episodes=2, extra=extra), tmp_path / "half")
    half.run()
    assert half.progress.frames == 60 and torch.equal(half.base_env.steps, torch.tensor([5, 5]))
    resumed = Trainer(tiny_cfg(agent, episodes=4, extra=extra), tmp_path / "half")
    resumed.load(tmp_path / "half" / "checkpoints" / "last.pt")
    resumed.run()
    a, b = params(full), params(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [r["return"] for r in full.progress.episode_rows] == [r["return"] for r in resumed.progress.episode_rows]


def test_a_checkpoint_from_before_an_episode_metric_resumes_with_it_from_zero(tmp_path):
    """Older code's mid-episode checkpoint lacks ("episode", "depth_ref_limited") in its env state and
    in-flight step: the resumed run warns, starts that metric at zero and continues exactly."""
    from oceandiv.training.checkpoint import save_checkpoint

    extra = ["env.episode_s=25"]
    full = Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path / "full")
    full.run()
    half = Trainer(tiny_cfg("td3", episodes=2, extra=extra), tmp_path / "half")
    half.run()
    path = tmp_path / "half" / "checkpoints" / "last.pt"
    data = load_checkpoint(path)
    del data["carrier"]["episode", "depth_ref_limited"]
    del data["env"]["metrics", "depth_ref_limited"]
    for row in data["progress"]["episode_rows"]:  # its finished episodes had no such column
        del row["depth_ref_limited"]
    save_checkpoint(path, data)
    resumed = Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path / "half")
    resumed.load(path)
    with pytest.warns(UserWarning, match=r"in-flight step lacks \[\('episode', 'depth_ref_limited'\)\] \(written by older code\)"):
        resumed.run()
    assert [r["return"] for r in full.progress.episode_rows] == [r["return"] for r in resumed.progress.episode_rows]
    # the training curves (recipes/train.py, reproduce's runs) keep every column, empty where a row lacks it
    from oceandiv.experiments.io import read_csv, write_csv

    rows = read_csv(write_csv(resumed.progress.episode_rows, tmp_path / "training_curves.csv"))
    assert [r["depth_ref_limited"] is None for r in rows] == [True, True, False, False]


TRACKING = ["env=tracking", "env.n_envs=2", "env.episode_steps=25", "sea_state=ves", "controller=pid",
            "train.warmup_frames=20", "train.steps_per_batch=10", "train.checkpoint_every=2", "train.buffer_size=2000",
            "train.progress=false", "device=cpu", "eval.episodes=0", "agent.batch_size=16"]


@pytest.mark.parametrize("agent", ["td3", "diffusion_td3"])
def test_a_tracking_run_resumed_mid_episode_continues_exactly(agent, tmp_path):
    """The tracking env snapshots its state too: a resume 5 steps into the second episodes is exact."""
    def cfg(episodes):
        return compose_config([f"agent={agent}", f"train.episodes={episodes}", *TRACKING,
                               *(TINY_DIFFUSION if agent == "diffusion_td3" else [])])

    full = Trainer(cfg(4), tmp_path / "full")
    full.run()
    half = Trainer(cfg(2), tmp_path / "half")
    half.run()
    assert half.progress.frames == 60 and torch.equal(half.base_env.steps, torch.tensor([5, 5]))
    resumed = Trainer(cfg(4), tmp_path / "half")
    resumed.load(tmp_path / "half" / "checkpoints" / "last.pt")
    resumed.run()
    a, b = params(full), params(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [r["return"] for r in full.progress.episode_rows] == [r["return"] for r in resumed.progress.episode_rows]


def test_an_env_without_snapshot_resumes_from_new_episodes_and_still_runs_all_of_them(tmp_path, monkeypatch):
    """Without env state the checkpoint keeps no in-flight step: the resumed run starts new
    episodes, does not add the old partial returns to them, and runs to train.episodes (the frames of
    the episodes cut short are not counted against it)."""
    from oceandiv.envs.snapshot import SnapshotMixin

    monkeypatch.delattr(SnapshotMixin, "snapshot")
    cfg = lambda episodes: compose_config(["agent=td3", f"train.episodes={episodes}", *TRACKING])
    half = Trainer(cfg(2), tmp_path)
    half.run()
    ck = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ck["env"] is None and ck["carrier"] is None and half.progress.frames == 60
    resumed = Trainer(cfg(4), tmp_path)
    resumed.load(tmp_path / "checkpoints" / "last.pt")
    p = resumed.run()
    # one more round of 25-step episodes for the 2 envs, 50 frames, in whole batches of 20 (the old
    # frame budget, 100 - 60 = 40, would have stopped 5 steps short of them)
    assert p.episodes == 4 and p.frames == 60 + 60
    # each new episode's return is 25 steps of reward in [-2, 0]: no 5-step remainder added on
    assert all(-2 * 25 <= r["return"] <= 0 for r in p.episode_rows[2:])


def test_a_float64_simulation_trains_float32_networks_through_a_cast(tmp_path):
    from torchrl.envs import check_env_specs

    tr = Trainer(tiny_cfg(episodes=4, extra=["env.dtype=float64"]), tmp_path)
    assert tr.base_env.sim_dtype == torch.float64
    check_env_specs(tr.env)
    assert tr.env.full_observation_spec["agents", "state"].dtype == torch.float32
    assert tr.env.full_action_spec["agents", "action"].dtype == torch.float32  # cast back for the simulator
    p = tr.run()
    assert p.updates > 0 and tr.buffer[:]["next", "agents", "reward"].dtype == torch.float32


def test_a_run_resumed_on_another_device_type_restarts_its_noise_streams_with_a_warning(tmp_path):
    """A CUDA run continued on CPU (or the reverse): its Philox generator states (16 bytes) do not
    fit CPU generators, so the diffusion streams restart from the seed and the frame count."""
    Trainer(tiny_cfg(episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    data = torch.load(ckpt, weights_only=False)
    assert data["rng"]["device_type"] == "cpu"
    data["rng"].update(device_type="cuda", diffusion_actor=torch.zeros(16, dtype=torch.uint8),
                       selector=torch.zeros(16, dtype=torch.uint8), diffusion_loss=torch.zeros(16, dtype=torch.uint8))
    torch.save(data, ckpt)
    runs = []
    for _ in range(2):
        tr = Trainer(tiny_cfg(episodes=4), tmp_path)
        tr.load(ckpt)
        with pytest.warns(UserWarning, match=r"are cuda generator states and this run is on cpu; they restart "
                                             r"from seed 0 at frame 40"):
            tr.run()
        runs.append(params(tr))
        torch.save(data, ckpt)  # the same checkpoint again: the restart is deterministic
    assert runs[0].keys() == runs[1].keys() and all(torch.equal(runs[0][k], runs[1][k]) for k in runs[0])
    # a checkpoint from before the key: a CUDA run is told by its CUDA generator states
    del data["rng"]["device_type"]
    data["rng"]["cuda"] = [torch.zeros(16, dtype=torch.uint8)]
    torch.save(data, ckpt)
    tr = Trainer(tiny_cfg(episodes=4), tmp_path)
    tr.load(ckpt)
    with pytest.warns(UserWarning, match="are cuda generator states"):
        tr.run()
    # TD3 has no diffusion streams, but on CUDA its replay sampling and noise are device streams too
    Trainer(tiny_cfg("td3", episodes=2), tmp_path / "td3").run()
    ckpt = tmp_path / "td3" / "checkpoints" / "last.pt"
    data = torch.load(ckpt, weights_only=False)
    data["rng"]["device_type"] = "cuda"
    torch.save(data, ckpt)
    tr = Trainer(tiny_cfg("td3", episodes=4), tmp_path / "td3")
    tr.load(ckpt)
    with pytest.warns(UserWarning, match="are cuda generator states and this run is on cpu"):
        tr.run()


def test_non_finite_loss_stops_with_the_tensor_named_and_keeps_the_checkpoint(tmp_path, monkeypatch):
    import oceandiv.training.loop as loop

    made = []

    def recording_collector(*args, **kwargs):
        made.append(make(*args, **kwargs))
        return made[-1]

    make = loop.make_collector
    monkeypatch.setattr(loop, "make_collector", recording_collector)
    tr = Trainer(tiny_cfg("td3", episodes=4, extra=["agent.batch_size=16"]), tmp_path)
    tr.checkpoint()
    good = tmp_path / "checkpoints" / "last.pt"
    stamp = good.stat().st_mtime_ns
    with torch.no_grad():
        for p in tr.agent.td3_loss.qvalue_network_params.values(True, True):
            p.fill_(float("nan"))
    with pytest.raises(NonFiniteError, match=r"loss_qvalue.*non-finite parameters \['td3_loss\.qvalue_network_params"):
        tr.run()
    assert good.stat().st_mtime_ns == stamp  # the last good checkpoint was not overwritten
    load_checkpoint(good)
    assert len(made) == 1 and made[0].closed  # the stop released the collector (worker processes too)


def test_checkpoints_are_written_every_n_episodes_and_atomically(tmp_path, monkeypatch):
    import oceandiv.training.checkpoint as checkpoint_module

    tr = Trainer(tiny_cfg("td3", episodes=6), tmp_path)  # train.checkpoint_every=2; 2 envs finish in pairs
    at, write = [], tr.checkpoint
    monkeypatch.setattr(tr, "checkpoint", lambda *a, **k: (at.append(tr.progress.episodes), write(*a, **k))[1])
    tr.run()
    assert at == [2, 4, 6, 6]  # during the run, then the final one
    last = tmp_path / "checkpoints" / "last.pt"
    before = last.read_bytes()

    def dies_mid_write(obj, f):
        f.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint_module.torch, "save", dies_mid_write)
    with pytest.raises(OSError, match="disk full"):
        write()
    assert last.read_bytes() == before and load_checkpoint(last)["progress"]["episodes"] == 6
    assert sorted(p.name for p in last.parent.iterdir()) == ["last.pt"]  # no partial file left behind


def test_a_checkpoint_without_the_buffer_resumes_with_an_empty_one_and_refills_it(tmp_path):
    """train.checkpoint_buffer=false: small checkpoints; the resumed run starts from an empty
    replay buffer, collects again, and updates once it holds a batch (not an exact resume)."""
    extra = ["train.checkpoint_buffer=false"]
    half = Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path)
    half.run()
    ck = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ck["buffer"] is None and ck["progress"]["frames"] == 80
    resumed = Trainer(tiny_cfg("td3", episodes=6, extra=extra), tmp_path)
    with pytest.warns(UserWarning, match=r"train.checkpoint_buffer=false: the run continues from an empty replay "
                                         r"buffer \(the 80 frames collected before are not in it\)"):
        resumed.load(tmp_path / "checkpoints" / "last.pt")
    assert len(resumed.buffer) == 0
    updates = resumed.progress.updates
    resumed.run()
    assert len(resumed.buffer) == 40  # only the 40 frames collected after the resume
    assert resumed.progress.updates == updates + 40  # 1 per frame: the 16-row batch is there from the first batch


def test_bad_checkpoint_files_are_rejected_clearly(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint file"):
        load_checkpoint(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not an oceandiv checkpoint"):
        load_checkpoint(other)


def test_resume_with_another_agent_is_rejected(tmp_path):
    tr = Trainer(tiny_cfg("td3", episodes=2), tmp_path)
    tr.run()
    other = Trainer(tiny_cfg("diffusion_td3", episodes=2), tmp_path / "b")
    # not match="agent": pytest's tmp_path (test_resume_with_another_agent0) holds the word
    with pytest.raises(ValueError, match=r"is a run of another config \(differs at \[.*'agent"):
        other.load(tmp_path / "checkpoints" / "last.pt")


def test_resume_config_keeps_the_run_and_takes_only_what_may_change(tmp_path):
    from oceandiv.training.loop import resume_config

    Trainer(tiny_cfg("td3", episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    saved = load_checkpoint(ckpt)["config"]
    requested = compose_config(["agent=td3", "train.episodes=6", "logger=tensorboard", "sea_state=ideal"])
    out = resume_config(ckpt, requested, [f"resume={ckpt}", "train.episodes=6", "logger=tensorboard",
                                          "sea_state=ideal"])  # the run's own sea repeated: fine
    assert out["train"]["episodes"] == 6 and out["logger"] == requested["logger"]
    assert {k: v for k, v in out.items() if k not in ("train", "logger")} == \
        {k: v for k, v in saved.items() if k not in ("train", "logger")}
    assert out["train"] == {**saved["train"], "episodes": 6}  # not the defaults of the bare command line
    dropped = resume_config(ckpt, compose_config(["~train.progress"]), ["~train.progress"])
    assert "progress" not in dropped["train"] and dropped["train"]["episodes"] == saved["train"]["episodes"]
    moved = resume_config(ckpt, compose_config(["collector=process", "device=cpu"]), ["collector=process", "device=cpu"])
    assert moved["collector"]["backend"] == "process" and moved["device"] == "cpu"
    with pytest.raises(ValueError, match=r"'seed=3' changes \['seed'\]"):
        resume_config(ckpt, compose_config(["seed=3"]), ["seed=3"])
    with pytest.raises(ValueError, match=r"'experiment=demo' changes \[.*env.n_envs"):
        resume_config(ckpt, compose_config(["experiment=demo"]), ["experiment=demo"])
    other = Trainer(tiny_cfg("td3", episodes=2, extra=["sea_state=es"]), tmp_path / "b")
    with pytest.raises(ValueError, match=r"another config \(differs at \['sea_state"):
        other.load(ckpt)


@pytest.mark.parametrize("override, message", [
    ("+train.checkpoint_evry=5", r"train.checkpoint_evry: Key 'checkpoint_evry' not in"),
    ("+agent.diffusion.n_candiates=10", r"agent.diffusion.n_candiates: Key 'n_candiates' not in"),  # via make_agent
    ("collector=process", r"train.episodes=3 must be >= env.n_envs=2 x collector.num_workers=2"),
    ("train.episodes=2.5", r"train.episodes: Value '2.5' of type 'float' could not be converted"),
    ("eval.seeds=0", r"eval.seeds must be an integer >= 1, got 0"),
    ("eval.record=2", r"eval.record must be true or false, got 2"),  # OmegaConf would read it as true
    ("train.progress=yes", r"train.progress must be true or false, got 'yes'"),
    ("+eval.sedes=3", r"eval.sedes: Key 'sedes' not in"),
    ("seed=1.5", r"seed must be an integer >= 0, got 1.5"),  # int() made it seed 1
    ("seed=abc", r"seed must be an integer >= 0, got 'abc'"),
    ("seed=true", r"seed must be an integer >= 0, got True"),
    # its evaluation envs are seeded seed + 10000, which must fit int64 too
    ("seed=9223372036854775800", r"seed must be <= 9223372036854765807, got 9223372036854775800"),
    ("threads=1.5", r"threads must be an integer >= 0, got 1.5"),
    ("+collector.num_workers=3", r"collector.num_workers applies to collector=process or collector=ray, not to "
                                 r"collector=local"),
])
def test_bad_train_and_eval_keys_are_refused_before_training(override, message, tmp_path):
    extra = [override, "collector.num_workers=2", "train.episodes=3"] if override.startswith("collector") else [override]
    with pytest.raises(ValueError, match=message):
        Trainer(tiny_cfg("td3", extra=extra), tmp_path)


def test_episodes_are_rounded_up_to_whole_rounds_of_the_envs_with_a_warning(tmp_path):
    """2 envs side by side finish episodes in pairs: 3 asked for would have finished 2."""
    with pytest.warns(UserWarning, match=r"train.episodes=3 is not a multiple of the 2 envs collecting side by "
                                         r"side \(env.n_envs=2\): training 4 episodes"):
        tr = Trainer(tiny_cfg("td3", episodes=3), tmp_path)
    assert (tr.episodes, tr.total_frames) == (4, 4 * 20)
    assert tr.run().episodes == 4


def test_whole_floats_are_integers_and_fractions_are_refused(tmp_path):
    tr = Trainer(tiny_cfg("td3", extra=["train.buffer_size=2e3"]), tmp_path)
    assert tr.settings.buffer_size == 2000 and isinstance(tr.settings.buffer_size, int)


def test_training_refuses_action_chunks_it_cannot_store(tmp_path):
    with pytest.raises(ValueError, match="agent.diffusion.horizon must be 1, got 4"):
        Trainer(tiny_cfg(extra=["agent.diffusion.horizon=4"]), tmp_path)
    with pytest.raises(ValueError, match="train.episodes=1 must be >= env.n_envs=2"):
        Trainer(tiny_cfg("td3", episodes=1), tmp_path)


@pytest.mark.parametrize("extra, message", [
    (["train.warmup_frames=81"], r"train.warmup_frames=81 exceeds the run's 80 frames \(4 episodes x 20 steps"),
    (["train.buffer_size=63", "agent.batch_size=64"], r"train.buffer_size=63 is smaller than agent.batch_size=64"),
    (["agent.batch_size=81"], r"agent.batch_size=81 exceeds the run's 80 frames"),
])
def test_a_run_that_could_never_update_is_refused_before_training(extra, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path)
    # the same budget without learning asked for is a collection run
    Trainer(tiny_cfg("td3", episodes=4, extra=[*extra, "train.updates_per_step=0"]), tmp_path)


def test_a_run_at_the_limits_of_its_budget_still_updates(tmp_path):
    edge = Trainer(tiny_cfg("td3", episodes=4, extra=["train.warmup_frames=80", "train.buffer_size=64",
                                                      "agent.batch_size=64"]), tmp_path)
    assert edge.run().updates == 20  # the last batch reaches the warm-up: its 2 envs x 10 frames at 1 per frame


@pytest.mark.parametrize("key, value", [("episodes", 0), ("updates_per_step", -1.0), ("steps_per_batch", 0)])
def test_bad_train_settings_name_the_key(key, value, tmp_path):
    cfg = tiny_cfg("td3")
    cfg["train"][key] = value
    with pytest.raises(ValueError, match=f"train.{key}"):
        Trainer(cfg, tmp_path)


def test_checkpoint_refuses_non_finite_parameters(tmp_path):
    tr = Trainer(tiny_cfg("td3", episodes=2), tmp_path)
    with torch.no_grad():
        next(iter(tr.agent.td3_loss.actor_network_params.values(True, True))).fill_(float("inf"))
    with pytest.raises(NonFiniteError, match="actor_network_params"):
        tr.checkpoint()
    assert not (tmp_path / "checkpoints" / "last.pt").exists()


def test_checkpointed_buffer_holds_only_filled_rows_and_round_trips():
    from tensordict import TensorDict

    from oceandiv.training.builders import make_replay_buffer
    from oceandiv.training.checkpoint import CheckpointError, buffer_state, load_buffer_state

    rb = make_replay_buffer(100_000)
    rb.extend(TensorDict({"a": torch.randn(10, 3), ("agents", "b"): torch.randn(10, 2, 4)}, [10]))
    state = buffer_state(rb)
    assert all(v.shape[0] == 10 for v in state["_storage"]["_storage"].values())
    back = make_replay_buffer(100_000)
    load_buffer_state(back, state)
    assert len(back) == 10 and back.storage._storage.batch_size == (100_000,)
    assert torch.equal(back.storage[:10]["agents", "b"], rb.storage[:10]["agents", "b"])
    new = TensorDict({"a": torch.randn(3, 3), ("agents", "b"): torch.randn(3, 2, 4)}, [3])
    rb.extend(new)
    back.extend(new)  # the writer continues at the same cursor
    assert torch.equal(back.storage[:13]["a"], rb.storage[:13]["a"])
    with pytest.raises(CheckpointError, match="capacity 100000"):
        load_buffer_state(make_replay_buffer(500), state)


@pytest.mark.parametrize("target", ["replay", "q_improved", "q_weighted", "q_best"])
def test_every_diffusion_target_trains_from_the_config(target, tmp_path):
    tr = Trainer(tiny_cfg(extra=[f"agent.diffusion.target={target}"]), tmp_path)
    assert tr.agent.diffusion_loss.target == target
    before = params(tr)
    tr.run()
    after = params(tr)
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("diff."))


def test_resume_without_in_flight_step_restarts_the_running_returns(tmp_path):
    # A checkpoint from collector=ray holds no in-flight step (carrier); resumed locally, the
    # collector's episodes start from its own reset and must not inherit the old running returns.
    from oceandiv.training.checkpoint import save_checkpoint
    Trainer(tiny_cfg("td3", episodes=4), tmp_path).run()
    path = tmp_path / "checkpoints" / "last.pt"
    data = load_checkpoint(path)
    data["config"]["collector"] = {**data["config"]["collector"], "backend": "ray"}
    data["carrier"] = data["env"] = None  # as collector=ray writes it
    data["progress"]["returns"] = [1.0e6, 1.0e6]
    save_checkpoint(path, data)
    resumed = Trainer(tiny_cfg("td3", episodes=6), tmp_path)
    resumed.load(path)
    resumed.run()
    after = [r["return"] for r in resumed.progress.episode_rows[4:]]
    assert len(after) == 2 and all(abs(r) < 1.0e5 for r in after), after


def test_time_hidden_comes_from_the_config_and_older_configs_keep_their_width(tmp_path):
    def width(cfg):
        return Trainer(cfg, tmp_path / str(len(list(tmp_path.iterdir())))).agent.diffusion_actor.denoiser.net \
            .time_encoder[1].out_features

    assert width(tiny_cfg(extra=["agent.diffusion.time_hidden=24"])) == 24
    old = tiny_cfg()
    del old["agent"]["diffusion"]["time_hidden"]  # a checkpoint's config from before the key existed
    assert width(old) == 4 * 32  # Diffusion Policy's 4 x embed_dim, the width those runs trained with
    assert width(tiny_cfg(extra=["agent.diffusion.time_hidden=null"])) == 4 * 32  # null reads as missing


def test_configs_from_before_the_preconditioner_build_the_plain_unet(tmp_path):
    from oceandiv.modules.precondition import GaussianPriorDenoiser

    assert isinstance(Trainer(tiny_cfg(), tmp_path / "a").agent.diffusion_actor.denoiser, GaussianPriorDenoiser)
    old = tiny_cfg()
    del old["agent"]["diffusion"]["precondition"]  # a checkpoint's config from before f06370e
    assert not isinstance(Trainer(old, tmp_path / "b").agent.diffusion_actor.denoiser, GaussianPriorDenoiser)


def test_a_checkpoint_whose_parts_do_not_fit_names_the_file_and_the_part(tmp_path):
    tr = Trainer(tiny_cfg("td3", episodes=2), tmp_path)
    ckpt = tr.checkpoint()
    data = torch.load(ckpt, weights_only=False)
    first = next(iter(data["modules"]["td3_loss"]))
    bad = tmp_path / "checkpoints" / "bad.pt"
    for part, edit, message in [
        ("td3_loss", lambda d: d["modules"]["td3_loss"].pop(first), rf"module 'td3_loss' of '.*bad.pt' does not fit .*{first}"),
        ("td3_loss", lambda d: d["modules"].pop("td3_loss"), r"'.*bad.pt' lacks module 'td3_loss'"),
        ("critic", lambda d: d["optimizers"].pop("critic"), r"lacks optimizer 'critic'"),
        ("progress", lambda d: d["progress"].update(colour=1), r"entry 'progress' of .* does not fit .*colour"),
    ]:
        edited = torch.load(ckpt, weights_only=False)
        edit(edited)
        torch.save(edited, bad)
        with pytest.raises(CheckpointError, match=message):
            Trainer(tiny_cfg("td3", episodes=2), tmp_path / "other").load(bad)
    from oceandiv.training.evaluation import load_trained_agent
    load_trained_agent(bad, device="cpu")  # the last file's fault is in its progress, which evaluation never reads
    edited = torch.load(ckpt, weights_only=False)
    edited["modules"]["td3_loss"].pop(first)
    torch.save(edited, bad)
    with pytest.raises(CheckpointError, match=rf"module 'td3_loss' of '.*bad.pt' does not fit .*{first}"):
        load_trained_agent(bad, device="cpu")


def test_a_checkpoint_missing_or_garbling_a_part_is_refused_by_name(tmp_path):
    """Every part a resume reads is checked at load, naming the file and the part: a buffer, env
    state or in-flight step left out used to resume silently from an empty buffer or a reset env,
    and garbled parts failed with bare KeyErrors (some only inside run())."""
    Trainer(tiny_cfg("td3", episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    bad = tmp_path / "checkpoints" / "bad.pt"
    for edit, message in [
        (lambda d: d.pop("buffer"), r"'.*bad.pt' lacks entry 'buffer'"),
        (lambda d: d.update(buffer={"x": 1}), r"entry 'buffer' of '.*bad.pt' does not fit"),
        (lambda d: d["rng"].pop("torch"), r"entry 'rng' of '.*bad.pt' does not fit .*no generator state \['torch'\]"),
        (lambda d: d["rng"].update(torch=[1, 2]), r"entry 'rng' .* generator state 'torch' must be a uint8 tensor"),
        (lambda d: d["rng"].update(torch=torch.zeros(3, dtype=torch.uint8)), r"entry 'rng' of '.*bad.pt' does not fit"),
        (lambda d: d.update(config="hello"), r"'.*bad.pt' entry 'config' must be a mapping, got str"),
        (lambda d: d.update(modules=[1, 2]), r"'.*bad.pt' entry 'modules' must be a mapping, got list"),
        (lambda d: d.update(env=torch.zeros(2)), r"entry 'env' must be a TensorDict or None, got Tensor"),
        (lambda d: d.update(env=None), r"'.*bad.pt' lacks entry 'env'"),
        (lambda d: d.update(carrier=None), r"'.*bad.pt' lacks entry 'carrier'"),
        (lambda d: d["progress"].update(frames="40"),
         r"entry 'progress' of '.*bad.pt' does not fit .*progress.frames must be an integer >= 0, got '40'"),
    ]:
        edited = torch.load(ckpt, weights_only=False)
        edit(edited)
        torch.save(edited, bad)
        with pytest.raises(CheckpointError, match=message):
            Trainer(tiny_cfg("td3", episodes=4), tmp_path / "other").load(bad)


def test_an_evaluation_of_a_checkpoint_without_its_noise_scale_is_refused(tmp_path):
    """A diffusion run's proposal noise scale is part of its policy: evaluating with the initial
    one instead (what a missing entry did, silently) evaluates another policy."""
    from oceandiv.training.evaluation import load_trained_agent

    tr = Trainer(tiny_cfg(episodes=2), tmp_path)
    data = torch.load(tr.checkpoint(), weights_only=False)
    data.pop("noise_scale")
    torch.save(data, tmp_path / "checkpoints" / "bad.pt")
    with pytest.raises(CheckpointError, match=r"'.*bad.pt' lacks entry 'noise_scale'"):
        load_trained_agent(tmp_path / "checkpoints" / "bad.pt", device="cpu")


def test_non_finite_collected_data_is_refused_before_it_reaches_the_buffer(tmp_path):
    tr = Trainer(tiny_cfg("td3", episodes=2), tmp_path)
    tr.run()
    batch = tr.buffer[:4].clone()
    for k in ("done", "terminated"):  # the root flags a collector writes (the buffer keeps the group's)
        batch["next", k] = batch["next", "agents", k][:, 0].clone()
    reward = batch["next", "agents", "reward"]
    reward[1] = float("nan")
    stored = len(tr.buffer)
    with pytest.raises(NonFiniteError, match=r"non-finite \[\('next', 'agents', 'reward'\)\] in the batch collected after "
                                             r"frame 40; it was not stored \(last good checkpoint: .*last.pt\)"):
        tr.store(batch)
    assert len(tr.buffer) == stored


def test_episodes_cut_short_do_not_stretch_the_run_past_its_episode_count(tmp_path):
    """The frame budget is train.episodes full episodes: with every step a collision ending the
    episode (terminate_on_collision), it held 80 one-step episodes; the run stops at the batch that
    reaches the count."""
    tr = Trainer(tiny_cfg("td3", episodes=4, extra=["env.terminate_on_collision=true", "train.steps_per_batch=2"]),
                 tmp_path)
    # a collision at every step: AUVs in collision range from the start, which the config refuses
    object.__setattr__(tr.base_env.cfg, "collision_m", 1000.0)
    p = tr.run()
    assert p.episodes == 4 and p.frames == 4  # 2 envs x 2 steps: one batch of four one-step episodes


def test_a_resume_from_an_earlier_checkpoint_logs_each_step_once(tmp_path):
    """A run stopped past its last checkpoint logged steps the resume runs again; the CSV logger
    appends, so they were in its files twice (episode/return.csv: steps 0, 1, 2, 3, 2, 3)."""
    import shutil

    Trainer(tiny_cfg("td3", episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    shutil.copy(ckpt, tmp_path / "checkpoints" / "at2.pt")
    on = Trainer(tiny_cfg("td3", episodes=4), tmp_path)
    on.load(ckpt)
    on.run()  # episodes 2, 3 logged; then the run "stops" and resumes from episode 2
    again = Trainer(tiny_cfg("td3", episodes=4), tmp_path)
    again.load(tmp_path / "checkpoints" / "at2.pt")
    again.run()
    scalars = tmp_path / "train" / "scalars"
    steps = [int(ln.split(",")[0]) for ln in (scalars / "episode" / "return.csv").read_text().splitlines()]
    assert steps == [0, 1, 2, 3]
    frames = [int(ln.split(",")[0]) for ln in (scalars / "train" / "fps.csv").read_text().splitlines()]
    assert frames == sorted(set(frames)) and frames[-1] == again.progress.frames


def test_a_resumed_run_continues_in_the_directory_of_its_checkpoint(tmp_path):
    from oceandiv.training.checkpoint import run_dir_of

    assert run_dir_of(tmp_path / "run" / "checkpoints" / "last.pt") == (tmp_path / "run").resolve()
    with pytest.raises(CheckpointError, match=r"resume='.*copied.pt' is not inside a run's checkpoints/ directory"):
        run_dir_of(tmp_path / "copied.pt")


def test_fractional_updates_per_frame_carry_over_between_batches(tmp_path):
    """10 frames a batch at 0.25 updates per frame: 2.5 a batch, not round(2.5) = 2. Batches 2..8
    (from the 20-frame warm-up on) owe 7 x 2.5 = 17.5 updates: 17 taken, 0.5 carried."""
    cfg = tiny_cfg("td3", episodes=4, extra=["env.n_envs=1", "train.updates_per_step=0.25", "agent.batch_size=8"])
    p = Trainer(cfg, tmp_path).run()
    assert p.frames == 80 and p.updates == 17 and p.update_credit == pytest.approx(0.5)


def test_evaluation_of_a_diffusion_agent_repeats_exactly(tmp_path):
    """Its proposals are sampled in deterministic mode too, from noise restarted at the evaluation
    seed: two evaluations of one agent give the same rows (the greedy baseline too, on the very
    same episodes, which needs set_seed to replay the first episodes)."""
    from oceandiv.training.evaluation import evaluate_agent

    tr = Trainer(tiny_cfg("diffusion_td3", episodes=2), tmp_path)
    first = evaluate_agent(tr.agent, tr.cfg, episodes=1, seeds=2, seed=7)[1]
    tr.agent.diffusion_actor.propose(torch.zeros(1, tr.agent.diffusion_actor.denoiser.state_dim))  # move the stream on
    second = evaluate_agent(tr.agent, tr.cfg, episodes=1, seeds=2, seed=7)[1]
    assert first == second


def _returns_by_hand(running, reward, done, first):
    """Step-by-step reference for Trainer._episode_returns: ends in (env, step) order."""
    ends = []
    for e in range(reward.shape[0]):
        for t in range(reward.shape[1]):
            running[first + e] += float(reward[e, t].double().sum())
            if done[e, t]:
                ends.append(running[first + e])
                running[first + e] = 0.0
    return ends


@pytest.mark.parametrize("worker_rows", [[None] * 3, [slice(3, 6), slice(0, 3), slice(3, 6)]])
def test_episode_returns_are_summed_per_env_across_batches(worker_rows):
    from types import SimpleNamespace

    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(0)
    n_envs, steps, num_envs = 3, 12, 6
    fake = SimpleNamespace(keys=SimpleNamespace(reward="reward"), progress=SimpleNamespace(returns=[]))
    expected_running = [0.0] * num_envs
    for rows in worker_rows:  # later batches continue the episodes the earlier ones left open
        first = 0 if rows is None else rows.start
        reward = torch.randn(n_envs, steps, 2, 1, generator=gen)  # [env, step, auv, 1]
        done = torch.rand(n_envs, steps, 1, generator=gen) < 0.2
        done[0] = False  # one env with no end in a batch
        done[1, -1] = True  # one ending exactly at the batch's last step
        batch = TensorDict({"next": {"reward": reward, "done": done}}, batch_size=[n_envs, steps])
        got = Trainer._episode_returns(fake, batch, rows, num_envs)
        want = _returns_by_hand(expected_running, reward, done.squeeze(-1), first)
        assert len(got) == int(done.sum()) and got == pytest.approx(want, rel=1e-9, abs=1e-9)
        # the other worker's envs keep their running returns
        assert fake.progress.returns == pytest.approx(expected_running, rel=1e-9, abs=1e-9)
    assert fake.progress.returns[first] != 0.0  # the env that never ended kept accumulating


def test_resume_repeating_the_agent_group_may_differ_only_at_resumable_keys(tmp_path):
    # a diffusion run configured before agent.diffusion.compile existed, resumed with its own group
    from oceandiv.training.checkpoint import save_checkpoint
    from oceandiv.training.loop import resume_config

    Trainer(tiny_cfg("td3", episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    data = load_checkpoint(ckpt)
    data["config"] = tiny_cfg("diffusion_td3", episodes=2)
    del data["config"]["agent"]["diffusion"]["compile"]
    save_checkpoint(ckpt, data)
    requested = tiny_cfg("diffusion_td3", episodes=2)
    out = resume_config(ckpt, requested, ["agent=diffusion_td3"])
    assert "compile" not in out["agent"]["diffusion"]
    requested["agent"]["diffusion"]["compile"] = True
    out = resume_config(ckpt, requested, ["agent=diffusion_td3", "agent.diffusion.compile=true"])
    assert out["agent"]["diffusion"]["compile"] is True
    requested["agent"]["diffusion"]["n_steps"] = 7
    with pytest.raises(ValueError, match=r"'agent=diffusion_td3' changes \['agent.diffusion.n_steps'\]"):
        resume_config(ckpt, requested, ["agent=diffusion_td3"])


def test_resume_of_a_run_saved_before_a_conf_key_reads_its_absence_as_what_the_code_did(tmp_path):
    """A run saved before env.hold_when_stopped trained without the hold: pinning the key to false
    (what its absence means, ABSENT_MEANS) continues it; a group repeated without the pin would
    bring today's default (true) and is refused, saying which pin keeps the run as it was."""
    from oceandiv.training.checkpoint import save_checkpoint
    from oceandiv.training.loop import resume_config

    Trainer(tiny_cfg("td3", episodes=2), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    data = load_checkpoint(ckpt)
    del data["config"]["env"]["hold_when_stopped"]
    save_checkpoint(ckpt, data)
    pinned = tiny_cfg("td3", episodes=2, extra=["env.hold_when_stopped=false"])
    for overrides in (["env.hold_when_stopped=false"], ["env=data_collection", "env.hold_when_stopped=false"]):
        assert "hold_when_stopped" not in resume_config(ckpt, pinned, overrides)["env"]
    with pytest.raises(ValueError, match=r"'env=data_collection' changes \['env.hold_when_stopped'\].*"
                                         r"\['env.hold_when_stopped=false'\] keep what the run had"):
        resume_config(ckpt, tiny_cfg("td3", episodes=2), ["env=data_collection"])
    with pytest.raises(ValueError, match=r"'env.hold_when_stopped=true' changes \['env.hold_when_stopped'\]"):
        resume_config(ckpt, tiny_cfg("td3", episodes=2), ["env.hold_when_stopped=true"])


def test_logger_group_keys_are_checked_and_reach_the_backend(tmp_path, monkeypatch):
    import oceandiv.training.builders as builders

    assert type(builders.make_logger({"backend": "csv"}, str(tmp_path), "train")).__name__ == "CSVLogger"
    with pytest.raises(ValueError, match=r"unknown logger key\(s\) \['bogus'\] for logger.backend=csv"):
        builders.make_logger({"backend": "csv", "bogus": 1}, str(tmp_path), "train")
    with pytest.raises(ValueError, match=r"logger.backend must be one of \['csv', 'tensorboard', 'wandb'\], got 'mlflw'"):
        builders.make_logger({"backend": "mlflw"}, str(tmp_path), "train")
    calls = []
    monkeypatch.setattr(builders, "get_logger", lambda backend, **kw: calls.append((backend, kw)))
    wandb = compose_config(["logger=wandb"])["logger"]
    builders.make_logger(wandb, str(tmp_path), "train")  # offline and project must reach WandbLogger
    assert calls == [("wandb", {"logger_name": str(tmp_path), "experiment_name": "train",
                                "wandb_kwargs": {"offline": True, "project": "oceandiv"}})]

    def missing(*args, **kwargs):
        raise ImportError("torch.utils.tensorboard could not be imported")

    monkeypatch.setattr(builders, "get_logger", missing)
    with pytest.raises(ImportError, match=r"logger=tensorboard needs the tensorboard package.*pip install tensorboard"):
        builders.make_logger({"backend": "tensorboard"}, str(tmp_path), "train")


def test_each_batch_logs_the_losses_of_its_last_update(tmp_path, monkeypatch):
    """The losses stay on the device through a batch's updates and its last update's values are
    logged once, at the batch's frame count (a batch without updates logs the previous ones again)."""
    import csv

    returned = []
    update = Trainer._update

    def spy(self):
        out = update(self)
        returned.append((self.progress.frames, {k: float(v) for k, v in out.items()}))
        assert all(isinstance(v, torch.Tensor) and not v.requires_grad for v in out.values())
        return out

    monkeypatch.setattr(Trainer, "_update", spy)
    cfg = tiny_cfg("diffusion_td3", episodes=4, extra=["agent.policy_delay=2", "train.updates_per_step=0.3"])
    Trainer(cfg, tmp_path).run()
    last = {}
    for frames, out in returned:
        last[frames] = out  # later updates of a batch overwrite earlier ones
    for name in ("loss_qvalue", "loss_diffusion"):
        path = next(tmp_path.rglob(f"{name}.csv"))
        with path.open() as f:
            rows = [r for r in csv.reader(f) if r and r[0].lstrip("-").replace(".", "").isdigit()]
        logged = {int(float(r[0])): float(r[1]) for r in rows}
        assert logged, f"{path} holds no rows"
        assert {f: logged[f] for f in last} == pytest.approx({f: v[name] for f, v in last.items()}, rel=1e-6)


def test_update_credit_never_goes_below_zero_so_its_checkpoint_resumes():
    """10 frames a batch at 1/3 update per frame: the third batch's credit sums to 4 less a rounding
    (3.9999999999999996), 4 updates are due, and the carry was -4e-16, which a checkpoint's
    progress refuses (the run could not resume from its own checkpoint)."""
    from oceandiv.training.loop import Progress

    p = Progress()
    dues = [p.owe(10, 1 / 3) for _ in range(30)]
    assert dues[:3] == [3, 3, 4] and sum(dues) == 100
    assert p.update_credit >= 0.0
    Progress(**vars(p))  # what resuming reads back


def test_a_bad_history_length_is_refused_by_name_before_the_env_is_wrapped(tmp_path):
    with pytest.raises(ValueError, match="agent.history_length"):
        Trainer(tiny_cfg("td3", extra=["agent.history_length=abc"]), tmp_path)


def test_a_resumed_run_logs_the_losses_an_uninterrupted_one_does_when_updates_skip_batches(tmp_path):
    """At 0.5 updates a batch, a batch without an update logs the last update's losses again; after
    a resume it logged nothing until the next update, so the resumed run's loss curves had gaps."""
    extra = ["train.updates_per_step=0.025"]  # 20 frames a batch: an update every other batch
    Trainer(tiny_cfg("td3", episodes=8, extra=extra), tmp_path / "full").run()
    Trainer(tiny_cfg("td3", episodes=4, extra=extra), tmp_path / "half").run()
    resumed = Trainer(tiny_cfg("td3", episodes=8, extra=extra), tmp_path / "half")
    resumed.load(tmp_path / "half" / "checkpoints" / "last.pt")
    resumed.run()
    for name in ("loss_qvalue", "loss_actor"):
        full, half = ((tmp_path / d / "train" / "scalars" / "train" / f"{name}.csv").read_text().splitlines()
                      for d in ("full", "half"))
        assert half == full, name
        if name == "loss_qvalue":  # every update's (the actor's only on delayed ones)
            assert len(full) == 7  # batches 2-8 (batch 1 had no update yet)


def test_a_run_moved_to_another_gpu_continues_the_stream_of_the_gpu_it_drew_on():
    from oceandiv.training.loop import cuda_rng_restores

    states = [torch.tensor([0]), torch.tensor([1])]  # get_rng_state_all() of a run on cuda:0
    assert cuda_rng_restores(states, 0, 1, 2) == [(0, states[0]), (1, states[0])]
    assert cuda_rng_restores(states, 0, 0, 2) == [(0, states[0]), (1, states[1])]
    assert cuda_rng_restores(states, 1, 0, 1) == [(0, states[1])]  # from cuda:1 onto a one-GPU machine
    assert cuda_rng_restores(states, None, 1, 2) == [(0, states[0]), (1, states[1])]  # older checkpoints: by position


def test_a_fresh_run_refuses_a_directory_holding_a_run_and_clears_a_stopped_attempts_logs(tmp_path):
    """Two runs started into one directory (the demo's fixed folder, or the same second's default)
    overwrote one checkpoint and appended to one set of CSV logs."""
    Trainer(tiny_cfg("td3", episodes=2), tmp_path / "a").run()
    with pytest.raises(ValueError, match=r"already holds a run \(.*last.pt\): continue it with resume="):
        Trainer(tiny_cfg("td3", episodes=2), tmp_path / "a").run()
    stale = tmp_path / "b" / "train" / "scalars" / "episode" / "return.csv"
    stale.parent.mkdir(parents=True)
    stale.write_text("0,1.0\n1,2.0\n2,3.0\n")  # an attempt that stopped before its first checkpoint
    with pytest.warns(UserWarning, match="stopped before its first checkpoint .*cleared"):
        Trainer(tiny_cfg("td3", episodes=2), tmp_path / "b").run()
    assert [ln.split(",")[0] for ln in stale.read_text().splitlines()] == ["0", "1"]  # this run's 2 episodes only


def test_td3_exploration_settings_on_a_diffusion_run_are_said_to_do_nothing(tmp_path):
    import warnings

    with pytest.warns(UserWarning, match=r"agent.exploration_sigma=0.9: TD3's Gaussian exploration, which "
                                         r"diffusion_td3 does not use"):
        Trainer(tiny_cfg("diffusion_td3", extra=["agent.exploration_sigma=0.9"]), tmp_path / "d")
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*TD3's Gaussian exploration")
        Trainer(tiny_cfg("td3", extra=["agent.exploration_sigma=0.9"]), tmp_path / "t")  # TD3's own: used
        Trainer(tiny_cfg("diffusion_td3"), tmp_path / "d2")  # the inherited defaults: nothing to say


def test_a_misspelt_top_level_key_is_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"unknown top-level config key\(s\) \['trian'\] \(a typo\?"):
        Trainer(tiny_cfg("td3", extra=["++trian.episodes=3"]), tmp_path)


def test_a_checkpoint_from_before_progress_owe_with_a_credit_a_rounding_below_zero_resumes():
    from oceandiv.training.loop import Progress

    assert Progress(update_credit=-4e-16).update_credit == 0.0
    with pytest.raises(TypeError, match="progress.update_credit must be a finite number >= 0, got -0.5"):
        Progress(update_credit=-0.5)


def test_check_run_config_builds_the_run_without_touching_global_state():
    from oceandiv.training.loop import check_run_config

    torch.manual_seed(123)
    rng, threads = torch.get_rng_state(), torch.get_num_threads()
    check_run_config(tiny_cfg(), "run x")  # builds on the CPU: networks initialised, torch seeded
    assert torch.equal(torch.get_rng_state(), rng) and torch.get_num_threads() == threads
    with pytest.raises(ValueError, match=r"^run x: train.updates_per_step must be"):
        check_run_config({**tiny_cfg(), "train": {**tiny_cfg()["train"], "updates_per_step": -1}}, "run x")
    assert torch.equal(torch.get_rng_state(), rng)
