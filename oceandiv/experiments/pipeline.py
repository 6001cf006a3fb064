"""``make reproduce``: every figure and table of the paper's §III-B from one preset.

A preset (``conf/preset/{quick,medium,paper}.yaml``) fixes the budget (Hydra overrides of
``conf/config.yaml`` for every training run), the seeds and each experiment's settings.
:func:`reproduce` works out which training runs the requested stages need (:func:`plan_runs`),
trains the missing ones (:func:`~oceandiv.experiments.runs.ensure_trained`: completed runs are
skipped, interrupted ones resumed), then runs the stages:

==========  ====================================================  ===============================
stage       what                                                  runs it needs
==========  ====================================================  ===============================
``fig3``    candidates at three denoising stages (Figs. 3 and 7)  diffusion_td3, fig3 sea, seed 0
``fig4``    training curves, diffusion_td3 vs td3                 agents x sea_states x fig4 seeds
``fig5``    S-surface / PID / SMC under one policy                diffusion_td3, fig5 sea, seed 0
``fig6``    OA vs CA1..CA4 vs TD3                                 both agents, fig6 sea, seed 0
``table2``  SDR / EC / SSN per controller, ES and VES             see ``table2.policy``
``results`` RESULTS.md from the CSVs (:mod:`.results_md`)         none
==========  ====================================================  ===============================

(``seed 0`` = the preset's first seed; all Fig. 3-6 runs use ``preset.controller``; ``fig4.seeds``,
default ``preset.seeds``, may add seeds to Fig. 4's curves alone.) Fig. 4 reads only the runs'
training curves, so a run no other requested stage reads is usable without its checkpoint: curves
committed with a report (``<docs_dir>/data/runs/``) can be combined with newly trained seeds. A stage whose
outputs exist with the same settings, the same trained runs and the same code is skipped too (``stage.json``),
so an interrupted reproduction continues where it stopped. Everything lands in ``out_dir``:
``runs/<run>/``, one folder per stage, and ``manifest.json`` (preset, command, machine, runs,
stage timings) that RESULTS.md is generated from.
"""

from __future__ import annotations

import copy
import json
import os
import platform
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from oceandiv.checks import is_int, is_real
from oceandiv.config import compose_config, int_setting
from oceandiv.experiments.runs import (RunSpec, Unusable, code_version, ensure_trained, read_run, run_config,
                                       train_parallel, unusable_because)
from oceandiv.training.checkpoint import checkpoint_path, load_checkpoint

__all__ = ["STAGES", "STAGE_DIRS", "plan_runs", "stage_runs", "stage_seeds", "checkpointed_runs",
           "preset_run_config", "reproduce", "machine_info", "PRESET_KEYS"]

STAGES = ("fig3", "fig4", "fig5", "fig6", "table2", "results")
STAGE_DIRS = {"fig3": "fig3_candidates", "fig4": "fig4_training", "fig5": "fig5_controllers",
              "fig6": "fig6_selection", "table2": "table2"}
PRESET_KEYS = ("name", "description", "seeds", "train_overrides", "agent_overrides", "agents", "sea_states",
               "controller", "eval", "fig3", "fig4", "fig5", "fig6", "table2", "results_md", "docs_dir")
TABLE2_POLICIES = ("per_controller", "shared")
#: Stages that read a run's training curves only, never its checkpoint.
CURVES_ONLY_STAGES = ("fig4",)


