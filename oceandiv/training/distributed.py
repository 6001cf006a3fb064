"""Data collection in worker processes: ``collector=process`` (TorchRL's multiprocess collector on
this machine) and ``collector=ray`` (TorchRL's ``RayCollector``, this machine or a cluster).

    learner process (Trainer)                          workers, one process each (1 CPU by default)
    replay buffer, losses, optimisers, one logger      worker w: a batched env of env.n_envs envs and
    and one checkpoint                                 the same policy, both rebuilt from the config
         ^  collector.sync=true: one batch per worker per iteration, stacked [W x n_envs, T]
         |  collector.sync=false: each worker's batch [n_envs, T] as soon as it is ready; the
         |     worker starts its next batch at once, so collection overlaps the learner's updates
         |----------------------------------------------------------------------------
         |  weights after every round of updates ----------------------------------->
            (every tensor the policy reads: diffusion U-Net, TD3 actor, the critics used for the
             candidate selection, the exploration noise scale, and a version counter)

Nothing here is a home-made engine: ``Collector(backend="process" | "ray", ...)`` (torchrl 0.14)
builds a ``MultiSyncCollector`` / ``MultiAsyncCollector`` or a ``RayCollector``, each worker runs a
plain TorchRL ``Collector``, and weights travel with TorchRL's weight-sync schemes
(``MultiProcessWeightSyncScheme`` through pipes; for Ray the default ``RayWeightSyncScheme``, a
torch.distributed gloo group between the learner and the workers). The Ray config runs against a
local Ray instance (``collector.address=null``, started with ``collector.num_cpus`` CPUs) or,
unchanged, a cluster (``collector.address=auto`` / ``host:port`` / ``ray://host:10001``).

Why ``collector=process`` (``sync=false``, one worker) on a small machine: the in-process collector
alternates collecting and learning on one core; with a worker process the env + diffusion
decisions run on a second core while the learner updates, so a training iteration costs
``max(collect, update)`` instead of their sum (benchmarks/bench_train.py). The price is one batch
of policy lag: a batch is collected while the learner trains on the one before, with the weights
sent after the update before that (``POLICY_VERSION_KEY`` of every frame records them).

Seeds: worker ``w`` builds its env with the run's seed and first env index ``w * n_envs`` (the
data-collection env's env ``i`` draws from stream ``(seed, first_env + i)``, :func:`oceandiv.rng.env_seeds`),
so W workers of n envs see the episodes of one in-process env of ``W * n`` envs. A resumed run
shifts the env indices by ``frames_done * RESUME_ENV_STRIDE`` (:func:`oceandiv.rng.resumed_first_env`)
so that it does not replay its earlier parts' episodes, whatever their env counts. Each worker's policy streams (its global torch RNG, diffusion proposals, selection) are
seeded ``stream_seed(seed, "collector worker w after frame F")`` (:func:`oceandiv.rng.stream_seed`),
distinct from each other, from the learner's and, for a resumed run (``F = frames_done``), from
the first part's.

Resume: the in-process collector checkpoints its in-flight step (``_carrier``) and the env state, so
its runs resume bit-for-bit. Workers keep their env state to themselves: a ``collector=process`` or
``collector=ray`` run resumes from the checkpoint's networks, optimisers, replay buffer and
counters, and its workers start fresh episodes.

A lost worker (its process killed, its node gone) stops the run with :class:`CollectorWorkerError`
after the learner wrote a checkpoint of the last fully processed batch (``on_failure``); the error
names the checkpoint to continue from with ``resume=``.

Ray is an optional dependency, from the ``distributed`` extra (:data:`EXTRA_HINT`); importing this
module works without it, and only building a Ray collector asks for it. ``collector=process`` needs
nothing beyond torchrl.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector

from oceandiv.checks import is_int, is_real
from oceandiv.config import check_against, run_seed, set_threads, to_dict
from oceandiv.rng import resumed_first_env, stream_seed

__all__ = ["EXTRA_HINT", "BACKENDS", "POLICY_VERSION_KEY", "WORKER_KEY", "CollectorSettings",
           "CollectorWorkerError", "collector_settings", "require_ray", "EnvFactory", "PolicyFactory", "SyncedPolicy",
           "WorkerCollector", "RemoteCollection", "make_remote_collector"]

EXTRA_HINT = ("install the optional 'distributed' extra: pip install -e '.[distributed]' "
              "(tested pins: make install-distributed, constraints-distributed.txt)")
"""What to install for the Ray / Slurm options."""

BACKENDS = ("local", "process", "ray")
"""``collector.backend`` options: the in-process TorchRL ``Collector``, worker processes on this
machine, or Ray workers."""

POLICY_VERSION_KEY = "policy_version"
"""Key of the weight version each frame was collected with (``[*batch]``, int64), written by
:class:`SyncedPolicy`; 1 for the weights sent before the first batch, +1 per sync."""

WORKER_KEY = "collector_worker"
"""Key of the index of the worker that collected each frame (``[*batch]``, int64), written by the
workers' :class:`SyncedPolicy`; an unsynchronised batch (``collector.sync=false``) comes from one
worker, and the learner uses it to keep each worker's envs apart."""


