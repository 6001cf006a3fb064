"""The training runs of a reproduction: composed from ``conf/``, trained once, skipped or resumed after.

A run is named by :class:`RunSpec` (agent, sea state, controller, seed) and lives in
``<runs_dir>/<spec.name>/`` with what ``recipes/train.py`` writes (``checkpoints/last.pt``, TorchRL
CSV logs, ``training_curves.csv``) plus ``run.json``: the run's config, whether it completed,
its episodes / frames / updates, the wall time spent, and the commits and commands that trained it
(``code``, ``commands``: one entry per part when a run is resumed by other code or another command,
so the record travels with a run copied to another results directory). :func:`ensure_trained`

- skips a completed run with the same config and at least the requested episodes;
- resumes from ``checkpoints/last.pt`` an interrupted run, or a completed one asked for more
  episodes (the same config otherwise), continuing exactly (``Trainer.load``);
- refuses a directory holding a run of another config, naming the keys that differ.

:func:`train_parallel` runs several :func:`ensure_trained` at once, one worker process each.
"""

from __future__ import annotations

import copy
import functools
import json
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from oceandiv.checks import is_int
from oceandiv.config import compose_config, config_differences, set_threads
from oceandiv.experiments.io import read_csv, write_csv
from oceandiv.training.checkpoint import checkpoint_path

__all__ = ["RunSpec", "compose_config", "run_config", "ensure_trained", "train_parallel", "read_run",
           "training_rows", "code_version", "CODE_PATHS", "unusable_because", "Unusable", "UNUSABLE_KINDS"]


@dataclass(frozen=True, order=True)
class RunSpec:
    """One training run of the reproduction."""

    agent: str
    sea_state: str
    controller: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.agent}_{self.sea_state}_{self.controller}_s{self.seed}"

    def overrides(self) -> list[str]:
        """Hydra overrides of ``conf/config.yaml`` selecting this run."""
        return [f"agent={self.agent}", f"sea_state={self.sea_state}", f"controller={self.controller}",
                f"seed={self.seed}"]


def run_config(spec: RunSpec, train_overrides: Sequence[str] = ()) -> dict:
    """The composed training config of ``spec`` under the preset's ``train_overrides``
    (e.g. ``["experiment=paper"]``); the spec's own choices win over the overrides."""
    for o in train_overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key in ("agent", "sea_state", "controller", "seed"):
            raise ValueError(f"train_overrides must not set {key!r} (the run spec does): {o!r}")
    return compose_config([*train_overrides, *spec.overrides()])


def read_run(run_dir: str | Path) -> dict | None:
    """The ``run.json`` record of a run directory (None when there is none)."""
    path = Path(run_dir) / "run.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _write_run(run_dir: Path, record: dict) -> None:
    tmp = run_dir / "run.json.tmp"
    tmp.write_text(json.dumps(record, indent=2, default=str))
    tmp.replace(run_dir / "run.json")


def training_rows(run_dir: str | Path) -> list[dict]:
    """Per-episode training metrics of a run (``training_curves.csv``)."""
    return read_csv(Path(run_dir) / "training_curves.csv")


@dataclass(frozen=True)
class Unusable:
    """Why a run cannot stand for a config: ``kind`` (one of :data:`UNUSABLE_KINDS`) for code to act
    on, ``reason`` (``str()`` of it) for people."""

    kind: str
    reason: str

    def __post_init__(self):
        if self.kind not in UNUSABLE_KINDS:
            raise ValueError(f"Unusable.kind must be one of {list(UNUSABLE_KINDS)}, got {self.kind!r}")

    def __str__(self) -> str:
        return self.reason


#: :attr:`Unusable.kind`: no ``run.json``; a run of another config; stopped before its budget;
#: complete with fewer episodes than asked; without ``training_curves.csv``; without its checkpoint.
UNUSABLE_KINDS = ("missing", "other_config", "unfinished", "short", "no_curves", "no_checkpoint")