def _check_preset(p: Mapping, stages: Sequence[str] = STAGES) -> None:
    """Refuse a bad preset before anything runs, naming ``preset.<key>``; each stage's section is
    checked when ``stages`` holds that stage (its keys and values; unknown keys in any section)."""
    unknown = sorted(set(p) - set(PRESET_KEYS))
    if unknown:
        raise ValueError(f"unknown preset key(s) {unknown}; allowed: {sorted(PRESET_KEYS)}")
    for key in ("name", "seeds", "agents", "sea_states", "controller"):
        if key not in p:
            raise ValueError(f"preset.{key} is required")
    seeds = p["seeds"]
    if not seeds or not all(is_int(s) for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"preset.seeds must be a non-empty list of distinct integers, got {seeds!r}")
    for agent in ("diffusion_td3", "td3"):
        if agent not in p["agents"]:
            raise ValueError(f"preset.agents must hold diffusion_td3 and td3 (Figs. 4 and 6), got {p['agents']}")
    overridden = sorted(set(p.get("agent_overrides") or {}) - set(p["agents"]))
    if overridden:  # a misspelled agent's overrides would silently apply to no run
        raise ValueError(f"unknown preset.agent_overrides key(s) {overridden}; allowed: the agents "
                         f"{list(p['agents'])}")
    seas, ctrls = _options("sea_state"), _options("controller")
    _check_value("preset.sea_states", p["sea_states"], *_names(seas))
    _check_value("preset.controller", p["controller"], lambda v: v in ctrls, f"one of {ctrls}")
    # every stage's settings before any training: a bad one would otherwise surface hours later
    schema = _stage_schema(seas, ctrls)
    for stage, keys in schema.items():
        section = p.get(stage) or {}
        unknown = sorted(set(section) - set(keys))
        if unknown:
            raise ValueError(f"unknown preset.{stage} key(s) {unknown}; allowed: {sorted(keys)}")
        if stage != "eval" and stage not in stages:
            continue
        for key, (ok, allowed, required) in keys.items():
            if key in section:
                _check_value(f"preset.{stage}.{key}", section[key], ok, allowed)
            elif required:
                raise ValueError(f"preset.{stage}.{key} is required ({allowed})")
    eval_seed = (p.get("eval") or {}).get("seed", 10_000)
    if eval_seed in seeds:  # env i of a batch seeded s draws stream splitmix64(s) + i (oceandiv.rng.env_seeds)
        raise ValueError(f"preset.eval.seed={eval_seed} is one of preset.seeds {list(seeds)}: the experiments "
                         "would evaluate on that run's training envs; pick an eval seed outside the training seeds")
    if "fig4" in stages:
        from oceandiv.experiments.fig4_training import end_episodes

        # the settling test needs the first window and the end-of-training episodes apart: else the
        # stage fails once every run is trained
        f = p.get("fig4") or {}
        n = min(int(preset_run_config(r, p)["train"]["episodes"]) for r in stage_runs("fig4", p))
        window, frac = min(int(f.get("window", 10)), n), float(f.get("final_frac", 0.1))
        tail = end_episodes(n, frac)
        if window + tail > n:
            raise ValueError(f"preset.fig4.window={f.get('window', 10)} and preset.fig4.final_frac={frac} (the last "
                             f"{tail} episodes) do not fit the shortest run's {n} episodes: window + last episodes must be "
                             f"<= {n}")
    if "fig3" in stages:
        from oceandiv.experiments.candidates import stage_steps

        # against the denoising steps of the run Fig. 3 reads, as composed for its training
        rc = preset_run_config(RunSpec("diffusion_td3", p["fig3"]["sea_state"], p["controller"], p["seeds"][0]), p)
        try:
            stage_steps(list(p["fig3"]["stages"]), int(rc["agent"]["diffusion"]["n_steps"]))
        except ValueError as e:
            raise ValueError(f"preset.fig3.{e}") from None


def _options(group: str) -> list[str]:
    """The options of a config group: the names of ``conf/<group>/*.yaml``."""
    from oceandiv.config import CONF_DIR

    return sorted(f.stem for f in (CONF_DIR / group).glob("*.yaml"))


def _check_value(key: str, value, ok: Callable[[object], bool], allowed: str) -> None:
    if not ok(value):
        raise ValueError(f"{key} must be {allowed}, got {value!r}")


def _int_at_least(lo: int):
    return lambda v: is_int(v) and v >= lo, f"an integer >= {lo}"


def _names(options: Sequence[str]):
    return (lambda v: isinstance(v, (list, tuple)) and len(v) > 0 and all(x in options for x in v),
            f"a non-empty list of {list(options)}")


