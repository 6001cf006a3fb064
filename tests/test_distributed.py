"""Scale-out: collector=process (TorchRL multiprocess collectors), collector=ray (TorchRL
RayCollector), the Hydra launcher configs, the optional extra.

The tests marked ``distributed`` need the ``distributed`` extra (ray, hydra-ray-launcher,
hydra-submitit-launcher, submitit) and are skipped without it; ``.ci/run`` installs it. The others
check what must hold without the extra: config validation, the install hint and the worker
processes of collector=process.
"""

import dataclasses
import os
import signal
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict

from oceandiv.config import CONF_DIR, compose_config
from oceandiv.training import distributed
from oceandiv.training.builders import keys_for, make_agent, make_collector, make_env, make_transformed_env
from oceandiv.training.checkpoint import load_checkpoint
from oceandiv.training.distributed import POLICY_VERSION_KEY, WORKER_KEY, CollectorWorkerError, collector_settings
from oceandiv.rng import RESUME_ENV_STRIDE
from oceandiv.training.loop import Trainer

ROOT = CONF_DIR.parent
TINY = ["sea_state=ideal", "env.episode_s=20", "env.n_envs=2", "train.warmup_frames=20",
        "train.steps_per_batch=10", "train.checkpoint_every=4", "train.buffer_size=2000", "train.progress=false",
        "device=cpu", "eval.episodes=0", "++agent.diffusion.n_steps=3", "++agent.diffusion.channels=[16,32]",
        "++agent.diffusion.embed_dim=32"]


def tiny_cfg(agent="diffusion_td3", episodes=8, collector="ray", extra=()):
    over = [f"agent={agent}", f"train.episodes={episodes}", f"collector={collector}", *TINY, *extra]
    return compose_config(over)


def _env_and_agent(cfg):
    env = make_env(cfg)
    keys = keys_for(env)
    agent = make_agent(cfg["agent"], make_transformed_env(env, int(cfg["agent"]["history_length"]), keys), keys)
    return env, agent


# ------------------------------------------------------------------ without the extra
def test_a_collector_group_given_by_its_backend_alone_gets_that_backends_defaults():
    """collector.backend=process (or a key removed with ~) took the dataclass's 2 synchronous workers,
    where collector=process gives 1 that overlaps the updates: each backend's defaults are its yaml's."""
    from oceandiv.training.distributed import BACKEND_DEFAULTS, BACKENDS

    for backend, defaults in BACKEND_DEFAULTS.items():
        composed = tiny_cfg(collector=backend)["collector"]
        assert {k: composed[k] for k in defaults} == defaults, backend  # the yaml says the same
        s = collector_settings({"collector": {"backend": backend}})
        assert {k: getattr(s, k) for k in defaults} == defaults, backend
    assert collector_settings({"collector": {"backend": "process", "sync": True}}).sync is True  # given wins
    assert set(BACKEND_DEFAULTS) | {"local"} == set(BACKENDS)  # local takes no worker settings