def unusable_because(record: Mapping | None, cfg: Mapping, run_dir: str | Path, *,
                     need_checkpoint: bool = True) -> Unusable | None:
    """Why the run in ``run_dir`` (its ``run.json`` ``record``) cannot stand for ``cfg``, or None if it
    can: it is missing or unfinished, of another config, shorter than ``cfg`` asks, or without its
    training curves or (``need_checkpoint``: a stage loads its policy) its checkpoint. What
    :func:`ensure_trained` skips, ``train=false`` accepts."""
    run_dir = Path(run_dir)
    if record is None:
        return Unusable("missing", "missing")
    diff = config_differences(record["config"], cfg)
    if diff:
        return Unusable("other_config", f"a run of another config (differs at {diff})")
    if not record.get("complete"):
        return Unusable("unfinished", "unfinished")
    if int(record.get("episodes", 0)) < int(cfg["train"]["episodes"]):
        return Unusable("short", f"{record.get('episodes', 0)} of {cfg['train']['episodes']} episodes")
    if not (run_dir / "training_curves.csv").is_file():
        return Unusable("no_curves", "without its training curves")
    if need_checkpoint and not checkpoint_path(run_dir).is_file():
        return Unusable("no_checkpoint", "without its checkpoint")
    return None


#: the paths whose contents make the results; the reports and data under docs/ that the results stage
#: writes are tracked too, and must not read as changed code
CODE_PATHS = ("oceandiv", "conf", "recipes")


def code_version(root: str | Path | None = None) -> str | None:
    """The git commit of the ``oceandiv`` package that runs (of the checkout at ``root`` when given),
    or None outside a git checkout: which
    code produced a set of results. Uncommitted changes under :data:`CODE_PATHS` (tracked edits and
    untracked files) append ``+ uncommitted changes <hash>``, the hash of those changes, so two
    different edits of one commit never read as the same code; changes elsewhere (docs, README) do not."""
    import hashlib
    import subprocess

    root = Path(root) if root is not None else Path(__file__).resolve().parents[2]

    def git(*args: str) -> bytes:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, timeout=30, check=True).stdout

    try:
        head = git("rev-parse", "--short=12", "HEAD").decode().strip()
        # the bytes of the change alone, whatever the user's git settings (colour, external diff
        # tools, textconv) and however long abbreviated object ids grow
        diff = git("diff", "--no-ext-diff", "--no-textconv", "--no-color", "--full-index", "--binary", "HEAD",
                   "--", *CODE_PATHS)
        untracked = git("ls-files", "--others", "--exclude-standard", "-z", "--", *CODE_PATHS).split(b"\0")
    except (OSError, subprocess.SubprocessError):
        return None
    untracked = sorted(u for u in untracked if u)
    if not diff and not untracked:
        return head
    h = hashlib.sha256(diff)
    for name in untracked:
        h.update(b"\0" + name + b"\0")
        path = root / name.decode()
        if path.is_file():
            h.update(path.read_bytes())
    return f"{head} + uncommitted changes {h.hexdigest()[:8]}"