def _stage_schema(seas: Sequence[str], ctrls: Sequence[str]) -> dict:
    """``stage -> key -> (check, allowed, required)``; keys with defaults in the stage code are optional."""
    from oceandiv.experiments.candidates import STAGE_OUTPUTS

    sea = (lambda v: v in seas, f"one of {list(seas)}")
    seeds = (lambda v: v is None or (isinstance(v, (list, tuple)) and len(v) > 0 and len(set(v)) == len(v)
                                     and all(is_int(x) for x in v)),
             "null (preset.seeds) or a non-empty list of distinct integers (training seeds)")
    return {
        "eval": {"seed": (*_int_at_least(0), False),
                 "episode_s": (lambda v: v is None or (is_real(v) and v > 0), "null or a number > 0", False)},
        "fig3": {"sea_state": (*sea, True), "start_steps": (*_int_at_least(0), True),
                 "steps": (*_int_at_least(1), True),
                 "stages": (lambda v: isinstance(v, (list, tuple)) and len(v) > 0, "a non-empty list", True),
                 "stage_output": (lambda v: v in STAGE_OUTPUTS, f"one of {list(STAGE_OUTPUTS)}", False)},
        "fig4": {"seeds": (*seeds, False), "window": (*_int_at_least(1), False),
                 "final_frac": (lambda v: is_real(v) and 0 < v <= 1,
                                "a fraction in (0, 1]", False),
                 "settle_tol": (lambda v: is_real(v) and v > 0,
                                "a number > 0 (the settling band, a fraction of the curve's change)", False)},
        "fig5": {"sea_state": (*sea, True), "controllers": (*_names(ctrls), True),
                 "seeds": (*_int_at_least(1), True), "episodes": (*_int_at_least(1), True)},
        "fig6": {"sea_state": (*sea, True), "n_starts": (*_int_at_least(1), True)},
        "table2": {"sea_states": (*_names(seas), True), "controllers": (*_names(ctrls), True),
                   "policy": (lambda v: v in TABLE2_POLICIES, f"one of {list(TABLE2_POLICIES)}", False),
                   "seeds": (*_int_at_least(1), True), "episodes": (*_int_at_least(1), True)},
    }


def stage_seeds(stage: str, preset: Mapping) -> list[int]:
    """The training seeds ``stage`` reads: ``preset.fig4.seeds`` for Fig. 4 when set, else ``preset.seeds``."""
    if stage == "fig4" and (preset.get("fig4") or {}).get("seeds") is not None:
        return list(preset["fig4"]["seeds"])
    return list(preset["seeds"])


def stage_runs(stage: str, preset: Mapping) -> list[RunSpec]:
    """The training runs ``stage`` reads, in a stable order."""
    seeds, ctrl = stage_seeds(stage, preset), preset["controller"]
    s0 = seeds[0]
    if stage == "fig3":
        return [RunSpec("diffusion_td3", preset["fig3"]["sea_state"], ctrl, s0)]
    if stage == "fig4":
        return [RunSpec(a, s, ctrl, seed) for s in preset["sea_states"] for a in preset["agents"] for seed in seeds]
    if stage == "fig5":
        return [RunSpec("diffusion_td3", preset["fig5"]["sea_state"], ctrl, s0)]
    if stage == "fig6":
        sea = preset["fig6"]["sea_state"]
        return [RunSpec("diffusion_td3", sea, ctrl, s0), RunSpec("td3", sea, ctrl, s0)]
    if stage == "table2":
        t = preset["table2"]
        ctrls = t["controllers"] if t.get("policy", "per_controller") == "per_controller" else [ctrl]
        return [RunSpec("diffusion_td3", sea, c, seed) for sea in t["sea_states"] for c in ctrls for seed in seeds]
    if stage == "results":
        return []
    raise ValueError(f"unknown stage {stage!r}; stages: {list(STAGES)}")


def plan_runs(stages: Sequence[str], preset: Mapping) -> list[RunSpec]:
    """Union of the runs the stages need (first-needed order, TD3 runs of a condition after diffusion's)."""
    return list(dict.fromkeys(spec for st in stages for spec in stage_runs(st, preset)))