def test_collector_group_defaults_to_local_and_validates_its_keys():
    assert collector_settings(tiny_cfg(collector="local")).backend == "local"
    assert collector_settings({}).backend == "local"  # configs without the group (older checkpoints)
    s = collector_settings(tiny_cfg(extra=["collector.num_workers=3", "collector.address=auto"]))
    assert (s.backend, s.num_workers, s.address) == ("ray", 3, "auto")
    assert s.ray_init_config()["address"] == "auto" and "num_cpus" not in s.ray_init_config()
    assert collector_settings(tiny_cfg()).ray_init_config()["num_cpus"] == 2
    # null address: a new local instance ("local"), not whatever RAY_ADDRESS or `ray start` left up
    assert collector_settings(tiny_cfg()).ray_init_config()["address"] == "local"
    s = collector_settings(tiny_cfg(collector="process"))
    assert (s.backend, s.num_workers, s.sync) == ("process", 1, False)
    for over, key in [("collector.num_workers=0", "num_workers"), ("+collector.bogus=1", "bogus"),
                      ("collector.cpus_per_worker=-1", "cpus_per_worker"), ("collector.backend=mpi", "backend"),
                      ("collector.device=tpu", "device"), ("collector.num_workers=abc", "num_workers"),
                      ("+collector.init_kwargs.address=x", "init_kwargs"), ("collector.sync=maybe", "sync"),
                      ("collector.device=cudafoo", "device"), ("collector.device=cuda:1", "device")]:
        with pytest.raises(ValueError, match=rf"^collector\.{key}\b"):  # anchored: errors list the allowed keys
            collector_settings(tiny_cfg(extra=[over]))
    # Ray-only settings given to worker processes on this machine would be ignored: refused by name
    with pytest.raises(ValueError, match=r"^collector.cpus_per_worker applies to collector=ray only, not to collector="
                                         r"process .*got \['cpus_per_worker', 'num_cpus'\]"):
        collector_settings(tiny_cfg(collector="process", extra=["+collector.num_cpus=2",
                                                                "+collector.cpus_per_worker=2"]))
    assert collector_settings(tiny_cfg(collector="process", extra=["+collector.num_cpus=null"])).backend == "process"
    if not torch.cuda.is_available():  # local worker processes need the GPU here; Ray workers may have one
        with pytest.raises(ValueError, match=r"collector.device='cuda' but CUDA is not available .* allowed here: cpu"):
            collector_settings(tiny_cfg(collector="process", extra=["collector.device=cuda"]))
        assert collector_settings(tiny_cfg(extra=["collector.device=cuda", "collector.gpus_per_worker=0.5"])).device == "cuda"
    with pytest.raises(ValueError, match=r"collector.device='cuda' with collector=ray needs collector.gpus_per_worker > 0"):
        collector_settings(tiny_cfg(extra=["collector.device=cuda"]))


def test_collector_ray_without_ray_names_the_extra(monkeypatch):
    cfg = tiny_cfg()
    env, agent = _env_and_agent(cfg)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(ImportError, match=r"collector=ray needs Ray.*pip install -e '\.\[distributed\]'"):
        make_collector(env, agent.policy, 20, 40, cfg=cfg)


def test_synced_policy_holds_every_tensor_the_diffusion_policy_reads():
    cfg = tiny_cfg(extra=["++agent.diffusion.include_actor=true"])
    _, agent = _env_and_agent(cfg)
    synced = distributed.SyncedPolicy(agent.policy)
    names = [n for n, _ in synced.named_parameters()]
    # the selection critics (TD3 loss parameters) and the TD3 actor are not submodules of the policy
    critic = agent.td3_loss.qvalue_network_params
    held = {p.data_ptr() for p in synced.parameters()}
    assert all(p.data_ptr() in held for p in critic.values(True, True))
    assert all(p.data_ptr() in held for p in agent.td3_loss.actor_network_params.values(True, True))
    assert any(n.startswith("policy.") for n in names)
    sent = [t.data_ptr() for t in TensorDict.from_module(synced).values(True, True)]
    assert len(sent) == len(set(sent))  # no tensor is sent twice
    agent.diffusion_actor.set_noise_scale(0.25)
    assert synced.advance() == 1 and float(synced.noise_scale) == 0.25
    # a worker's copy: the sent weights carry the scale, and its forward applies it to its own actor
    env, worker_agent = _env_and_agent(cfg)
    worker = distributed.SyncedPolicy(worker_agent.policy, worker=1)
    assert worker_agent.diffusion_actor.noise_scale != 0.25
    TensorDict.from_module(synced).to_module(worker)
    td = worker(make_transformed_env(env, int(cfg["agent"]["history_length"]), keys_for(env)).reset())
    assert worker_agent.diffusion_actor.noise_scale == 0.25
    assert int(td[distributed.POLICY_VERSION_KEY].unique()) == 1 and int(td[distributed.WORKER_KEY].unique()) == 1


def test_a_worker_copy_receives_the_annealed_td3_exploration_sigma():
    """The loop writes TD3's sigma in place (``fill_`` from the schedule), so the weights sent to a
    worker carry it and the worker's noise module draws with it."""
    cfg = tiny_cfg(agent="td3")
    env, agent = _env_and_agent(cfg)
    synced = distributed.SyncedPolicy(agent.policy)
    agent.exploration.sigma.fill_(agent.noise_schedule.value(150_000))
    assert agent.exploration.sigma.item() == pytest.approx(0.3 - 0.25 * 0.75, rel=1e-6)
    _, worker_agent = _env_and_agent(cfg)
    worker = distributed.SyncedPolicy(worker_agent.policy, worker=0)
    assert worker_agent.exploration.sigma.item() == pytest.approx(0.3)
    TensorDict.from_module(synced).to_module(worker)
    assert worker_agent.exploration.sigma.item() == agent.exploration.sigma.item()