def ensure_trained(cfg: Mapping, run_dir: str | Path, *, force: bool = False,
                   log: Callable[[str], None] = print, name: str | None = None, command: str | None = None) -> dict:
    """Train the run of ``cfg`` in ``run_dir`` unless it is already there; returns its ``run.json``
    record (with ``status`` = ``skipped`` / ``resumed`` / ``trained``).

    ``force`` deletes a previous run in ``run_dir`` (only a directory holding ``run.json``) first.
    ``command`` (the command line that asked for it) is recorded in ``run.json`` ``commands``.
    ``cfg["record"]["every"] > 0`` records episodes during training (:mod:`oceandiv.viz.recording`).
    """
    from oceandiv.training.loop import Trainer
    from oceandiv.viz.recording import TrainingRecorder

    run_dir = Path(run_dir)
    name = name or run_dir.name
    cfg = copy.deepcopy(dict(cfg))
    ckpt = checkpoint_path(run_dir)
    record = read_run(run_dir)
    if record is not None and force:
        shutil.rmtree(run_dir)
        record = None
    if record is None and ckpt.exists():
        raise ValueError(f"{run_dir} holds a checkpoint but no run.json (not a run of this pipeline); "
                         "delete it or choose another out_dir")
    resume = False
    if record is not None:
        diff = config_differences(record["config"], cfg)
        if diff:
            raise ValueError(f"{run_dir} holds a run with another config (differs at {diff}); delete the "
                             "directory, pass force=true, or choose another out_dir")
        if unusable_because(record, cfg, run_dir) is None:
            log(f"[train] {name}: done ({record['episodes']} episodes), skipped")
            return {**record, "status": "skipped"}
        resume = ckpt.is_file()
        if record.get("complete") and not resume:
            # asked for more episodes (or its checkpoint): starting over would silently replace its
            # curves and cost its whole budget again
            raise ValueError(f"{run_dir} holds a finished run of {record.get('episodes')} episodes without its "
                             f"checkpoint {ckpt}, so it cannot be continued to {cfg['train']['episodes']} episodes "
                             "or load its policy; delete the directory or pass force=true to retrain it from scratch")
    run_dir.mkdir(parents=True, exist_ok=True)
    # Time and commits of the earlier part only when this continues it (a run without a checkpoint
    # restarts from scratch). Every commit that trained a part, in order: a run resumed in a later
    # session may have been started by other code than the one that finished it.
    wall_before = float(record.get("wall_s", 0.0)) if resume else 0.0
    estimated = None
    code = _parts(record, "code", code_version(), resume)
    commands = _parts(record, "commands", command, resume)
    record = {"config": cfg, "complete": False, "episodes": 0, "frames": 0, "updates": 0, "wall_s": wall_before,
              "code": code, "commands": commands, "started_at": time.strftime("%Y-%m-%d %H:%M:%S")}
    _write_run(run_dir, record)
    trainer = Trainer(cfg, run_dir)
    if resume:
        trainer.load(ckpt)
        p = trainer.progress
        if p.wall_s > 0:  # the checkpoint's own count of the time up to it
            wall_before = p.wall_s
        elif wall_before == 0.0:
            # a checkpoint from before Progress.wall_s, of a run whose parts never completed
            estimated = _wall_from_fps_log(run_dir, p.frames)
            wall_before = estimated or 0.0
        p.wall_s = wall_before
        record.update(wall_s=wall_before, **({"wall_s_estimated_to_frame": p.frames} if estimated else {}))
        _write_run(run_dir, record)
        log(f"[train] {name}: resuming from episode {p.episodes} of {trainer.episodes}")
    else:
        log(f"[train] {name}: training {trainer.episodes} episodes ({trainer.total_frames} frames)")
    hook = TrainingRecorder.from_config(trainer)
    t0 = time.perf_counter()
    progress = trainer.run(on_episode=hook)
    wall = time.perf_counter() - t0
    rows = progress.episode_rows
    write_csv(rows, run_dir / "training_curves.csv")
    record.update(complete=True, episodes=progress.episodes, frames=progress.frames, updates=progress.updates,
                  wall_s=wall_before + wall, finished_at=time.strftime("%Y-%m-%d %H:%M:%S"))
    _write_run(run_dir, record)
    last = rows[-1]
    shown = ", ".join(f"{k} {last[k]:.3g}" for k in ("sdr_mbps", "ssn", "ec_w") if k in last)
    log(f"[train] {name}: {progress.episodes} episodes, {progress.frames} frames in {wall:.0f} s; last episode: {shown}")
    return {**record, "status": "resumed" if resume else "trained"}


def _parts(record: Mapping | None, key: str, value, resume: bool) -> list:
    """``record[key]`` (one entry per part that trained the run; ``[None]`` for a record from before
    the key) with ``value`` appended when this part continues it, else ``[value]``; a value repeated
    in a row is kept once."""
    seq = [*(record.get(key) or [None]), value] if resume else [value]
    return [v for i, v in enumerate(seq) if i == 0 or v != seq[i - 1]]


def _wall_from_fps_log(run_dir: Path, frames: int) -> float | None:
    """Training time up to ``frames`` of a run's first part, from its logged ``train/fps``
    (frames / seconds since its start) at that frame, or None without such a row."""
    path = Path(run_dir) / "train" / "scalars" / "train" / "fps.csv"
    if not path.is_file():
        return None
    for line in path.read_text().splitlines():
        step, _, fps = line.partition(",")
        if step.strip() == str(int(frames)) and float(fps) > 0:
            return int(frames) / float(fps)  # the first such row: a later part's rows come after it
    return None