class CollectorWorkerError(RuntimeError):
    """A collection worker was lost (or failed); the message names the checkpoint to resume from."""


def require_ray(what: str = "collector=ray"):
    """Import and return ``ray``, or raise an ImportError saying which extra to install."""
    try:
        import ray
    except ImportError as e:
        raise ImportError(f"{what} needs Ray, which is not installed: {EXTRA_HINT}") from e
    return ray


#: Hydra launcher options of the ``distributed`` extra -> the plugin module each needs.
LAUNCHER_PLUGINS = {"oceandiv_slurm": "hydra_plugins.hydra_submitit_launcher",
                    "oceandiv_local": "hydra_plugins.hydra_submitit_launcher",
                    "submitit_slurm": "hydra_plugins.hydra_submitit_launcher",
                    "submitit_local": "hydra_plugins.hydra_submitit_launcher",
                    "oceandiv_ray": "hydra_plugins.hydra_ray_launcher",
                    "ray": "hydra_plugins.hydra_ray_launcher"}


def check_launcher(argv) -> None:
    """Fail early, naming the extra, when a ``hydra/launcher=<name>`` override in ``argv`` needs a
    plugin that is not installed (Hydra's own error only says the config could not be loaded)."""
    import importlib.util

    for arg in argv:
        key, _, name = arg.lstrip("+~").partition("=")
        if key == "hydra/launcher" and name in LAUNCHER_PLUGINS:
            try:
                found = importlib.util.find_spec(LAUNCHER_PLUGINS[name]) is not None
            except ModuleNotFoundError:  # the parent package (hydra_plugins) is missing too
                found = False
            if not found:
                raise SystemExit(f"hydra/launcher={name} needs {LAUNCHER_PLUGINS[name]}, which is not "
                                 f"installed: {EXTRA_HINT}")