def two_batches_with_a_sync_between(cfg):
    """Collect 2 batches of 2 workers x 2 envs x 10 steps and, between them, zero the critics (a
    learner update that only a weight sync carries to the workers); checks what every backend must
    show and returns the batches."""
    env, agent = _env_and_agent(cfg)
    collector = make_collector(env, agent.policy, 20, 80, cfg=cfg)
    assert collector.worker_first_envs == [0, 2]  # worker w: envs 2w, 2w + 1 of one 4-env batch
    ps = collector.worker_policy_seeds
    assert len(set(ps)) == 2 and int(cfg.get("seed", 0)) not in ps  # own noise, not the learner's
    batches = []
    for i, batch in enumerate(collector):
        batches.append(batch)
        if i == 0:
            with torch.no_grad():  # learner update: zero the critics (not submodules of the policy)
                for p in agent.td3_loss.qvalue_network_params.values(True, True):
                    p.zero_()
    collector.shutdown()
    assert len(batches) == 2 and all(tuple(b.batch_size) == (4, 10) for b in batches)
    # the version each frame was collected with: 1 before any update, 2 after the first sync
    assert [b[POLICY_VERSION_KEY].unique().tolist() for b in batches] == [[1], [2]]
    q0, q1 = (b["agents", "candidate_q"] for b in batches)
    assert q0.abs().sum() > 0 and q1.abs().sum() == 0  # the zeroed critics reached both workers
    # the two workers ran different envs (different seeds): their observations differ
    obs = batches[0]["agents", "observation"]
    assert not torch.equal(obs[0], obs[2])
    return batches


@pytest.fixture
def collections(monkeypatch):
    """Every RemoteCollection the code under test builds, in order."""
    made = []

    class Recording(distributed.RemoteCollection):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(distributed, "RemoteCollection", Recording)
    return made


def test_two_worker_processes_collect_and_receive_the_weights():
    cfg = tiny_cfg(collector="process", extra=["collector.num_workers=2", "collector.sync=true"])
    batches = two_batches_with_a_sync_between(cfg)
    assert batches[0][WORKER_KEY][:, 0].tolist() == [0, 0, 1, 1]  # worker-major rows


def test_workers_receive_a_copy_of_the_weights_not_the_live_tensors(monkeypatch):
    """A worker copies the weights in a thread of its own while the learner trains on: it must read
    a copy taken at the send, and the copy it may still be reading is not the next one written."""
    cfg = tiny_cfg(collector="process", extra=["collector.sync=true"])
    env, agent = _env_and_agent(cfg)
    collection = make_collector(env, agent.policy, 20, 40, cfg=cfg)
    sent = []
    send = collection.collector.update_policy_weights_
    monkeypatch.setattr(collection.collector, "update_policy_weights_", lambda w=None, **kw: (sent.append(w), send(w, **kw)))
    live = collection._weights
    try:
        for _ in range(3):
            collection.update_policy_weights_()
            assert (sent[-1] == live).all()  # the learner's weights at the send, version included
    finally:
        collection.shutdown()
    ptrs = [{t.data_ptr() for t in w.values(True, True)} for w in sent]
    assert not ptrs[0] & {t.data_ptr() for t in live.values(True, True)}
    assert ptrs[0] == ptrs[2] and not ptrs[0] & ptrs[1]  # two copies, used in turn
    assert all(t.device.type == "cpu" for t in sent[0].values(True, True))
    with torch.no_grad():
        for t in live.values(True, True):
            t.add_(1)
    assert not (sent[-1] == live).any()  # a later learner update does not reach the sent copy