def checkpointed_runs(stages: Sequence[str], preset: Mapping) -> dict[RunSpec, list[str]]:
    """The runs of :func:`plan_runs` whose checkpoint a requested stage loads (every stage but Fig. 4's
    reads a policy), each with those stages; the others need only their training curves."""
    readers: dict[RunSpec, list[str]] = {}
    for st in stages:
        if st not in CURVES_ONLY_STAGES:
            for spec in stage_runs(st, preset):
                readers.setdefault(spec, []).append(st)
    return readers


#: The stages that compare lock-step episodes from one state (they refuse a policy whose episodes may end early).
FULL_EPISODE_STAGES = ("fig3", "fig5", "fig6", "table2")


def _check_stage_runs(stages: Sequence[str], preset: Mapping) -> None:
    """Refuse, before any training, a run config a requested stage would refuse after it (hours to
    days later at the paper's scale): episodes that may end early, or Fig. 6's ranking of the K
    diffusion candidates beside an included TD3 action."""
    for stage in stages:
        if stage not in FULL_EPISODE_STAGES:
            continue
        for spec in stage_runs(stage, preset):
            cfg = preset_run_config(spec, preset)
            if cfg["env"].get("terminate_on_collision", False):
                raise ValueError(f"preset.train_overrides / agent_overrides give run {spec.name} "
                                 f"env.terminate_on_collision=true, which stage {stage} refuses (it compares episodes "
                                 "that run to their full length)")
            if stage == "fig6" and spec.agent == "diffusion_td3" and cfg["agent"]["diffusion"].get("include_actor"):
                raise ValueError(f"preset overrides give run {spec.name} agent.diffusion.include_actor=true, which "
                                 "Fig. 6 refuses (it ranks the K diffusion candidates only)")


def preset_run_config(spec: RunSpec, preset: Mapping) -> dict:
    """The composed training config of ``spec`` under the preset: ``preset.train_overrides`` then
    ``preset.agent_overrides[spec.agent]``."""
    return run_config(spec, [*preset.get("train_overrides", []),
                             *(preset.get("agent_overrides") or {}).get(spec.agent, [])])


@dataclass(frozen=True)
class _RunState:
    """One run of the plan as ``out_dir`` holds it: whether it stands as it is (``why`` None) or why not."""

    spec: RunSpec
    run_dir: Path
    config: dict
    record: dict | None
    why: Unusable | None
    loaded_by: tuple[str, ...]  # the requested stages that load its checkpoint (none: curves only)


def _run_states(stages: Sequence[str], preset: Mapping, out: Path, *, fresh: bool = False) -> list[_RunState]:
    """The runs the stages need, in :func:`plan_runs` order, judged against ``out/runs/`` (``fresh``:
    as if none were there, what ``force`` retrains). A run only Fig. 4 reads stands without its
    checkpoint (e.g. curves copied back from a committed report)."""
    readers = checkpointed_runs(stages, preset)
    states = []
    for spec in plan_runs(stages, preset):
        cfg, run_dir = preset_run_config(spec, preset), out / "runs" / spec.name
        rec = None if fresh else read_run(run_dir)
        loaded_by = tuple(readers.get(spec, ()))
        why = unusable_because(rec, cfg, run_dir, need_checkpoint=bool(loaded_by))
        states.append(_RunState(spec, run_dir, cfg, rec, why, loaded_by))
    return states