def _exit_with_parent() -> None:
    """SIGTERM this process once the process that spawned it has ended, however it ended.

    A training worker is not a daemon (its collector has worker processes of its own), so without
    this a parent stopped by SIGTERM (``kill``, Slurm's ``scancel``), SIGKILL or the OOM killer
    leaves it training, orphaned, for hours, and a rerun trains the same run directory beside it.
    The watch waits on the parent's sentinel (closed by the OS when the parent ends); TorchRL's
    collector workers end with their own parent, this worker, in turn."""
    import multiprocessing
    import os
    import signal
    import threading

    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _train_in_worker(index: int, cfg: Mapping, run_dir: Path, force: bool, name: str, command: str | None,
                     results) -> None:
    _exit_with_parent()
    try:
        set_threads(cfg.get("threads", 1))
        record = ensure_trained(cfg, run_dir, force=force, log=functools.partial(print, flush=True), name=name,
                                command=command)
    except Exception as e:  # noqa: BLE001 -- sent to the parent, which names the run
        results.put((index, False, f"{type(e).__name__}: {e}"))
    else:
        results.put((index, True, record))


def _cost(cfg: Mapping) -> tuple:
    frames = int(cfg["train"]["episodes"]) * float(cfg["env"]["episode_s"]) / float(cfg["env"]["rl_dt_s"])
    # diffusion decisions and updates cost several times TD3's (BENCHMARKS.md)
    return ("diffusion" in cfg["agent"], frames * (1.0 + float(cfg["train"]["updates_per_step"])))


def train_parallel(configs: Mapping[Any, Mapping], run_dirs: Mapping[Any, Path], *, jobs: int, force: bool = False,
                   log: Callable[[str], None] = print, on_done: Callable[[Any, dict], None] | None = None,
                   command: str | None = None) -> dict[Any, dict]:
    """:func:`ensure_trained` for every ``configs[key]`` in ``run_dirs[key]``, ``jobs`` at a time.

    Each run gets a fresh spawned process (its own torch, ``threads`` intra-op threads from its
    config, nothing shared with the other runs), so it computes what it would in a process of its
    own; on a machine with ``jobs`` free cores they run side by side. Costlier runs go first
    (diffusion-TD3 before TD3, then frames x (1 + updates per frame)) so the last to finish is a
    short one. ``on_done(key, record)`` is called in this process as each run finishes; ``command``
    is recorded in each run's ``run.json`` as :func:`ensure_trained` does.

    A failing run, by an exception or by its process dying (e.g. killed for memory), does not stop
    the others: once all have ended, a :class:`RuntimeError` names each failed run and its error.
    If this process is interrupted (Ctrl-C, an exception in ``on_done``), the running workers are
    terminated before the exception propagates; if it is killed (SIGTERM, SIGKILL), each worker
    terminates itself when it sees its parent gone. Either way finished runs keep their records and
    interrupted ones resume from their last checkpoint on the next call. Returns the records by key."""
    import multiprocessing
    import queue

    if not is_int(jobs) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    order = sorted(configs, key=lambda k: _cost(configs[k]), reverse=True)
    names = [Path(run_dirs[k]).name for k in order]
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    pending = list(range(len(order)))
    running: dict[int, Any] = {}
    records: dict[Any, dict] = {}
    failed: dict[str, str] = {}
    log(f"[train] {len(order)} run(s) in {min(jobs, len(order))} parallel process(es)")

    def finish(i: int, ok: bool, payload) -> None:
        running.pop(i).join()
        if not ok:
            failed[names[i]] = payload
            log(f"[train] {names[i]} failed: {payload}")
            return
        records[order[i]] = payload
        if on_done is not None:
            on_done(order[i], payload)

    try:
        while pending or running:
            while pending and len(running) < jobs:
                i = pending.pop(0)
                k = order[i]
                running[i] = ctx.Process(target=_train_in_worker, name=f"train-{names[i]}", daemon=False,
                                         args=(i, configs[k], Path(run_dirs[k]), force, names[i], command, results))
                running[i].start()
            try:
                finish(*results.get(timeout=1.0))
            except queue.Empty:
                dead = next((i for i, proc in running.items() if proc.exitcode is not None), None)
                if dead is not None:
                    try:  # a report sent just before the exit is still in the pipe
                        finish(*results.get(timeout=1.0))
                    except queue.Empty:
                        finish(dead, False, f"its process exited with code {running[dead].exitcode} without a result")
    finally:
        for proc in running.values():
            proc.terminate()
        for proc in running.values():
            proc.join()
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(order)} training run(s) failed: "
                           + "; ".join(f"{n}: {err}" for n, err in failed.items()))
    return records