def test_unsynchronised_workers_keep_their_episodes_apart(tmp_path):
    """collector.sync=false: every batch is one worker's, and which worker delivers next depends on
    the OS's scheduling, so the two workers' envs may complete different numbers of episodes. The
    returns of each worker's envs are accumulated separately: with the weights frozen
    (updates_per_step=0) every episode the unsynchronised run completes equals, one to one, an
    episode of the synchronised run (same seeds and weights; the diffusion noise scale, which decays
    with the learner's frame count, differs by ~1e-4 between the two, hence the tolerance)."""
    runs = {}
    for sync in ("true", "false"):
        cfg = tiny_cfg(episodes=8, collector="process", extra=[
            "collector.num_workers=2", f"collector.sync={sync}", "train.warmup_frames=80", "train.updates_per_step=0"])
        p = Trainer(cfg, tmp_path / sync).run()
        assert p.frames == 160 and p.updates == 0
        assert [r["episode"] for r in p.episode_rows] == list(range(p.episodes))
        assert all({"return", "sdr_mbps", "ssn", "ec_w"} <= set(r) for r in p.episode_rows)
        runs[sync] = p
    # 8 batches of 2 envs x 10 steps, 20-step episodes: 2 episodes per env when synchronised; 6 or 8
    # in all when the workers deliver 4 + 4, 5 + 3, ... batches
    assert runs["true"].episodes == 8 and runs["false"].episodes in (6, 8)
    unmatched = [r["return"] for r in runs["true"].episode_rows]
    assert max(unmatched) - min(unmatched) > 1.0  # distinct envs: a mix-up would show
    for ret in sorted(r["return"] for r in runs["false"].episode_rows):
        closest = min(unmatched, key=lambda u: abs(u - ret))
        assert closest == pytest.approx(ret, abs=1e-2)
        unmatched.remove(closest)
    learning = tiny_cfg(episodes=8, collector="process",
                        extra=["collector.num_workers=2", "collector.sync=false", "train.warmup_frames=80"])
    p = Trainer(learning, tmp_path / "learning").run()
    assert p.frames == 160 and p.updates == 100  # one per frame of every batch from frame 80 on (5 x 20)


def test_a_killed_worker_process_stops_the_run_with_a_resumable_checkpoint(tmp_path, collections):
    made = collections

    def kill_worker_1(row):
        if row["episode"] == 3:  # killed while the learner works on a batch (see _check_workers)
            proc = made[-1].collector.procs[1]
            os.kill(proc.pid, signal.SIGKILL)
            proc.join(timeout=30)

    cfg = tiny_cfg(agent="td3", episodes=8, collector="process",
                   extra=["collector.num_workers=2", "collector.sync=true"])
    tr = Trainer(cfg, tmp_path)
    with pytest.raises(CollectorWorkerError, match="process collection failed.*resume=") as e:
        tr.run(on_episode=kill_worker_1)
    ckpt = tmp_path / "checkpoints" / "last.pt"
    assert str(ckpt) in str(e.value)
    assert load_checkpoint(ckpt)["progress"]["episodes"] == 4
    resumed = Trainer(cfg, tmp_path)
    resumed.load(ckpt)
    p = resumed.run()
    assert p.episodes == 8 and p.frames == 160
    # the resumed workers play envs no earlier worker played (env index offset by frames x the stride),
    # with policy noise streams no earlier worker drew
    assert made[-1].worker_first_envs == [0 + 80 * RESUME_ENV_STRIDE, 2 + 80 * RESUME_ENV_STRIDE]
    assert not set(made[-1].worker_policy_seeds) & set(made[0].worker_policy_seeds)
    assert len(set(made[-1].worker_policy_seeds)) == 2


def test_a_worker_collected_run_continued_locally_plays_new_envs_and_noise(tmp_path, monkeypatch):
    """collector=local after collector=process: the learner's env and proposal streams never ran in the
    worker run, so from their fresh states the continued run replayed the run's first envs and noise."""
    Trainer(tiny_cfg(episodes=4, collector="process", extra=["collector.sync=true"]), tmp_path).run()
    ckpt = tmp_path / "checkpoints" / "last.pt"
    frames = load_checkpoint(ckpt)["progress"]["frames"]
    seen = {}
    restore = Trainer._restore_runtime

    def spy(self, collector):
        restore(self, collector)
        seen["sensors"] = self.base_env.sensor_pos.clone()
        seen["noise"] = self.agent.diffusion_actor.generator(self.device).get_state()

    monkeypatch.setattr(Trainer, "_restore_runtime", spy)
    local = tiny_cfg(episodes=6, collector="local")
    resumed = Trainer(local, tmp_path)
    resumed.load(ckpt)
    p = resumed.run()
    assert p.episodes == 6
    n = resumed.base_env.n_envs
    assert resumed.base_env.first_env == frames * RESUME_ENV_STRIDE
    first = make_env(local)  # the run's first envs, as a fresh run (or the workers' first episodes) plays them
    first.reset()
    new = make_env(local, first_env=frames * RESUME_ENV_STRIDE)
    new.reset()
    assert not torch.equal(seen["sensors"], first.sensor_pos) and torch.equal(seen["sensors"], new.sensor_pos)
    # the proposal stream is not where a fresh run's starts (the state the worker run left it in)
    fresh = Trainer(local, tmp_path / "fresh").agent.diffusion_actor.generator(torch.device("cpu")).get_state()
    assert not torch.equal(seen["noise"], fresh)