def machine_info(device: str | None = None) -> dict:
    """What ran it: CPU model and count, OS, Python, torch, threads, accelerator, load average."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "device": str(device), "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    try:
        info["load_average_at_start"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    info["code"] = code_version()
    return info


def _group(name: str, choice: str) -> dict:
    return compose_config([f"{name}={choice}"])[name]


def _evaluated_controllers(names: Sequence[str], checkpoint: str | Path) -> dict[str, dict]:
    """The autopilot Fig. 5 / Table II swap in per controller name: the one ``checkpoint`` trained
    with keeps its own config (its gains as trained, ``controller.*`` train overrides included);
    the others come from ``conf/controller/``."""
    trained = dict(load_checkpoint(checkpoint, mmap=True)["config"]["controller"])
    return {c: trained if c == trained["name"] else _group("controller", c) for c in names}


class _Manifest:
    def __init__(self, out: Path):
        self.path = out / "manifest.json"
        self.data = json.loads(self.path.read_text()) if self.path.is_file() else {}

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.data, indent=2, default=str))
        tmp.replace(self.path)


def _stage_spec(stage: str, preset: Mapping, runs: Mapping[RunSpec, dict], device) -> dict:
    # finished_at tells a retrained run (same budget) from the one the outputs were made with
    used = {spec.name: {k: runs[spec].get(k) for k in ("episodes", "frames", "finished_at")}
            for spec in stage_runs(stage, preset)}
    # the code too: outputs of code since fixed are not "up to date" (the trained runs are checked by
    # their configs, not their code: retraining costs hours, a stage minutes)
    spec = {"settings": copy.deepcopy(preset.get(stage, {})), "controller": preset["controller"],
            "seeds": stage_seeds(stage, preset), "eval": copy.deepcopy(preset.get("eval", {})), "runs": used,
            "device": str(device), "code": code_version()}
    # Fig. 5 and Table II evaluate each autopilot a policy trained with by the run's own config and
    # the others from conf/controller/ (_evaluated_controllers): a retuned gain redoes them
    evaluated = (preset.get(stage) or {}).get("controllers") if stage in ("fig5", "table2") else None
    if evaluated:
        trained = {s.controller: runs[s]["config"]["controller"] for s in stage_runs(stage, preset)
                   if "config" in runs.get(s, {})}
        spec["controller_configs"] = {c: trained.get(c) or _group("controller", c) for c in evaluated}
    return spec


def _stage_done(stage_dir: Path, spec: dict) -> bool:
    path = stage_dir / "stage.json"
    if not path.is_file():
        return False
    rec = json.loads(path.read_text())
    return rec.get("spec") == json.loads(json.dumps(spec, default=str)) and all(
        Path(p).is_file() for p in rec.get("outputs", {}).values())


def _run_stage(stage: str, preset: Mapping, out: Path, run_dirs: Mapping[RunSpec, Path], device) -> dict[str, Path]:
    ev = preset.get("eval", {}) or {}
    eval_seed = int(ev.get("seed", 10_000))
    episode_s = ev.get("episode_s")
    stage_dir = out / STAGE_DIRS[stage]
    ckpt = lambda spec: checkpoint_path(run_dirs[spec])  # noqa: E731
    specs = stage_runs(stage, preset)
    if stage == "fig3":
        from oceandiv.experiments.fig3_candidates import candidate_stages_experiment

        f = preset["fig3"]
        return candidate_stages_experiment(ckpt(specs[0]), stage_dir, seed=eval_seed, start_steps=int(f["start_steps"]),
                                           steps=int(f["steps"]), stages=list(f["stages"]),
                                           stage_output=str(f.get("stage_output", "x")), device=device)
    if stage == "fig4":
        from oceandiv.experiments.fig4_training import training_curves_experiment

        f = preset.get("fig4", {}) or {}
        n_seeds = len(stage_seeds("fig4", preset))
        runs: dict = {}
        for spec in specs:
            runs.setdefault((spec.sea_state, spec.agent), []).append(run_dirs[spec])
        return training_curves_experiment(runs, stage_dir, window=int(f.get("window", 10)),
                                          final_frac=float(f.get("final_frac", 0.1)),
                                          settle_tol=float(f.get("settle_tol", 0.1)),
                                          title=f"training curves ({preset['controller']}), "
                                                + (f"mean ± std over {n_seeds} seeds" if n_seeds > 1 else "one seed"))
    if stage == "fig5":
        from oceandiv.experiments.fig5_controllers import controller_experiment

        f = preset["fig5"]
        ctrls = _evaluated_controllers(f["controllers"], ckpt(specs[0]))
        return controller_experiment(ckpt(specs[0]), ctrls, stage_dir, seeds=int(f["seeds"]),
                                     episodes=int(f["episodes"]), seed=eval_seed, episode_s=episode_s, device=device)
    if stage == "fig6":
        from oceandiv.experiments.fig6_selection import selection_experiment

        f = preset["fig6"]
        return selection_experiment(ckpt(specs[0]), ckpt(specs[1]), stage_dir, seed=eval_seed,
                                    n_starts=int(f["n_starts"]), episode_s=episode_s, device=device)
    if stage == "table2":
        from oceandiv.experiments.table2 import Table2Cell, evaluate_table2

        t = preset["table2"]
        shared = t.get("policy", "per_controller") == "shared"
        cells = []
        for sea in t["sea_states"]:
            for c in t["controllers"]:
                trained = preset["controller"] if shared else c
                ck = [ckpt(RunSpec("diffusion_td3", sea, trained, seed)) for seed in preset["seeds"]]
                # each seed's policy keeps its own autopilot where c is the one it trained with
                swap = {} if c == trained else {"controller": _group("controller", c)}
                cells.append(Table2Cell(c, sea, ck, overrides=swap, trained_with=trained))
        return evaluate_table2(cells, stage_dir, seeds=int(t["seeds"]), episodes=int(t["episodes"]), seed=eval_seed,
                               episode_s=episode_s, device=device)
    raise ValueError(f"unknown stage {stage!r}")


def _check_trainable(states: Sequence[_RunState]) -> None:
    """Build every run to be trained as its Trainer will (:func:`~oceandiv.training.loop.check_run_config`):
    a bad override in the preset fails now, not after the runs before it have trained for hours."""
    from oceandiv.training.loop import check_run_config

    for r in states:
        if r.why is not None:
            check_run_config(r.config, f"run {r.spec.name} (preset.train_overrides, preset.agent_overrides."
                                       f"{r.spec.agent})")


def _print_plan(stages: Sequence[str], preset: Mapping, out: Path, log: Callable[[str], None]) -> dict:
    """Log (and return) the runs the stages need, their budget and whether ``out`` already holds them
    (the runs to train checked as :func:`_check_trainable` does)."""
    plan = []
    states = _run_states(stages, preset, out)
    _check_trainable(states)
    for r in states:
        rc = r.config
        frames = int(rc["train"]["episodes"]) * int(round(float(rc["env"]["episode_s"]) / float(rc["env"]["rl_dt_s"])))
        state = ("complete" if r.loaded_by else "complete (curves)") if r.why is None else r.why.reason
        plan.append({"run": r.spec.name, "episodes": rc["train"]["episodes"], "frames": frames,
                     "updates_per_step": rc["train"]["updates_per_step"], "state": state})
        log(f"{r.spec.name}: {rc['train']['episodes']} episodes, {frames} frames, "
            f"{rc['train']['updates_per_step']} updates/frame [{state}]")
    log(f"{len(plan)} runs, {sum(r['frames'] for r in plan)} frames; stages {list(stages)} -> {out}")
    return {"plan": plan}


def _drop_unread_runs(runs: dict, out: Path, states: Sequence[_RunState], log: Callable[[str], None]) -> None:
    """Remove from the manifest's ``runs`` those neither this invocation's plan nor any stage's outputs
    read (e.g. after a rerun with fewer seeds), so the report does not count them in its setup and
    compute; their directories stay. Kept all when a stage directory has no ``stage.json`` (outputs
    copied in from elsewhere): which runs those read is unknown."""
    read = {r.spec.name for r in states}
    for d in STAGE_DIRS.values():
        if (out / d).is_dir():
            path = out / d / "stage.json"
            if not path.is_file():
                return
            read |= set(json.loads(path.read_text()).get("spec", {}).get("runs", {}))
    dropped = [name for name in runs if name not in read]
    for name in dropped:
        del runs[name]
    if dropped:
        log(f"[manifest] runs no stage reads any more, dropped from the manifest (their directories stay): {dropped}")


def reproduce(cfg: Mapping, *, command: str | None = None, log: Callable[[str], None] = print) -> dict:
    """Run the reproduction described by ``cfg`` (the composed ``conf/reproduce.yaml``): keys
    ``preset``, ``out_dir``, ``stages``, ``train`` (False: fail on a missing run instead of
    training it), ``train_jobs`` (runs trained at once, each in its own process), ``force``
    (recompute the requested stages and, with ``train``, retrain the runs they need; the other
    stages' folders and manifest records stay), ``plan_only`` (only list the runs),
    ``device``, ``threads``. Returns the manifest (also written to
    ``<out_dir>/manifest.json``)."""
    from oceandiv.config import bool_setting, names_setting, path_setting, resolve_device, set_threads

    preset = copy.deepcopy(dict(cfg["preset"]))
    stages = names_setting(cfg, "stages", STAGES)
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise ValueError(f"unknown stage(s) {bad}; stages: {list(STAGES)}")
    _check_preset(preset, stages)
    _check_stage_runs(stages, preset)
    out = path_setting(cfg, "out_dir")
    force = bool_setting(cfg, "force", False)
    train = bool_setting(cfg, "train", True)
    # a whole float (train_jobs=2.0) counts, as for the other recipe keys
    jobs = int_setting({"train_jobs": cfg.get("train_jobs", 1)}, "train_jobs", minimum=1)
    set_threads(cfg.get("threads", 1))
    device = resolve_device(cfg.get("device", "cpu"))
    if bool_setting(cfg, "plan_only", False):  # after the checks: a plan is of a run that could start
        return _print_plan(stages, preset, out, log)
    states = _run_states(stages, preset, out, fresh=force and train)
    if train:
        _check_trainable(states)
    run_dirs = {r.spec: r.run_dir for r in states}
    configs = {r.spec: r.config for r in states}
    records: dict[RunSpec, dict] = {}
    # Which runs stand as they are, before anything is written: a refused call leaves the manifest alone.
    usable, to_train = [], []
    for r in states:
        kind = r.why.kind if r.why else None
        if kind is None:  # complete (with its checkpoint where a stage loads it): nothing to train
            usable.append(r)
        elif not train:
            raise ValueError(f"run {r.spec.name} in {out / 'runs'} is {r.why}, and train=false")
        elif kind == "other_config":
            # ensure_trained refuses it too, but only when it reaches it: after the runs before it trained
            raise ValueError(f"run {r.spec.name} in {out / 'runs'} is {r.why}; delete {r.run_dir}, pass "
                             "force=true to retrain the requested stages' runs, or choose another out_dir")
        elif kind == "no_checkpoint" or kind == "short" and not checkpoint_path(r.run_dir).is_file():
            # finished, but its checkpoint is gone: retraining it from scratch (to load its policy, or to
            # extend it to more episodes) would silently replace its curves and cost its whole budget
            need = (f"which stage(s) {list(r.loaded_by)} load" if kind == "no_checkpoint" else
                    f"so it cannot be continued to more episodes ({r.why})")
            raise ValueError(f"run {r.spec.name} in {out / 'runs'} is complete but without its checkpoint, {need}; "
                             f"delete {r.run_dir} to retrain it from scratch, or request only stages that read "
                             f"training curves ({list(CURVES_ONLY_STAGES)}) with the budget it was trained with")
        else:
            to_train.append(r.spec)

    man = _Manifest(out)
    if force:
        # only the records of what this call redoes: the other stages' folders stay, and their
        # records (commit, wall time, outputs) still describe them in the report
        for stage in stages:
            man.data.get("stages", {}).pop(stage, None)
            if stage in STAGE_DIRS:  # with its record: a call failing before the stage reruns must not skip it
                (out / STAGE_DIRS[stage] / "stage.json").unlink(missing_ok=True)
        for r in states:
            man.data.get("runs", {}).pop(r.spec.name, None)
        if not set(man.data.get("stages", {})) - {"results"}:  # nothing computed earlier remains (the
            man.data = {}                                      # report is regenerated): a fresh record
    now = time.strftime("%Y-%m-%d %H:%M:%S")
    man.data.setdefault("started", now)
    # the invocations recorded here, in order: a report combining stages (or runs) of several names them
    history = man.data.setdefault("invocations", [{"command": man.data["command"], "at": man.data.get(
        "last_invocation"), "stages": None}] if man.data.get("command") else [])
    invocation = {"command": command, "at": now, "stages": list(stages), "finished": None}
    history.append(invocation)
    man.data.update(preset=preset, command=command, machine=machine_info(str(device)), last_invocation=now)
    man.data.setdefault("runs", {})
    man.data.setdefault("stages", {})
    man.save()
    t_all = time.perf_counter()

    def note_run(spec: RunSpec, r: dict) -> None:
        records[spec] = r
        man.data["runs"][spec.name] = {"spec": {"agent": spec.agent, "sea_state": spec.sea_state,
                                                "controller": spec.controller, "seed": spec.seed},
                                       "status": r["status"], "episodes": r["episodes"], "frames": r["frames"],
                                       "updates": r["updates"], "wall_s": r["wall_s"], "code": r.get("code"),
                                       "commands": r.get("commands"),
                                       "train": {k: r["config"]["train"][k] for k in ("episodes", "updates_per_step",
                                                                                     "warmup_frames")},
                                       "env": {k: r["config"]["env"][k] for k in ("n_envs", "episode_s",
                                                                                 "compile_physics")},
                                       "diffusion_steps": r["config"]["agent"].get("diffusion", {}).get("n_steps")}
        man.save()

    for r in usable:
        log(f"[train] {r.spec.name}: done ({r.record['episodes']} episodes), skipped"
            + ("" if r.loaded_by else " (training curves: all the requested stages read)"))
        note_run(r.spec, {**r.record, "status": "skipped"})
    if to_train and jobs > 1:
        train_parallel({s: configs[s] for s in to_train}, run_dirs, jobs=jobs, force=force, log=log, on_done=note_run,
                       command=command)
    else:
        for i, spec in enumerate(to_train):
            log(f"[run {i + 1}/{len(to_train)}]")
            note_run(spec, ensure_trained(configs[spec], run_dirs[spec], force=force, log=log, name=spec.name,
                                          command=command))

    for stage in stages:
        if stage == "results":
            continue
        stage_dir = out / STAGE_DIRS[stage]
        spec = _stage_spec(stage, preset, records, device)
        if not force and _stage_done(stage_dir, spec):
            log(f"[{stage}] up to date, skipped ({stage_dir})")
            man.data["stages"].setdefault(stage, {})["status"] = "skipped"
            man.save()
            continue
        if force and stage_dir.exists():
            shutil.rmtree(stage_dir)
        # outputs rewritten in place: a run that fails half-way must not leave them beside the old
        # settings' record, which would pass them as up to date for those settings
        (stage_dir / "stage.json").unlink(missing_ok=True)
        log(f"[{stage}] running -> {stage_dir}")
        t0 = time.perf_counter()
        outputs = _run_stage(stage, preset, out, run_dirs, device)
        wall = time.perf_counter() - t0
        outputs = {k: str(v) for k, v in outputs.items()}
        (stage_dir / "stage.json").write_text(json.dumps({"spec": spec, "outputs": outputs, "wall_s": wall},
                                                         indent=2, default=str))
        # the commit that computed this stage: `machine` describes the latest invocation, which may
        # have skipped every stage
        man.data["stages"][stage] = {"status": "done", "wall_s": wall, "outputs": outputs, "seeds": spec["seeds"],
                                     "finished_at": time.strftime("%Y-%m-%d %H:%M:%S"),
                                     "code": man.data["machine"].get("code")}
        man.save()
        log(f"[{stage}] done in {wall:.0f} s: " + ", ".join(sorted(Path(v).name for v in outputs.values())))

    _drop_unread_runs(man.data["runs"], out, states, log)
    man.data["last_invocation_wall_s"] = time.perf_counter() - t_all
    man.data["finished"] = invocation["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    man.save()
    if "results" in stages:
        from oceandiv.experiments.results_md import report_targets, write_results_md

        path = write_results_md(out, *report_targets(preset, out))
        man.data["stages"]["results"] = {"status": "done", "outputs": {"md": str(path)}}
        man.save()
        log(f"[results] wrote {path}")
    return man.data