# ----------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class CollectorSettings:
    """The ``collector`` config group (``conf/collector/{local,process,ray}.yaml``), validated.

    backend: ``local`` (in-process TorchRL ``Collector``, the default), ``process`` (worker
        processes on this machine) or ``ray``.
    num_workers: worker processes (Ray actors); each runs a batched env of ``env.n_envs`` envs.
    sync: ``true``: a batch holds one batch of every worker, ``num_workers x env.n_envs x
        train.steps_per_batch`` frames, and workers wait for the learner; ``false``: each worker's
        batch (``env.n_envs x train.steps_per_batch`` frames) is yielded when ready and the worker
        carries on collecting (module docstring).
    address: ``None`` starts a local Ray instance; ``auto``, ``host:port`` or ``ray://host:10001``
        joins that cluster. A Ray runtime already initialised in the process is used as it is.
    num_cpus: CPUs of the local instance (``None``: ``num_workers x cpus_per_worker``); ignored with
        ``address``.
    cpus_per_worker, gpus_per_worker: Ray resources reserved by each worker actor.
    device: the workers' env and policy device (``cpu`` | ``cuda`` | ``cuda:N``).
    init_kwargs: further ``ray.init`` keyword arguments (``object_store_memory``, ``runtime_env``,
        ``namespace``, ...).
    """

    backend: str = "local"
    num_workers: int = 2
    sync: bool = True
    address: Optional[str] = None
    num_cpus: Optional[int] = None
    cpus_per_worker: float = 1.0
    gpus_per_worker: float = 0.0
    device: str = "cpu"
    init_kwargs: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"collector.backend must be one of {list(BACKENDS)}, got {self.backend!r}")
        if not isinstance(self.sync, bool):
            raise ValueError(f"collector.sync must be true or false, got {self.sync!r}")
        if not (is_int(self.num_workers) and self.num_workers >= 1):
            raise ValueError(f"collector.num_workers must be an integer >= 1, got {self.num_workers!r}")
        if self.num_cpus is not None and not (is_int(self.num_cpus) and self.num_cpus >= 1):
            raise ValueError(f"collector.num_cpus must be null or an integer >= 1, got {self.num_cpus!r}")
        if not (is_real(self.cpus_per_worker) and self.cpus_per_worker > 0):
            raise ValueError(f"collector.cpus_per_worker must be > 0, got {self.cpus_per_worker!r}")
        if not (is_real(self.gpus_per_worker) and self.gpus_per_worker >= 0):
            raise ValueError(f"collector.gpus_per_worker must be >= 0, got {self.gpus_per_worker!r}")
        if not (self.device == "cpu" or re.fullmatch(r"cuda(:\d+)?", self.device)):
            raise ValueError(f"collector.device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.backend == "ray" and self.device not in ("cpu", "cuda", "cuda:0"):
            # Ray numbers the GPUs it gives an actor from 0: a worker sees only its own
            raise ValueError(f"collector.device={self.device!r} with collector=ray: allowed cpu, cuda or cuda:0 (Ray "
                             "renumbers a worker's GPUs from 0)")
        if self.backend == "process" and self.device.startswith("cuda") and not torch.cuda.is_available():
            # the worker processes run here (a Ray worker may sit on a machine with a GPU)
            raise ValueError(f"collector.device={self.device!r} but CUDA is not available on this machine, where "
                             "collector=process runs its workers; allowed here: cpu")
        if self.backend == "ray" and self.device.startswith("cuda") and self.gpus_per_worker == 0:
            # Ray sets CUDA_VISIBLE_DEVICES="" in actors that reserve no GPU: the worker would see none
            raise ValueError(f"collector.device={self.device!r} with collector=ray needs collector.gpus_per_worker > 0 "
                             "(Ray hides the GPUs from workers that reserve none), got 0.0")
        if self.address is not None and not str(self.address).strip():
            raise ValueError("collector.address must be null (local Ray instance) or an address, got ''")
        clash = sorted({"address", "num_cpus"} & set(self.init_kwargs))
        if clash:
            raise ValueError(f"collector.init_kwargs must not set {clash}: use collector.{clash[0]}")

    def ray_init_config(self) -> dict:
        """Keyword arguments for ``ray.init`` (used only when no Ray runtime is initialised yet)."""
        if self.address is not None:
            return {"address": self.address, **self.init_kwargs}
        cpus = self.num_cpus if self.num_cpus is not None else math.ceil(self.num_workers * self.cpus_per_worker)
        # "local": a new instance, as documented; without an address Ray joins RAY_ADDRESS or a
        # cluster `ray start`ed on this machine, and then refuses num_cpus
        out = {"address": "local", "num_cpus": cpus, "include_dashboard": False}  # no dashboard on a local instance
        return {**out, **self.init_kwargs}

    def remote_config(self) -> dict:
        """``ray.remote`` options of each worker actor."""
        out: dict = {"num_cpus": self.cpus_per_worker}
        if self.gpus_per_worker > 0:
            out["num_gpus"] = self.gpus_per_worker
        return out


#: The settings only a Ray collector reads.
RAY_ONLY_KEYS = ("address", "num_cpus", "cpus_per_worker", "gpus_per_worker", "init_kwargs")

#: Per backend, the defaults of ``conf/collector/<backend>.yaml`` that differ between backends: a
#: group given as ``collector.backend=process`` (or a key removed with ``~``) gets these, not the
#: dataclass's (tested against the yaml files).
BACKEND_DEFAULTS = {"process": {"num_workers": 1, "sync": False}, "ray": {"num_workers": 2, "sync": True}}


def collector_settings(cfg: Mapping[str, Any] | None) -> CollectorSettings:
    """:class:`CollectorSettings` from a composed config's ``collector`` group (absent: ``local``).

    Unknown keys and wrong types fail naming ``collector.<key>``; bad values name the key too."""
    group = to_dict((cfg or {}).get("collector")) or {"backend": "local"}
    filled = {**BACKEND_DEFAULTS.get(group.get("backend"), {}), **group}
    settings = CollectorSettings(**check_against(CollectorSettings, filled, "collector"))
    extra = sorted(set(group) - {"backend"})
    if settings.backend == "local" and extra:  # they would be ignored: one in-process collector
        raise ValueError(f"collector.{extra[0]} applies to collector=process or collector=ray, not to "
                         f"collector=local (which takes only backend); got {extra}")
    defaults = CollectorSettings()
    ray_only = sorted(k for k in RAY_ONLY_KEYS if k in group and getattr(settings, k) != getattr(defaults, k))
    if settings.backend == "process" and ray_only:  # they would be ignored: the workers run here
        raise ValueError(f"collector.{ray_only[0]} applies to collector=ray only, not to collector=process "
                         f"(which takes backend, num_workers, sync, device); got {ray_only}")
    return settings


# ----------------------------------------------------------------------------------------- workers
class EnvFactory:
    """Picklable env constructor for a remote worker: ``make_env`` + the history encoding.

    Args:
        cfg: the plain (resolved) config dict of the run.
        n_envs: envs of the worker's batched env.
        seed: the run's seed.
        first_env: the index of the worker's first env among the run's envs.
        device: the worker's env device.
    """

    def __init__(self, cfg: Mapping[str, Any], n_envs: int, seed: int, device: str = "cpu", first_env: int = 0):
        self.cfg, self.n_envs, self.seed, self.device = to_dict(cfg), int(n_envs), int(seed), str(device)
        self.first_env = int(first_env)

    def __call__(self):
        from oceandiv.training.builders import keys_for, make_env, make_transformed_env

        set_threads(self.cfg.get("threads", 1))
        env = make_env(self.cfg, n_envs=self.n_envs, seed=self.seed, device=self.device, first_env=self.first_env)
        return make_transformed_env(env, int(self.cfg["agent"]["history_length"]), keys_for(env))


class PolicyFactory:
    """Picklable policy constructor for a remote worker: the run's agent rebuilt from the config,
    its acting policy wrapped in :class:`SyncedPolicy` (weights arrive from the learner).

    ``seed`` seeds the worker's own random streams (diffusion sampling, candidate selection, TD3
    exploration noise), so workers do not draw the same noise; ``worker`` is the index its frames
    carry under :data:`WORKER_KEY`."""

    def __init__(self, cfg: Mapping[str, Any], seed: int, device: str = "cpu", worker: int = 0):
        self.cfg, self.seed, self.device, self.worker = to_dict(cfg), int(seed), str(device), int(worker)

    def __call__(self) -> "SyncedPolicy":
        from oceandiv.training.builders import keys_for, make_agent, make_env, make_transformed_env

        set_threads(self.cfg.get("threads", 1))
        torch.manual_seed(stream_seed(self.seed, "torch"))
        env = make_env(self.cfg, n_envs=1, seed=self.seed, device=self.device)  # for the specs only
        keys = keys_for(env)
        env = make_transformed_env(env, int(self.cfg["agent"]["history_length"]), keys)
        agent = make_agent(self.cfg["agent"], env, keys, seed=self.seed)
        return SyncedPolicy(agent.policy, worker=self.worker)


class SyncedPolicy(TensorDictModuleBase):
    """An acting policy plus every tensor it reads that training changes, as one module, so that
    ``TensorDict.from_module(synced)`` is the complete set of weights to send to a worker.

    The diffusion policy's critic selection reads the TD3 loss's critic parameters and, with
    ``include_actor``, the TD3 actor; neither is a submodule of the policy (they belong to the loss).
    Here they are registered as ``critic`` and ``selection_actor``. The diffusion noise scale (a
    float on the actor) is mirrored in the ``noise_scale`` buffer, and ``version`` counts syncs: the
    policy writes it to :data:`POLICY_VERSION_KEY` of every frame, so a batch shows which weights
    collected it. The TD3 exploration noise keeps its annealed sigma in its own buffer. A worker's
    copy (``worker`` given) also writes its index to :data:`WORKER_KEY`; the index is a plain
    attribute, not a buffer, so weight syncs leave it alone.
    """

    def __init__(self, policy: TensorDictModuleBase, version_key=POLICY_VERSION_KEY, worker: int | None = None):
        super().__init__()
        from oceandiv.modules.selection import DiffusionPolicy

        self.policy = policy
        self.version_key = version_key
        self.worker = worker
        self.in_keys = list(policy.in_keys)
        self.out_keys = [*policy.out_keys, version_key, *([WORKER_KEY] if worker is not None else [])]
        # a reference, not a submodule: it is already in the tree as policy.module.0
        self.__dict__["_diffusion"] = policy.actor if isinstance(policy, DiffusionPolicy) else None
        if self._diffusion is not None:
            selector = policy.selector
            if selector.critic.params is not None:
                self.critic = selector.critic.params  # TensorDictParams of the TD3 loss (shared)
            if selector.actor is not None:
                self.selection_actor = selector.actor
        scale = 0.0 if self._diffusion is None else float(self._diffusion.noise_scale)
        self.register_buffer("noise_scale", torch.tensor(scale, dtype=torch.float64))
        self.register_buffer("version", torch.zeros((), dtype=torch.int64))

    def advance(self) -> int:
        """Learner side, before a sync: bump the version and mirror the diffusion noise scale."""
        self.version += 1
        if self._diffusion is not None:
            self.noise_scale.fill_(float(self._diffusion.noise_scale))
        return int(self.version)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._diffusion is not None:
            self._diffusion.set_noise_scale(float(self.noise_scale))
        tensordict = self.policy(tensordict)
        tensordict.set(self.version_key, self.version.expand(tensordict.batch_size).clone())
        if self.worker is not None:
            tensordict.set(WORKER_KEY, torch.full(tensordict.batch_size, self.worker, dtype=torch.int64,
                                                  device=self.version.device))
        return tensordict


# ----------------------------------------------------------------------------------------- collection
class WorkerCollector(Collector):
    """TorchRL's ``Collector``, run by each Ray worker, with a one-line ``repr``: Ray prefixes every
    worker log line with the actor's repr, and the stock one prints the whole env and policy."""

    def __repr__(self) -> str:
        return f"oceandiv-worker-{getattr(self, 'worker_idx', '?')}"


class RemoteCollection:
    """Iterate worker-collected batches like the in-process collector (``collector=process`` / ``ray``).

    ``sync=true``: batches ``[num_workers x n_envs, steps]``; weights are sent before the first
    batch and again each time the next batch is asked for (the learner has done its updates on the
    previous one by then), so batch ``i`` (from 0) is collected with weight version ``i + 1`` by
    every worker. ``sync=false``: batches ``[n_envs, steps]`` of one worker each (rows
    :meth:`env_rows` of the ``num_envs`` envs of all workers), in the order they are ready; each
    worker starts its next batch as soon as it hands one over, and takes the weights sent after
    the learner's updates at its next step.

    Args:
        cfg: the plain config dict of the run (what the workers rebuild env and policy from).
        policy: the learner's acting policy (``agent.policy``); its weights are sent, it never runs here.
        n_envs: envs per worker.
        steps_per_batch: env steps per worker per batch.
        total_frames: stop after this many frames (all workers together).
        init_random_frames: frames with uniform random actions first (all workers together, rounded
            up to whole worker batches).
        settings: the validated ``collector`` group (``backend`` ``process`` or ``ray``).
        frames_done: frames the run collected before (a resume), shifts the env indices.
        on_failure: called when a worker is lost, before raising; returns the checkpoint path.
        device: the learner's device, where batches are moved (workers store them on CPU).
    """

    def __init__(self, cfg: Mapping[str, Any], policy: TensorDictModuleBase, n_envs: int, steps_per_batch: int,
                 total_frames: int, init_random_frames: int = 0, *, settings: CollectorSettings,
                 frames_done: int = 0, on_failure: Callable[[], Any] | None = None, device=None):
        if settings.backend not in ("process", "ray"):
            raise ValueError(f"RemoteCollection needs collector.backend process or ray, got {settings.backend!r}")
        self._ray = require_ray() if settings.backend == "ray" else None
        self.device = None if device is None else torch.device(device)
        cfg = to_dict(cfg)
        w = settings.num_workers
        self.settings, self.n_envs, self.on_failure = settings, int(n_envs), on_failure
        self.num_envs = w * self.n_envs
        self.synced = SyncedPolicy(policy)
        self._weights = TensorDict.from_module(self.synced).data  # live views on the trained tensors
        self._weights_on_cpu = all(t.device.type == "cpu" for t in self._weights.values(True, True))
        # What a worker process copies its weights from. Not the live tensors: a worker copies them
        # in a thread of its own while the learner's next Adam steps write them (sync=false), and a
        # CUDA learner's tensors would reach the workers by CUDA IPC (a CUDA context per worker).
        # Two CPU copies used in turn, so a send never overwrites the copy a worker may still read.
        self._snapshots = ([self._weights.to("cpu") if not self._weights_on_cpu else self._weights.clone()
                            for _ in range(2)] if settings.backend == "process" else [])
        seed = run_seed(cfg)
        first = resumed_first_env(frames_done, self.num_envs)
        self.worker_first_envs = [first + i * self.n_envs for i in range(w)]
        self.worker_policy_seeds = [stream_seed(seed, f"collector worker {i} after frame {int(frames_done)}")
                                    for i in range(w)]
        with warnings.catch_warnings():
            # policy_factory without a local policy: TorchRL warns that it sees no weights to send;
            # the weights are sent explicitly (update_policy_weights_ below).
            warnings.filterwarnings("ignore", message="The policy is not an nn.Module")
            self.collector = self._build(cfg, seed, steps_per_batch, total_frames, init_random_frames)
        self.frames = 0

    def _random_frames_arg(self, frames: int, steps_per_batch: int) -> int:
        """TorchRL's ``init_random_frames`` for ``frames`` random frames of all workers together, in
        whole worker batches: a process worker counts its own frames against the number it is
        given, TorchRL's Ray collector first divides the number by the workers."""
        workers, batch = self.settings.num_workers, self.n_envs * int(steps_per_batch)
        per_worker = -(-int(frames) // (workers * batch)) * batch
        return per_worker if self.settings.backend == "process" else per_worker * workers

    def _build(self, cfg, seed, steps_per_batch, total_frames, init_random_frames):
        s = self.settings
        common = dict(
            policy_factory=[PolicyFactory(cfg, ps, s.device, worker=i) for i, ps in enumerate(self.worker_policy_seeds)],
            backend=s.backend, num_collectors=s.num_workers, sync=s.sync,
            # TorchRL reads frames_per_batch as all workers' (sync) or each worker's (async)
            frames_per_batch=(self.num_envs if s.sync else self.n_envs) * int(steps_per_batch),
            total_frames=int(total_frames),
            init_random_frames=self._random_frames_arg(init_random_frames, steps_per_batch),
            device=s.device, storing_device="cpu")
        envs = [EnvFactory(cfg, self.n_envs, seed, s.device, first_env=f) for f in self.worker_first_envs]
        if s.backend == "process":
            from torchrl.weight_update import MultiProcessWeightSyncScheme

            # The learner's SyncedPolicy is where the scheme reads the weights from; it is not sent.
            # sync=true waits for every worker's acknowledgement, so batch i is collected with
            # version i + 1; unsynchronised collection lags anyway, and the learner need not wait.
            scheme = MultiProcessWeightSyncScheme(sync=s.sync)
            return Collector(envs, policy=self.synced, weight_sync_schemes={"policy": scheme},
                             num_threads=1, num_sub_threads=1, **common)
        return Collector(envs, **common,
                         backend_options={"collector_class": WorkerCollector,
                                          "ray_init_config": s.ray_init_config(),
                                          "remote_configs": s.remote_config(),
                                          "collector_kwargs": {"auto_register_policy_transforms": False}})

    @property
    def _carrier(self) -> None:
        """``None``: no in-flight step to checkpoint, the workers keep their env state (see the module
        docstring); the in-process collector's ``_carrier`` is what makes its resumes exact."""
        return None

    @_carrier.setter
    def _carrier(self, value) -> None:
        """A carrier restored from an in-process run's checkpoint does not apply to remote workers."""

    @property
    def version(self) -> int:
        """The weight version last sent to the workers."""
        return int(self.synced.version)

    def env_rows(self, batch: TensorDictBase) -> slice:
        """Which of the ``num_envs`` envs (all workers, worker-major) the rows of ``batch`` are."""
        if self.settings.sync:
            return slice(0, self.num_envs)
        w = int(batch[WORKER_KEY].reshape(-1)[0])
        return slice(w * self.n_envs, (w + 1) * self.n_envs)

    def _check_workers(self) -> None:
        """Raise if a worker process has exited: waiting for its acknowledgement would never end.

        Checked before every synchronous send; TorchRL's own wait for the acknowledgements has no
        timeout, so a worker that dies in the milliseconds of a send itself still hangs the learner."""
        dead = [(i, p.exitcode) for i, p in enumerate(getattr(self.collector, "procs", [])) if not p.is_alive()]
        if dead:
            raise RuntimeError("worker process exited: " + ", ".join(f"worker {i} (exit code {c})" for i, c in dead))

    def update_policy_weights_(self) -> int:
        """Send the learner's current weights to every worker; returns the new version."""
        version = self.synced.advance()
        if self.settings.backend == "process":
            self._check_workers()
            snapshot = self._snapshots[version % 2].update_(self._weights)
            self.collector.update_policy_weights_(snapshot)
        else:
            weights = self._weights if self._weights_on_cpu else self._weights.to("cpu")
            self.collector.update_policy_weights_(weights)
        return version

    def __iter__(self) -> Iterator[TensorDictBase]:
        # OSError / EOFError: a pipe to a worker that died mid-send (BrokenPipeError, ConnectionResetError)
        errors = (RuntimeError, OSError, EOFError) + (() if self._ray is None else (self._ray.exceptions.RayError,))
        rows = self.num_envs if self.settings.sync else self.n_envs
        try:
            self.update_policy_weights_()
            batches = iter(self.collector)
        except errors as e:
            self._fail(e, "starting the workers")
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                return
            except errors as e:
                self._fail(e, "collecting a batch")
            self.frames += batch.numel()
            batch = batch.reshape(rows, -1)  # sync: [workers, envs, T] -> [workers x envs, T]
            yield batch if self.device is None or self.device.type == "cpu" else batch.to(self.device)
            if self.frames >= self.collector.total_frames:
                continue  # the collector is done: no batch will use new weights
            try:
                self.update_policy_weights_()
            except errors as e:
                self._fail(e, "sending weights")

    def _fail(self, error: BaseException, during: str):
        """Checkpoint through ``on_failure``, release the workers, raise :class:`CollectorWorkerError`."""
        note = ""
        path = None
        if self.on_failure is not None:
            try:
                path = self.on_failure()
            except Exception as ce:  # the original error matters more; say both
                note = f" Writing the checkpoint failed too: {type(ce).__name__}: {ce}."
        self.shutdown(force=True)
        # the message's last lines: a Ray task error starts with a "ray::<task> (pid=...)" header and
        # ends with the worker's exception
        lines = [ln.strip() for ln in str(error).strip().splitlines() if ln.strip()]
        first = " | ".join(lines[-3:])[-600:] if lines else ""
        where = (f" The learner state after the last full batch is in {path}: continue with resume={path}"
                 if path is not None else "")
        raise CollectorWorkerError(
            f"{self.settings.backend} collection failed while {during} after {self.frames} frames "
            f"({type(error).__name__}: {first}). The run stopped.{where}{note}") from error

    def shutdown(self, force: bool = False) -> None:
        """Stop the workers. A Ray instance the collector started is shut down with it (TorchRL's
        runtime lease releases what it initialised); one initialised before the run stays up."""
        collector = getattr(self, "collector", None)
        if collector is None:
            return
        self.collector = None
        if force and self._ray is not None:
            for actor in list(collector.remote_collectors):
                try:
                    self._ray.kill(actor, no_restart=True)
                except Exception:
                    pass
        try:
            collector.shutdown()
        except Exception:
            if not force:
                raise


def make_remote_collector(cfg: Mapping[str, Any], env, policy, frames_per_batch: int, total_frames: int,
                          init_random_frames: int = 0, *, settings: CollectorSettings | None = None,
                          frames_done: int = 0, on_failure: Callable[[], Any] | None = None,
                          device=None) -> RemoteCollection:
    """A :class:`RemoteCollection` for the run of ``cfg``; ``env`` is the learner's (unstepped) env,
    giving the per-worker env count, and ``frames_per_batch`` is per worker (``n_envs x steps``)."""
    settings = settings or collector_settings(cfg)
    n_envs = int(env.batch_size.numel())
    if frames_per_batch % n_envs:
        raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of env.n_envs ({n_envs})")
    return RemoteCollection(cfg, policy, n_envs, frames_per_batch // n_envs, total_frames, init_random_frames,
                            settings=settings, frames_done=frames_done, on_failure=on_failure, device=device)