def test_launcher_configs_extend_the_plugin_configs():
    for name, base in [("oceandiv_slurm", "submitit_slurm"), ("oceandiv_local", "submitit_local"),
                       ("oceandiv_ray", "ray")]:
        text = (CONF_DIR / "hydra" / "launcher" / f"{name}.yaml").read_text()
        assert OmegaConf.create(text)["defaults"][0] == base


# ------------------------------------------------------------------ with the extra (Ray, submitit)
distributed_mark = pytest.mark.distributed


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray instance of 2 CPUs, shared by the tests of this module."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@distributed_mark
def test_launcher_configs_compose_against_the_installed_plugins():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        slurm = compose("config", overrides=["hydra/launcher=oceandiv_slurm"], return_hydra_config=True).hydra.launcher
        local = compose("config", overrides=["hydra/launcher=oceandiv_local"], return_hydra_config=True).hydra.launcher
        ray_l = compose("config", overrides=["hydra/launcher=oceandiv_ray"], return_hydra_config=True).hydra.launcher
    assert set(slurm) == {f.name for f in dataclasses.fields(SlurmQueueConf)} and slurm.timeout_min == 1440
    assert set(local) == {f.name for f in dataclasses.fields(LocalQueueConf)} and local.cpus_per_task == 1
    assert ray_l._target_.endswith("RayLauncher") and ray_l.ray.remote.num_cpus == 1
    # hydra-ray-launcher 1.2.2 does init.setdefault("object_store_memory", 78643200) before ray.init,
    # which refuses the key when it joins a running cluster (address=auto): the explicit null stays
    init = ray_l.ray.init
    init.setdefault("object_store_memory", 78643200)
    assert init.object_store_memory is None
    assert init.address == "local"  # a new instance, not one RAY_ADDRESS or `ray start` left up


@distributed_mark
def test_two_ray_workers_collect_and_receive_the_weights(ray_cluster):
    two_batches_with_a_sync_between(tiny_cfg())


@distributed_mark
def test_trainer_with_ray_workers_merges_them_into_one_run(ray_cluster, tmp_path):
    cfg = tiny_cfg(agent="td3", episodes=8)  # random warmup frames on the workers, then the policy
    tr = Trainer(cfg, tmp_path)
    p = tr.run()
    # 2 workers x 2 envs x 20-step episodes: 8 episodes = 160 frames in 4 batches of 40
    assert p.frames == 160 and p.episodes == 8 and p.updates > 0
    assert [r["episode"] for r in p.episode_rows] == list(range(8))
    assert all({"return", "sdr_mbps", "ssn", "ec_w"} <= set(r) for r in p.episode_rows)
    assert sorted(x.name for x in (tmp_path / "checkpoints").iterdir()) == ["last.pt"]
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["progress"]["episodes"] == 8
    logged = list(tmp_path.rglob("scalars/episode/return.csv"))
    assert len(logged) == 1, logged
    assert len(logged[0].read_text().strip().splitlines()) == 8  # one logger, every worker's episodes


@distributed_mark
def test_a_killed_worker_stops_the_run_with_a_resumable_checkpoint(ray_cluster, tmp_path, collections):
    ray = ray_cluster
    made = collections

    def kill_worker_1(row):
        if row["episode"] == 3:  # after the first 4 episodes (one per env) of 8
            actor = made[-1].collector.remote_collectors[1]
            pid = ray.get(actor.__ray_call__.remote(lambda self: os.getpid()))
            os.kill(pid, signal.SIGKILL)

    cfg = tiny_cfg(episodes=8)
    tr = Trainer(cfg, tmp_path)
    with pytest.raises(CollectorWorkerError, match="resume=") as e:
        tr.run(on_episode=kill_worker_1)
    ckpt = tmp_path / "checkpoints" / "last.pt"
    assert str(ckpt) in str(e.value)
    data = load_checkpoint(ckpt)
    assert data["progress"]["episodes"] == 4 and data["progress"]["frames"] == 80
    resumed = Trainer(cfg, tmp_path)
    resumed.load(ckpt)
    p = resumed.run()
    assert p.episodes == 8 and p.frames == 160
    assert [r["episode"] for r in p.episode_rows] == list(range(8))
    assert made[-1].worker_first_envs == [0 + 80 * RESUME_ENV_STRIDE, 2 + 80 * RESUME_ENV_STRIDE]  # new episodes


@distributed_mark
def test_submitit_local_runs_a_two_job_multirun(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), "-m", "hydra/launcher=oceandiv_local",
           "experiment=quick", "agent=td3", "seed=0,1", "train.episodes=2", "eval.episodes=0", "eval.record=false",
           f"hydra.sweep.dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(p.parent.parent for p in tmp_path.rglob("checkpoints/last.pt"))
    assert [r.name.split("_")[-1] for r in runs] == ["s0", "s1"], runs
    assert len(list((tmp_path / ".submitit").glob("*/*_result.pkl"))) == 2  # both ran as submitit jobs


@distributed_mark
def test_ray_launcher_runs_a_two_job_multirun(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), "-m", "hydra/launcher=oceandiv_ray",
           "hydra.launcher.ray.init.num_cpus=2", "experiment=quick", "agent=td3", "seed=0,1", "train.episodes=2",
           "eval.episodes=0", "eval.record=false", f"hydra.sweep.dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(p.parent.parent for p in tmp_path.rglob("checkpoints/last.pt"))
    assert [r.name.split("_")[-1] for r in runs] == ["s0", "s1"], runs
    assert "Ray Launcher is launching 2 jobs" in out.stdout + out.stderr


def test_missing_launcher_plugin_names_the_extra(monkeypatch):
    import importlib.util

    from oceandiv.training import distributed

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name.startswith("hydra_plugins.") else real(name, *a))
    with pytest.raises(SystemExit, match=r"hydra/launcher=oceandiv_ray needs .*pip install -e '\.\[distributed\]'"):
        distributed.check_launcher(["-m", "seed=0,1", "hydra/launcher=oceandiv_ray"])
    with pytest.raises(SystemExit, match="hydra_submitit_launcher"):
        distributed.check_launcher(["hydra/launcher=submitit_slurm"])
    distributed.check_launcher(["-m", "seed=0,1", "hydra/launcher=basic", "agent=td3"])  # no plugin needed


def test_missing_launcher_plugin_package_names_the_extra(monkeypatch):
    """Without any Hydra plugin installed, find_spec("hydra_plugins.x") raises instead of returning None."""
    import importlib.util

    from oceandiv.training import distributed

    real = importlib.util.find_spec

    def find_spec(name, *a):
        if name.startswith("hydra_plugins."):
            raise ModuleNotFoundError("No module named 'hydra_plugins'", name="hydra_plugins")
        return real(name, *a)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    with pytest.raises(SystemExit, match=r"hydra/launcher=oceandiv_local needs .*pip install -e '\.\[distributed\]'"):
        distributed.check_launcher(["-m", "hydra/launcher=oceandiv_local", "experiment=quick", "seed=0,1"])


def test_a_worker_failure_names_the_workers_exception_not_only_its_header():
    """A Ray task error's first line is the "ray::<task> (pid=...)" header; the worker's exception is at
    its end, and that is what the run's error must say."""
    from types import SimpleNamespace

    from oceandiv.training.distributed import RemoteCollection

    fake = SimpleNamespace(on_failure=None, shutdown=lambda force=False: None,
                           settings=SimpleNamespace(backend="ray"), frames=80)
    error = RuntimeError("ray::RayCollector.next() (pid=123, ip=10.0.0.1)\n  File \"x.py\", line 3, in next\n"
                         "ValueError: env.action must be finite, got nan")
    with pytest.raises(CollectorWorkerError, match=r"ray collection failed while collecting a batch after 80 frames "
                                                   r"\(RuntimeError: .*ValueError: env.action must be finite, got nan\)"):
        RemoteCollection._fail(fake, error, "collecting a batch")
