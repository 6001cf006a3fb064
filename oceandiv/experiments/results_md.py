"""RESULTS.md, generated from a reproduction's results directory (no number typed by hand).

:func:`write_results_md` reads ``manifest.json`` (preset, command, machine, runs and their
budgets and wall times) and the stages' CSVs (``table2/table2.csv``, ``fig4_training/fig4_final.csv``,
``fig5_controllers/fig5_errors.csv``, ``fig6_selection/fig6_metrics.csv``,
``fig3_candidates/fig3_stages.csv``), and writes one Markdown file with the setup, every table
beside the paper's values (:mod:`oceandiv.experiments.paper`), the figures, and a section on where
and why the numbers differ, whose statements are computed from the same files. A missing stage
becomes a line saying so, not an error. With ``docs_dir`` the figures are copied there (the
results directory is not under version control) and linked from the Markdown.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

from oceandiv.checks import is_real
from oceandiv.config import ABSENT_MEANS, time_hidden_of
from oceandiv.experiments.io import read_csv
from oceandiv.experiments.pipeline import STAGE_DIRS
from oceandiv.experiments.paper import PAPER_BUDGET, PAPER_FIG5_S_SURFACE, PAPER_FIG6, PAPER_SOURCE, PAPER_TABLE2
from oceandiv.experiments.stats import paired_separated, welch_separated
from oceandiv.experiments.table2 import TABLE2_METRICS, CONTROLLER_NAMES, SEA_NAMES, format_value, table2_markdown
from oceandiv.training.evaluation import summarize

__all__ = ["write_results_md", "results_markdown", "FIGURES"]

#: stage folder -> figure PNGs it writes (copied to ``docs_dir``).
FIGURES = {"fig3_candidates": ("fig3_candidates_2d.png", "fig7_candidates_3d.png"),
           "fig4_training": ("fig4_training_curves.png",),
           "fig5_controllers": ("fig5_tracking.png",),
           "fig6_selection": ("fig6_selection.png",)}

_LABELS = {"sdr_mbps": "SDR (Mbit/s)", "ec_w": "EC (W)", "ssn": "SSN", "expected_q": "E[Q]",
           "yaw_err_mean": "yaw mean abs err (rad)", "yaw_err_std": "yaw std abs err (rad)", "yaw_mse": "yaw MSE (rad²)",
           "depth_err_mean": "depth mean abs err (m)", "depth_err_std": "depth std abs err (m)",
           "depth_mse": "depth MSE (m²)", "fin_tv": "fin TV (rad)",
           "yaw_err_mean_moving": "yaw mean abs err under way (rad)", "yaw_err_std_moving": "yaw std abs err under way (rad)",
           "depth_err_mean_moving": "depth mean abs err under way (m)",
           "depth_err_std_moving": "depth std abs err under way (m)",
           "yaw_ref_rate": "yaw ref rate (rad/s)", "depth_ref_rate": "depth ref rate (m/s)"}


def _pm(mean, std) -> str:
    return f"{format_value(float(mean))} ± {format_value(float(std))}"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _read(path: Path) -> list[dict] | None:
    try:
        rows = read_csv(path)
    except (FileNotFoundError, OSError):
        return None
    return rows or None


def _missing(stage: str, path: Path) -> str:
    what = "holds no rows" if path.is_file() else "is missing"
    return f"*Not in this reproduction: `{path}` {what} (run the `{stage}` stage).*\n"


def _open_section(title: str, stage: str, path: Path) -> tuple[list[str], list | None]:
    """A section's first lines and its stage CSV's rows; rows None (and the lines saying the stage
    is missing) when ``path`` has not been written."""
    rows = _read(path)
    return ([title, ""] if rows is not None else [title, "", _missing(stage, path)]), rows


def _by(rows: Sequence[Mapping], *keys: str) -> dict:
    return {tuple(r[k] for k in keys): r for r in rows}


def _by_list(rows: Sequence[Mapping], *keys: str) -> dict:
    """Rows grouped (in first-seen order) by the values of ``keys``."""
    out: dict = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys) if len(keys) > 1 else r[keys[0]], []).append(r)
    return out


class _Fig:
    """A figure's markdown: the stage's PNG, copied into ``docs_dir`` when given; a report regenerated
    from its copied inputs (``<docs_dir>/data``, which hold no figures) links the copy already in
    ``docs_dir``. The caption names the folder the stage wrote the PNG and PDF to (its ``stage.json``)."""

    def __init__(self, results: Path, md_path: Path, docs_dir: Path | None):
        self.results, self.md_dir, self.docs = results, md_path.parent, docs_dir

    def __call__(self, stage_dir: str, name: str, caption: str) -> str:
        src = self.results / stage_dir / name
        copied = self.docs / name if self.docs is not None else None
        if src.is_file():
            dst = src
            if copied is not None:
                self.docs.mkdir(parents=True, exist_ok=True)
                if not copied.exists() or not copied.samefile(src):
                    shutil.copyfile(src, copied)
                dst = copied
        elif copied is not None and copied.is_file() and self._from_copied_inputs():
            dst = copied  # not for a results directory that lost its PNG: that would show an older figure
        else:
            return f"*Figure `{name}` missing.*\n"
        rel = os.path.relpath(dst, self.md_dir)
        return (f"![{caption}]({rel})\n\n*{caption}* (`{name}`, PDF beside it in "
                f"`{_shown_path(self._written_to(stage_dir, name), self.md_dir)}`)\n")

    def _from_copied_inputs(self) -> bool:
        try:
            return self.results.resolve() == (self.docs / "data").resolve()
        except OSError:
            return False

    def _written_to(self, stage_dir: str, name: str) -> Path:
        """The folder the stage wrote ``name`` to, from its ``stage.json`` outputs, else ``results/stage_dir``."""
        rec = _read_json(self.results / stage_dir / "stage.json") or {}
        for value in (rec.get("outputs") or {}).values():
            if isinstance(value, str) and Path(value).name == name:
                return Path(value).parent
        return self.results / stage_dir


def _shown_path(path: Path, md_dir: Path) -> str:
    """``path`` relative to the report's folder when it lies below it (``results/large/...``), else
    relative to the checkout this package runs from when below it (an absolute ``out_dir`` in the
    repository reads as the relative one, ``results/paper_es``), else as given."""
    for base in (md_dir, Path(__file__).resolve().parents[2]):
        try:
            if path.resolve() != base.resolve() and path.resolve().is_relative_to(base.resolve()):
                return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()
        except (OSError, ValueError):
            pass
    return str(path)


def _ranked(stats: Mapping[str, Mapping], best, units: Mapping[str, Mapping] | None = None
            ) -> tuple[list[str], str | None, bool]:
    """``(leaders, runner_up, separated)`` of ``{name: {"mean", "std", "n"}}`` under ``best`` (max or
    min of the means): all names tied at the best mean, the closest cell the t-test at 5 % does
    not separate from the leader (the next best when it separates them all), and whether it
    separates the leader from every other cell (a third cell with a wide spread can stay
    unseparated where the next best is). The test is Welch's
    (:func:`oceandiv.experiments.stats.welch_separated`, from each cell's population std over its n
    values), or with ``units`` (``name -> {unit: value}``, the cells measured on the same units:
    :func:`_shared_units`) the paired test over the units' differences
    (:func:`oceandiv.experiments.stats.paired_separated`). A tie, an unseparated gap or a cell of a
    single value claims no order."""
    means = {k: float(v["mean"]) for k, v in stats.items()}
    top = best(means.values())
    leaders = [k for k, m in means.items() if math.isclose(m, top, rel_tol=1e-9, abs_tol=1e-12)]
    rest = [k for k in means if k not in leaders]
    if not rest:
        return leaders, None, False
    runner = best(rest, key=means.get)
    if len(leaders) > 1:
        return leaders, runner, False

    def cell(k):
        return means[k], float(stats[k].get("std", 0.0)), int(stats[k].get("n", 1))

    def apart(a, b):
        if units is not None:
            return paired_separated([units[a][u] - units[b][u] for u in units[a]])
        return welch_separated(*cell(a), *cell(b))

    unseparated = [k for k in sorted(rest, key=means.get, reverse=best is max) if not apart(leaders[0], k)]
    return leaders, (unseparated[0] if unseparated else runner), not unseparated


def _order_note(prefix: str, stats: Mapping[str, Mapping], best, paper_choice: str | None, name,
                units: Mapping[str, Mapping] | None = None) -> str:
    """A Table II / Fig. 5 statement: which of ``stats`` is best (``best``: max or min), said only as far
    as ties and the spread allow (``units``: paired, see :func:`_ranked`), and whether it agrees with
    the paper's ``paper_choice``."""
    # a cell without a finite mean (a NaN in its CSV) cannot be ranked: left out, and said so
    unranked = [k for k, v in stats.items() if not (is_real(v.get("mean")))]
    stats = {k: v for k, v in stats.items() if k not in unranked}
    left_out = (f" ({', '.join(name(k) for k in unranked)}: no finite mean, not ranked)" if unranked else "")
    if len(stats) < 2:
        return f"{prefix}: fewer than two cells with a finite mean, no order{left_out}."
    if units is not None:
        units = {k: v for k, v in units.items() if k in stats}
    prefix += left_out
    leaders, runner, separated = _ranked(stats, best, units)
    word = "lowest" if best is min else "highest"
    paper = f"; paper {name(paper_choice)}" if paper_choice else ""
    value = format_value(float(stats[leaders[0]]["mean"]))
    if len(leaders) > 1:
        return f"{prefix}: ours tied, {' and '.join(name(k) for k in leaders)} at {value}{paper} (no order to compare)."
    if not separated:
        return (f"{prefix}: {word} ours {name(leaders[0])} ({value}), not separated from "
                f"{name(runner)} ({format_value(float(stats[runner]['mean']))}) by the t-test: not "
                f"distinguishable{paper}.")
    agrees = "" if not paper_choice else (" (agrees)" if leaders[0] == paper_choice else " (differs)")
    return f"{prefix}: {word} ours {name(leaders[0])} ({value}){paper}{agrees}."


def _shared_units(rows: Sequence[Mapping] | None, name, unit, metric: str, stats: Mapping[str, Mapping],
                  source: str) -> dict | None:
    """``cell -> {unit: value}`` of ``metric`` from per-episode ``rows`` for the cells of ``stats``
    (``name(row)`` a row's cell, ``unit(row)`` its unit: an env seed and episode, a start state),
    when every cell was measured once on each of the same two or more units; else None (Welch's
    test then). Each cell's mean over its units must be its ``stats`` mean: per-episode rows of
    another run than the summary's raise instead of pairing the wrong values (``source`` names them)."""
    if not rows or any(metric not in r for r in rows[:1]):
        return None
    per: dict = {}
    for r in rows:
        k = name(r)
        if k in stats:
            u = unit(r)
            if u in per.setdefault(k, {}):
                return None  # a unit measured twice: no one-to-one pairing
            v = r[metric]
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return None  # a missing or non-finite value: nothing to pair it with (Welch's from the summary)
            per[k][u] = float(v)
    if set(per) != set(stats) or len({frozenset(v) for v in per.values()}) != 1 or len(next(iter(per.values()))) < 2:
        return None
    for k, v in per.items():
        mean, want = sum(v.values()) / len(v), float(stats[k]["mean"])
        if not math.isclose(mean, want, rel_tol=1e-6, abs_tol=1e-9):
            raise ValueError(f"{source}: {k}'s {metric} averages {mean!r} over its {len(v)} rows, but the summary "
                             f"it belongs to says {want!r}: the per-episode file is from another run")
    return per


def _paired_over(pairs: Mapping | None, units: str) -> str:
    """A note's " (paired t-test over the n <units>)", or nothing when the cells were not paired."""
    return f" (paired t-test over the {len(next(iter(pairs.values())))} {units})" if pairs else ""


def _ratio(x: float) -> str:
    """Two decimals, or two significant digits below 0.1 (our SDR is ~100x below the paper's)."""
    return f"{x:.2f}" if abs(x) >= 0.1 or x == 0 else f"{x:.2g}"


def _hours(s: float) -> str:
    return f"{s / 3600:.2f} h" if s >= 3600 else f"{s / 60:.1f} min"


#: agent.diffusion settings RESULTS.md states, read from the runs' configs (defaults change between versions).
_DIFFUSION_SETTINGS = ("target", "precondition", "n_candidates", "n_steps", "method", "ddim_eta", "select_mode",
                       "include_actor", "time_hidden")


def _run_configs(runs: Mapping, results: Path) -> dict[str, dict]:
    """The training config of each run of ``runs`` whose ``runs/<name>/run.json`` is there."""
    out = {}
    for name in runs:
        rec = results / "runs" / name / "run.json"
        cfg = json.loads(rec.read_text()).get("config") if rec.is_file() else None
        if cfg:
            out[name] = cfg
    return out


def _agent_settings(runs: Mapping, results: Path) -> str:
    """One line with the diffusion-TD3 settings of the runs, from their ``run.json`` configs."""
    seen: dict = {}
    for name, cfg in _run_configs(runs, results).items():
        agent = cfg.get("agent", {})
        if agent.get("name") != "diffusion_td3":
            continue
        d = {**agent.get("diffusion", {})}
        d["time_hidden"] = time_hidden_of(d)  # the width the run trained, also for configs without the key
        key = tuple((k, d.get(k)) for k in _DIFFUSION_SETTINGS if k in d)
        seen.setdefault(key, []).append(name)
    if not seen:
        return ""
    text = "; ".join(" ".join(f"{k}={v}" for k, v in key) + (f" ({len(names)} runs)" if len(seen) > 1 else "")
                     for key, names in seen.items())
    return f"- diffusion-TD3 settings (`agent.diffusion`, from the runs' configs): `{text}`"


def _exploration_at_end(runs: Mapping, results: Path) -> str:
    """The exploration noise each agent had reached when its runs stopped, from the runs' configs and
    frames: diffusion-TD3's proposal noise scale sigma (``NoiseScaleSchedule``) and TD3's Gaussian
    exploration sigma (the same linear law). Both schedules count frames, so a run shorter than their
    decay stops before their end values."""
    from oceandiv.modules.diffusion_actor import NoiseScaleSchedule

    seen: dict[str, dict] = {}
    for name, cfg in _run_configs(runs, results).items():
        a = cfg.get("agent", {})
        frames = int(runs[name].get("frames", 0))
        if a.get("name") == "diffusion_td3":
            d = a.get("diffusion", {})
            start, end, span = float(d["noise_scale_start"]), float(d["noise_scale_end"]), int(d["noise_decay_frames"])
            value = NoiseScaleSchedule(start, end, span).value(frames)
            what = "proposal noise scale"
        elif a.get("name") == "td3":
            start, end = float(a["exploration_sigma"]), float(a["exploration_sigma_end"])
            span = int(a["exploration_anneal_frames"])
            value = NoiseScaleSchedule(start, end, span).value(frames)
            what = "exploration sigma"
        else:
            continue
        seen.setdefault(a["name"], {"what": what, "schedule": set(), "values": set()})
        seen[a["name"]]["schedule"].add((start, end, span))
        seen[a["name"]]["values"].add(round(value, 3))
    parts = []
    for agent, v in seen.items():
        values = sorted(v["values"])
        shown = format_value(values[0]) if len(values) == 1 else f"{format_value(values[0])}-{format_value(values[-1])}"
        sched = "; ".join(f"{format_value(a)} -> {format_value(b)} over {c} frames" for a, b, c in sorted(v["schedule"]))
        parts.append(f"{agent} {v['what']} {shown} ({sched})")
    return ("- Exploration noise where training stopped: " + ", ".join(parts)) if parts else ""


def _code_line(what: str, groups: Mapping[str, list[str]], count_one: bool) -> str:
    """``- Code of the <what>: ...`` from ``{commit label: names}``, in first-seen order: one group is
    named alone (with its count when ``count_one``), several each list their names."""
    if len(groups) == 1:
        (label, names), = groups.items()
        return f"- Code of the {what}: {label}" + (f" (all {len(names)})" if count_one else "")
    return f"- Code of the {what}: " + "; ".join(f"{label} ({', '.join(sorted(names))})"
                                                 for label, names in groups.items())


def _in_order(parts: Sequence) -> str:
    """What trained a run's parts (``run.json`` ``code`` or ``commands``), in order: ``a`` then ``b``."""
    return " then ".join(f"`{c}`" if c else "not recorded" for c in parts)


def _training_code(runs: Mapping) -> str:
    """Which commits trained the runs (``run.json`` ``code``, in order when a run was resumed by
    other code); runs from before the pipeline recorded it say so."""
    by_code: dict[str, list[str]] = {}
    for name, r in runs.items():
        by_code.setdefault(_in_order(r.get("code") or [None]), []).append(name)
    if not by_code:
        return "- Code of the training runs: no runs"
    if list(by_code) == ["not recorded"]:
        return (f"- Code of the training runs: not recorded (all {len(runs)} were trained before `run.json` "
                "recorded it)")
    return _code_line("training runs", by_code, count_one=True)


def _training_commands(runs: Mapping, man: Mapping) -> str:
    """The runs trained, in part or whole, by a command the manifest does not record (trained in
    another results directory and copied in), with their commands in order (``run.json``
    ``commands``); empty when every recorded command is the manifest's."""
    known = {inv.get("command") for inv in man.get("invocations") or []} | {man.get("command")}
    by_commands: dict[str, list[str]] = {}
    for name, r in runs.items():
        commands = r.get("commands") or []
        if any(c and c not in known for c in commands):
            by_commands.setdefault(_in_order(commands), []).append(name)
    if not by_commands:
        return ""
    return "- Runs trained by commands not among the manifest's (from their `run.json`): " + "; ".join(
        f"{cmds} ({', '.join(sorted(names))})" for cmds, names in by_commands.items())


def _experiments_code(stages: Mapping, machine: Mapping) -> str:
    """Which commits computed the stages (each stage's ``code``); stages recorded as done before the
    pipeline kept it per stage are attributed to the manifest's ``machine.code`` (the latest
    invocation's, which computed them), skipped ones without it to no commit."""
    def label(code: str | None) -> str:
        return f"commit `{code}`" if code else "commit not recorded"

    by_code: dict[str, list[str]] = {}
    for name, st in stages.items():
        if name != "results" and st.get("status") in ("done", "skipped"):
            # a skipped stage was computed by an earlier invocation, not by the one `machine` describes
            fallback = machine.get("code") if st.get("status") == "done" else None
            by_code.setdefault(label(st.get("code") or fallback), []).append(name)
    return _code_line("experiments", by_code or {label(machine.get("code")): []}, count_one=False)


def _commands(man: Mapping) -> str:
    """The invocations recorded in the manifest (``invocations``; manifests from before it kept only
    the latest ``command``), a command repeated in a row (a run resumed, say) shown once. Runs
    trained in another results directory and copied in are not among them."""
    shown: list[dict] = []
    for inv in man.get("invocations") or []:
        if shown and inv.get("command") == shown[-1]["command"]:
            shown[-1] = {**inv, "times": shown[-1]["times"] + 1, "stages": None}
        else:
            shown.append({**inv, "times": 1})
    if len(shown) <= 1:
        cmd = shown[0]["command"] if shown else man.get("command")
        return f"- Command: `{cmd}`" if cmd else "- Command: not recorded"

    def what(inv):
        at = inv.get("at") or "time not recorded"
        parts = [f"last at {at}, {inv['times']} invocations" if inv["times"] > 1 else str(at)]
        if inv.get("stages"):
            parts.append("stages " + ", ".join(inv["stages"]))
        if "finished" in inv and inv["finished"] is None:
            parts.append("did not finish")
        return "; ".join(parts)

    return "- Commands recorded in the manifest, in order: " + "; then ".join(
        (f"`{inv['command']}`" if inv.get("command") else "not recorded") + f" ({what(inv)})" for inv in shown)


def _fig4_seeds(man: Mapping) -> list | None:
    """The training seeds Fig. 4 was computed over where they differ from ``preset.seeds`` (the
    stage records them since ``fig4.seeds`` exists), else None."""
    seeds = ((man.get("stages") or {}).get("fig4") or {}).get("seeds")
    return seeds if seeds is not None and seeds != (man.get("preset") or {}).get("seeds") else None


def _setup(man: Mapping, results: Path) -> str:
    if not man:
        return f"*No usable `manifest.json` in `{results}`: setup unknown.*\n"
    p, m = man.get("preset", {}), man.get("machine", {})
    runs = man.get("runs", {})
    stages = man.get("stages", {})
    train_s = sum(float(r.get("wall_s", 0.0)) for r in runs.values())
    stage_s = sum(float(s.get("wall_s", 0.0)) for s in stages.values() if "wall_s" in s)
    out = ["## Setup", ""]
    out.append(_commands(man))
    out.append(f"- Preset: `{p.get('name')}`" + (f" — {p['description']}" if p.get("description") else ""))
    several = len({i.get("command") for i in man.get("invocations") or []}) > 1
    out.append(f"- Machine{' (the latest invocation)' if several else ''}: {m.get('cpu')} ({m.get('cpu_count')} "
               f"logical CPUs), {m.get('platform')}, Python "
               f"{m.get('python')}, torch {m.get('torch')}, {m.get('torch_threads')} torch thread(s), device "
               f"`{m.get('device')}`" + (f", GPU {m['cuda']}" if m.get("cuda") else "")
               + (f"; load average at start {m['load_average_at_start']}" if m.get("load_average_at_start") else ""))
    out.append(_experiments_code(stages, m))
    out.append(_training_code(runs))
    if line := _training_commands(runs, man):
        out.append(line)
    out.append(f"- Started {man.get('started')}, last finished {man.get('finished')}")
    out.append(f"- Compute: training {_hours(train_s)} over {len(runs)} run(s) (each run's wall time, summed over "
               f"runs and sessions; runs trained side by side with `train_jobs` overlap), experiments {_hours(stage_s)}")
    ev = p.get("eval", {}) or {}
    fig4_seeds = _fig4_seeds(man)
    out.append(f"- Seeds: training {p.get('seeds')}"
               + (f" (Fig. 4's training curves: {fig4_seeds})" if fig4_seeds else "")
               + f"; evaluation envs seeded from {ev.get('seed')} "
               f"(env i of a batch draws from stream ({ev.get('seed')}, i))")
    out.append("- Spreads: ± is the population standard deviation over a cell's n values (seeds, envs or "
               "episodes, as each table says); an order between cells is claimed below only where a "
               "two-sided t-test separates them at 5 % (`oceandiv/experiments/stats.py`): the paired test where "
               "the cells were measured on the same evaluation envs or start states and their per-episode rows "
               "are kept (the note says so), else Welch's; with values from several training seeds, over the "
               "seeds' means (Table II's paired by seed where each seed's one policy ran every controller)")
    out.append(f"- Training overrides of `conf/config.yaml` for every run: `{' '.join(p.get('train_overrides', []))}`"
               + "".join(f"; {a}: `{' '.join(o)}`" for a, o in (p.get("agent_overrides") or {}).items() if o))
    for line in (_agent_settings(runs, results), _exploration_at_end(runs, results)):
        if line:
            out.append(line)
    out.append("")
    groups: dict = {}
    for name, r in runs.items():
        key = (r["spec"]["agent"], r["episodes"], r["env"]["episode_s"], r["env"]["n_envs"], r["frames"],
               r["train"]["updates_per_step"], r.get("diffusion_steps"), r["updates"])
        groups.setdefault(key, []).append(r)
    rows = []
    for (agent, eps, ep_s, n_envs, frames, ups, dsteps, upd), rs in groups.items():
        walls = [float(r["wall_s"]) for r in rs]
        rows.append([agent, len(rs), eps, format_value(ep_s), n_envs, frames, ups, upd,
                     "" if dsteps is None else dsteps, f"{sum(walls) / len(walls) / 60:.1f}"])
    out.append(_table(["agent", "runs", "episodes", "episode (s)", "envs", "frames", "updates / frame", "updates",
                       "denoising steps", "wall per run (min)"], rows))
    pf = int(PAPER_BUDGET["episodes"] * PAPER_BUDGET["episode_s"])
    out.append("")
    out.append(f"The paper: {PAPER_BUDGET['episodes']} episodes per run, about {format_value(PAPER_BUDGET['wall_h'])} h "
               f"on {PAPER_BUDGET['machine']}. It gives no episode length or update rate: episodes of "
               f"{format_value(PAPER_BUDGET['episode_s'])} s ({pf} frames, docs/DESIGN.md §5) and 1 update per frame "
               "(Algorithm 1 updates at every step) are this repository's reading, used as \"the paper's\" below.")
    return "\n".join(out) + "\n"


def _stage_record(results: Path, stage: str) -> dict | None:
    """A stage's ``stage.json`` (its settings and the state of each run it read), None without one."""
    return _read_json(results / STAGE_DIRS[stage] / "stage.json")


def _stale_note(results: Path, stage: str) -> str | None:
    """A warning when runs a stage read have changed since it was computed (retrained, extended or
    interrupted: their ``run.json`` no longer has the episodes, frames and finish time the stage's
    ``stage.json`` recorded), naming them; None when they have not or it cannot tell (no stage.json)."""
    rec = _stage_record(results, stage)
    used = ((rec or {}).get("spec") or {}).get("runs") or {}
    changed = []
    for name, then in used.items():
        now = _read_json(results / "runs" / name / "run.json")
        if now is None:
            continue
        if not now.get("complete"):
            changed.append(f"{name} (now unfinished)")
        elif any(now.get(k) != then.get(k) for k in ("episodes", "frames", "finished_at")):
            changed.append(f"{name} (read at {then.get('episodes')} episodes, finished {then.get('finished_at')}; "
                           f"now {now.get('episodes')} episodes, finished {now.get('finished_at')})")
    if not changed:
        return None
    return (f"*Out of date: computed from runs that have changed since: {'; '.join(changed)}. Rerun the "
            f"`{stage}` stage to update this section.*")


def _read_json(path: Path) -> dict | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


def _table2_section(results: Path, man: Mapping) -> tuple[str, list[str]]:
    path = results / "table2" / "table2.csv"
    out, rows = _open_section("## Table II — controllers under ES and VES", "table2", path)
    if rows is None:
        return "\n".join(out), []
    seas = list(dict.fromkeys(r["sea_state"] for r in rows))
    out[0] = "## Table II — controllers under " + " and ".join(SEA_NAMES.get(s, s) for s in seas)
    # the settings the stage ran with (a later invocation's preset may differ), else the preset's
    spec = (_stage_record(results, "table2") or {}).get("spec") or {}
    t = spec.get("settings") or man.get("preset", {}).get("table2", {}) or {}
    policy = t.get("policy", "per_controller")
    trained_with = spec.get("controller") or man.get("preset", {}).get("controller")
    out.append(("Each controller's own diffusion-TD3 policy (trained with that controller)" if policy == "per_controller"
                else f"One diffusion-TD3 policy per sea state, trained with {trained_with}, "
                     "its autopilot swapped at evaluation") +
               f"; mean ± std over training seeds x {t.get('seeds')} evaluation envs x {t.get('episodes')} "
               f"episode(s) (n). Paper: {PAPER_SOURCE}, Table II.")
    out.append("")
    out.append(table2_markdown(path))
    notes = []
    by = _by(rows, "controller", "sea_state", "metric")
    ratio_rows = []
    for (ctrl, sea), paper in PAPER_TABLE2.items():
        cells = []
        for m in ("sdr_mbps", "ec_w", "ssn"):
            r = by.get((ctrl, sea, m))
            cells.append("" if r is None or not paper.get(m) else _ratio(r["mean"] / paper[m][0]))
        if any(cells):
            ratio_rows.append([CONTROLLER_NAMES.get(ctrl, ctrl), SEA_NAMES.get(sea, sea), *cells])
    if ratio_rows:
        out += ["", "Ours / paper, ratio of the means:", "",
                _table(["controller", "sea", "SDR", "EC", "SSN"], ratio_rows)]
    episodes_csv = results / "table2" / "table2_episodes.csv"
    ep_rows = _read(episodes_csv)
    units = _table2_seed_units(ep_rows)
    n_seeds = (len({r["train_seed"] for r in ep_rows}) if ep_rows and "train_seed" in ep_rows[0]
               else len((man.get("preset") or {}).get("seeds") or []))
    for sea in seas:  # a sea the paper has no row for (ideal) is ordered without the paper's choice
        for m, best in (("sdr_mbps", max), ("ssn", max), ("ec_w", min)):
            ours = {c: units.get((c, s, mm), r) for (c, s, mm), r in by.items() if s == sea and mm == m}
            paper = {c: v[m][0] for (c, s), v in PAPER_TABLE2.items() if s == sea and m in v and c in ours}
            if len(ours) >= 2:
                sea_rows = [r for r in ep_rows or [] if r["sea_state"] == sea]
                if all((c, sea, m) in units for c in ours):
                    # over the seeds' means; with one policy per seed (shared), each seed's policy was
                    # evaluated with every controller on the same envs: the cells pair by seed
                    pairs = _shared_units(_seed_means(sea_rows, (m,)), lambda r: r["controller"],
                                          lambda r: r["train_seed"], m, ours,
                                          str(episodes_csv)) if policy == "shared" else None
                elif any((c, sea, m) in units for c in ours):
                    pairs = None
                else:
                    pairs = _shared_units(sea_rows, lambda r: r["controller"],
                                          lambda r: (r.get("train_seed"), r.get("episode"), r.get("env")), m, ours,
                                          str(episodes_csv))
                if n_seeds > 1 and not pairs and not all((c, sea, m) in units for c in ours):
                    # a cell's episodes cluster by training seed (one policy each): over the pooled
                    # episodes a t-test would count them as independent and overstate n
                    notes.append(f"{SEA_NAMES.get(sea, sea)}, {_LABELS[m]}: no order claimed: the cells pool "
                                 f"{n_seeds} training seeds' episodes, and the per-episode rows that give each "
                                 f"seed's mean ({episodes_csv.name}) are missing or incomplete.")
                    continue
                over = _table2_unit(sea, m, ours, units, n_seeds, pairs)
                # the paper's best is comparable only among the same controllers
                uncovered = [CONTROLLER_NAMES.get(c, c) for c in ours if c not in paper]
                if paper and uncovered:
                    over += f" (the paper has no {', '.join(uncovered)}: its choice not compared)"
                notes.append(_order_note(f"{SEA_NAMES.get(sea, sea)}, {_LABELS[m]}{over}", ours, best,
                                         best(paper, key=paper.get) if paper and not uncovered else None,
                                         lambda c: CONTROLLER_NAMES.get(c, c), pairs))
    return "\n".join(out) + "\n", notes


def _table2_unit(sea: str, m: str, ours: Mapping, units: Mapping, n_seeds: int, pairs: Mapping | None = None) -> str:
    """What a Table II order note's t-test over the cells ``ours`` (controller -> stats) ran over: the
    training seeds' means (paired by seed with ``pairs``: one shared policy per seed), the evaluation
    episodes the cells share (``pairs``, one training seed),
    or each cell's episodes of one training seed (Welch's: rows that do not pair one to one).
    Cells pooling several seeds' episodes without the rows of each seed get no test (the caller
    claims no order)."""
    ctrls = list(ours)
    if all((c, sea, m) in units for c in ctrls):
        n = units[(ctrls[0], sea, m)]["n"]
        if pairs:
            return f" (paired t-test over the {n} training seeds' means: each seed's policy ran every controller)"
        return f" (t-test over the {n} training seeds' means)"
    if pairs:  # the units carry the training seed: paired cells share one seed's evaluation envs
        return _paired_over(pairs, "evaluation episodes the cells share, one training seed's policy")
    ns = sorted({int(ours[c].get("n", 1)) for c in ctrls})
    each = f"each cell's {ns[0]} episodes" if len(ns) == 1 else f"the cells' {'/'.join(map(str, ns))} episodes"
    return f" (t-test over {each}, one training seed's policy)"


def _seed_means(rows: Sequence[Mapping], metrics: Sequence[str]) -> list[dict]:
    """One row per (controller, sea state, training seed) of Table II's per-episode ``rows``: each of
    ``metrics``' mean over that seed's episodes."""
    return [{"controller": c, "sea_state": sea, "train_seed": seed,
             **{m: sum(float(r[m]) for r in rs) / len(rs) for m in metrics}}
            for (c, sea, seed), rs in _by_list(rows, "controller", "sea_state", "train_seed").items()]


def _table2_seed_units(rows: Sequence[Mapping] | None) -> dict:
    """``(controller, sea_state, metric) -> {"mean", "std", "n"}`` over the training seeds' means of a
    Table II cell, for the cells evaluated with more than one training seed (from the rows of
    ``table2_episodes.csv``; empty without them). A cell's envs share one policy per seed, so its
    episodes cluster by seed: the seeds, not the episodes, are the independent values."""
    out: dict = {}
    if not rows or "train_seed" not in rows[0]:
        return out
    for (ctrl, sea), seeds in _by_list(_seed_means(rows, TABLE2_METRICS), "controller", "sea_state").items():
        if len(seeds) >= 2:
            out.update({(ctrl, sea, m): v for m, v in summarize(seeds, TABLE2_METRICS).items()})
    return out


def _fig4_section(results: Path, fig: _Fig) -> tuple[str, list[str]]:
    path = results / "fig4_training" / "fig4_final.csv"
    out, rows = _open_section("## Fig. 4 — training curves, diffusion-TD3 vs TD3", "fig4", path)
    if rows is None:
        return "\n".join(out), []
    one_seed = all(int(r.get("seeds", 2)) == 1 for r in rows)
    out.append(fig("fig4_training", "fig4_training_curves.png",
                   "Fig. 4: per-episode SDR, SSN and EC during training ("
                   + ("one seed" if one_seed else "mean ± std over seeds") + ", smoothed)"))
    metrics = list(dict.fromkeys(r["metric"] for r in rows))
    by = _by(rows, "sea_state", "agent", "metric")
    conds = list(dict.fromkeys((r["sea_state"], r["agent"]) for r in rows))
    budgets = sorted({(int(float(r["last_episodes"])), int(float(r["episodes"]))) for r in rows})
    span = (f"the last {budgets[0][0]} of {budgets[0][1]} episodes" if len(budgets) == 1 else
            "the last episodes of each condition (" + ", ".join(f"{t} of {e}" for t, e in budgets) + ")")
    cut = {f"{SEA_NAMES.get(r['sea_state'], r['sea_state'])} {r['agent']}": int(float(r["episodes_cut"]))
           for r in rows if int(float(r.get("episodes_cut") or 0))}
    out.append(f"End of training: the mean over {span} of "
               + ("the one training seed (no spread over seeds to show)" if one_seed else
                  "each seed, then mean ± std over seeds")
               + ("" if not cut else "; seeds of unequal length are cut to their common episodes, leaving out "
                  + ", ".join(f"{n} episodes of {c}" for c, n in cut.items()))
               + ". These are training episodes, as the paper's Fig. 4 plots: each agent acts with its own "
               "exploration noise (Setup, \"Exploration noise where training stopped\"), so the two agents are "
               "not compared noise-free here. Table II and Figs. 5-6 run the policies in evaluation mode (TD3 without "
               "action noise; diffusion-TD3 the critic's best of its candidates, sampled at the noise scale "
               "training reached).\n")

    def cell(r):
        return format_value(float(r["mean"])) if one_seed else _pm(r["mean"], r["std"])
    out.append(_table(["sea", "agent", *[_LABELS.get(m, m) for m in metrics]],
                      [[SEA_NAMES.get(s, s), a, *[cell(by[(s, a, m)]) for m in metrics]] for s, a in conds]))
    notes = []
    seas = list(dict.fromkeys(s for s, _ in conds))
    for m, want in (("sdr_mbps", "higher"), ("ssn", "higher"), ("ec_w", "similar")):
        pairs = [(s, by[(s, "diffusion_td3", m)]["mean"], by[(s, "td3", m)]["mean"]) for s in seas
                 if (s, "diffusion_td3", m) in by and (s, "td3", m) in by]
        if not pairs:
            continue
        ratios = ", ".join(f"{SEA_NAMES.get(s, s)} {d / t:.2f}" if t else f"{SEA_NAMES.get(s, s)} n/a (TD3 0)"
                           for s, d, t in pairs)
        above = sum(d > t for _, d, t in pairs)
        spread = "; one training seed: no spread to test the order against"
        if not one_seed:  # the seeds' spread: an order only where the t-test separates the agents
            cells = {s: {a: {**by[(s, a, m)], "n": by[(s, a, m)]["seeds"]} for a in ("diffusion_td3", "td3")}
                     for s, _, _ in pairs}
            separated = [s for s, c in cells.items() if _ranked(c, max)[2]]
            ahead = sum(by[(s, "diffusion_td3", m)]["mean"] > by[(s, "td3", m)]["mean"] for s in separated)
            spread = (f"; separated by the t-test over the seeds: above in {ahead}, below in "
                      f"{len(separated) - ahead}")
        notes.append(f"Fig. 4, end-of-training {_LABELS[m]}: diffusion-TD3 / TD3 = {ratios} (mean above TD3's in {above} "
                     f"of {len(pairs)} sea states{spread}); the paper reports {want} for Diffusion+RL.")
    conv = results / "fig4_training" / "fig4_convergence.csv"
    if conv.is_file():
        man = results / "manifest.json"
        envs = {int((r.get("env") or {}).get("n_envs") or 1)
                for r in (json.loads(man.read_text()).get("runs", {}) if man.is_file() else {}).values()}
        text, more = _fig4_convergence(read_csv(conv), metrics, envs.pop() if len(envs) == 1 else None)
        out.append(text)
        notes += more
    else:  # a stage run before it wrote the file: the paper's convergence claim goes unchecked, visibly
        out.append("Convergence: " + _missing("fig4", conv.relative_to(results)))  # the same wherever regenerated
    return "\n".join(out) + "\n", notes


def _fig4_convergence(rows: Sequence[Mapping], metrics: Sequence[str], n_envs: int | None) -> tuple[str, list[str]]:
    """Fig. 4's settling episodes (``fig4_convergence.csv``, one row per seed; see
    :func:`oceandiv.experiments.fig4_training.settling_episode`): a table per sea state and agent
    and, per metric the paper's convergence claim is about (SDR, SSN), how TD3's settling episode
    compares with diffusion-TD3's. ``n_envs``: the runs' envs side by side (their episodes end
    in rounds of that many), when all runs have the same."""
    if not rows:
        return "", []
    by = _by_list(rows, "sea_state", "agent", "metric")
    conds = list(dict.fromkeys((r["sea_state"], r["agent"]) for r in rows))
    n_eps = sorted({int(r["episodes"]) for r in rows})
    r0 = rows[0]  # window and tol are the stage's settings (the window shrinks only for curves shorter than it)
    n_seeds = max(len(v) for v in by.values())

    def stats(rs):
        return {**summarize([{"e": float(r["settled_episode"])} for r in rs], ["e"])["e"],
                "unsettled": sum(int(r["settled_episode"]) > int(r["episodes"]) for r in rs),
                "episodes": int(rs[0]["episodes"])}

    cells = {k: stats(v) for k, v in by.items()}

    def show(c):
        if c["unsettled"] == c["n"]:
            return f"> {c['episodes']}"
        v = str(int(c["mean"])) if c["n"] == 1 else _pm(c["mean"], c["std"])
        return v + (f" ({c['unsettled']} not settled)" if c["unsettled"] else "")

    text = [f"\nConvergence: the episode from which a seed's trailing mean over {r0['window']} episodes stays within "
            f"{format_value(100 * float(r0['tol']))} % of its change (its first {r0['window']} episodes to its end-of-training level) "
            "around the end-of-training level; \"> N\": not settled within the budget (still outside at the last episode, "
            "or inside only within the end-of-training episodes; a seed not settled counts as N + 1 in a mean, below "
            f"its unknown settling episode). {'One seed' if n_seeds == 1 else 'Mean ± std over seeds'}; the curves have "
            f"{'/'.join(map(str, n_eps))} episodes"
            + ("" if not n_envs or n_envs < 2 else
               f", ending in rounds of {n_envs} (the {n_envs} envs run side by side): settling episodes less than "
               f"{n_envs} apart are about the same point in training")
            + ". The paper: Diffusion+RL reaches stability within about 300 episodes, "
            "\"almost twice as fast\" as RL.\n",
            _table(["sea", "agent", *[f"{_LABELS.get(m, m)} settled at" for m in metrics]],
                   [[SEA_NAMES.get(s, s), a, *[show(cells[(s, a, m)]) for m in metrics]] for s, a in conds])]
    notes = []
    seas = list(dict.fromkeys(s for s, _ in conds))
    for m in ("sdr_mbps", "ssn"):
        pairs = [(s, cells[(s, "diffusion_td3", m)], cells[(s, "td3", m)]) for s in seas
                 if (s, "diffusion_td3", m) in cells and (s, "td3", m) in cells]
        if not pairs:
            continue
        said = []
        for s, d, t in pairs:
            # a seed not settled counts as N + 1, below its true settling episode: TD3's pushes the
            # ratio down, diffusion-TD3's up
            censored = {(False, False): "", (False, True): " (a lower bound: not all TD3 seeds settled)",
                        (True, False): " (an upper bound: not all diffusion-TD3 seeds settled)",
                        (True, True): " (no bound: seeds of both agents not settled)"}[(bool(d["unsettled"]),
                                                                                       bool(t["unsettled"]))]
            said.append(f"{SEA_NAMES.get(s, s)} {_ratio(t['mean'] / d['mean'])}{censored}")
        # the order stands only if the agent that reads as earlier had all its seeds settled: the N + 1
        # of an unsettled one is below its true value, so the later agent can only be later still
        decided = [(s, d, t) for s, d, t in pairs if not (d if d["mean"] < t["mean"] else t)["unsettled"]]
        earlier = sum(d["mean"] < t["mean"] for _, d, t in decided)
        undecided = len(pairs) - len(decided)
        spread = ""
        if n_seeds > 1:
            separated = [s for s, d, t in decided if _ranked({"d": d, "t": t}, min)[2]]
            ahead = sum(cells[(s, "diffusion_td3", m)]["mean"] < cells[(s, "td3", m)]["mean"] for s in separated)
            spread = f"; separated by the t-test over the seeds: earlier in {ahead}, later in {len(separated) - ahead}"
        undecided = ("" if not undecided else
                     f", undecided in {undecided} where the agent reading as earlier has seeds not settled")
        notes.append(f"Fig. 4, convergence of {_LABELS[m]}: TD3's / diffusion-TD3's settling episode = "
                     f"{', '.join(said)} (diffusion-TD3 settles earlier in {earlier} of {len(pairs)} sea states"
                     f"{undecided}{spread}); the paper reports about 2 (\"almost twice as fast\").")
    return "\n".join(text) + "\n", notes


def _fig5_section(results: Path, fig: _Fig) -> tuple[str, list[str]]:
    path = results / "fig5_controllers" / "fig5_errors.csv"
    out, rows = _open_section("## Fig. 5 — S-surface vs PID vs SMC under one policy", "fig5", path)
    if rows is None:
        return "\n".join(out), []
    out.append(fig("fig5_controllers", "fig5_tracking.png",
                   "Fig. 5: yaw and depth tracking of the three autopilots under the same trained policy"))
    metrics = [m for m in ("yaw_err_mean", "yaw_err_std", "yaw_mse", "depth_err_mean", "depth_err_std", "depth_mse",
                           "fin_tv", "yaw_err_mean_moving", "yaw_err_std_moving", "depth_err_mean_moving",
                           "depth_err_std_moving", "yaw_ref_rate", "depth_ref_rate")
               if any(r["metric"] == m for r in rows)]
    by = _by(rows, "controller", "metric")
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    out.append("Mean ± std over evaluation episodes; `*_err_mean` / `*_err_std` are the mean and std of |e| within an "
               "episode (20 Hz, fleet mean), MSE from the 1 Hz samples. The paper's S-Surface row is its text's "
               "μ / σ (" + ", ".join(f"{k} {format_value(mu)} / {format_value(sd)}" for k, (mu, sd) in PAPER_FIG5_S_SURFACE.items())
               + "), set under our |e| mean and std: its Fig. 5(b) is "
               "labelled MSE, but a μ and σ read as an error's mean and spread, which is our reading."
               + (" \"Under way\" leaves out each AUV's hovering steps (collecting at 0 rpm, without fin authority)."
                  if any(m.endswith("_moving") for m in metrics) else "")
               + (" The ref rates are how fast the policy moved the references (mean |change| a decision, over the "
                  "decision period, fleet mean; hovering steps count as zero): the same policy reacts to each "
                  "autopilot's vehicles, so a larger error beside a faster reference is partly the policy's."
                  if "depth_ref_rate" in metrics else "") + "\n")
    table_rows = [[CONTROLLER_NAMES.get(c, c), *[_pm(by[(c, m)]["mean"], by[(c, m)]["std"]) for m in metrics]]
                  for c in ctrls]
    table_rows.append(["paper, S-Surface", *[format_value(PAPER_FIG5_S_SURFACE[m.split("_")[0]][0 if m.endswith("mean") else 1])
                                             if m.endswith(("err_mean", "err_std")) else "" for m in metrics]])
    out.append(_table(["controller", *[_LABELS.get(m, m) for m in metrics]], table_rows))
    notes = []
    episodes_csv = results / "fig5_controllers" / "fig5_episodes.csv"
    ep_rows = _read(episodes_csv)
    for m in ("yaw_err_mean", "depth_err_mean", "yaw_err_mean_moving", "depth_err_mean_moving"):
        if len(ctrls) >= 2 and all((c, m) in by for c in ctrls):
            cells = {c: by[(c, m)] for c in ctrls}
            # the controllers run the same env seeds and proposal noise: paired where the episodes are kept
            pairs = _shared_units(ep_rows, lambda r: r["controller"], lambda r: (r["episode"], r["env"]), m, cells,
                                  str(episodes_csv))
            notes.append(_order_note(f"Fig. 5, {_LABELS[m]}{_paired_over(pairs, 'shared episodes')}", cells, min, "s_surface",
                                     lambda c: CONTROLLER_NAMES.get(c, c), pairs))
    return "\n".join(out) + "\n", notes


def _fig6_section(results: Path, fig: _Fig) -> tuple[str, list[str]]:
    path = results / "fig6_selection" / "fig6_metrics.csv"
    out, rows = _open_section("## Fig. 6 — the critic's choice (OA) vs the other candidates vs TD3", "fig6", path)
    if rows is None:
        return "\n".join(out), []
    out.append(fig("fig6_selection", "fig6_selection.png",
                   "Fig. 6: trajectories, Q of the executed action, expected Q, SDR, EC and SSN per strategy"))
    metrics = ["expected_q", "sdr_mbps", "ec_w", "ssn"]
    by = _by(rows, "strategy", "metric")
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    n = rows[0]["n"]
    out.append(f"One full episode per strategy from each of {n} shared start state(s), mean ± std over starts. "
               "TD3's E[Q] is its own critic's.\n")
    table_rows = [[s, *[_pm(by[(s, m)]["mean"], by[(s, m)]["std"]) if (s, m) in by else "" for m in metrics]]
                  for s in strategies]
    for s, v in PAPER_FIG6.items():
        table_rows.append([f"paper, {s}", *[format_value(v[m]) if m in v else "" for m in metrics]])
    out.append(_table(["strategy", *[_LABELS[m] for m in metrics]], table_rows))
    notes = []
    episodes_csv = results / "fig6_selection" / "fig6_episodes.csv"
    ep_rows = _read(episodes_csv)

    def note(prefix, cells, m, best, paper_choice):  # the strategies share their start states: paired
        pairs = _shared_units(ep_rows, lambda r: r["strategy"], lambda r: r["start"], m, cells, str(episodes_csv))
        return _order_note(prefix + _paired_over(pairs, "shared starts"), cells, best, paper_choice, str, pairs)

    diff = [s for s in strategies if s != "TD3" and (s, "expected_q") in by]
    if len(diff) >= 2:  # E[Q] is the selecting critic's value along each strategy's own episode
        q = {s: by[(s, "expected_q")] for s in diff}
        notes.append(note("Fig. 6, E[Q] among the diffusion candidates", q, "expected_q", max, "OA"))
        # the paper's lowest is its last-ranked candidate (CA4 of its K = 5)
        last = max((s for s in diff if s.startswith("CA") and s[2:].isdigit()), key=lambda s: int(s[2:]), default=None)
        if last is not None:
            notes.append(note("Fig. 6, E[Q] among the diffusion candidates", q, "expected_q", min, last))
    for m in ("sdr_mbps", "ssn"):
        if ("OA", m) in by and ("TD3", m) in by:
            notes.append(note(f"Fig. 6, {_LABELS[m]}, OA vs TD3", {s: by[(s, m)] for s in ("OA", "TD3")}, m, max, "OA"))
    return "\n".join(out) + "\n", notes


def _fig3_section(results: Path, fig: _Fig) -> tuple[str, list[str]]:
    path = results / "fig3_candidates" / "fig3_stages.csv"
    out, rows = _open_section("## Figs. 3 and 7 — candidates at three denoising stages", "fig3", path)
    if rows is None:
        return "\n".join(out), []
    out.append(fig("fig3_candidates", "fig3_candidates_2d.png",
                   "Fig. 3: the K candidates of three denoising stages, each executed from the same state (top view)"))
    out.append(fig("fig3_candidates", "fig7_candidates_3d.png", "Fig. 7: the same paths in 3-D over the seabed"))
    r0 = rows[0]
    out.append(f"{r0['candidates']} candidates x {len(rows)} stages, each executed for {r0['horizon_steps']} decisions "
               f"(1 s each) from one state; spread = mean pairwise distance between candidates (m), "
               f"averaged over AUVs. The recording `fig3_candidates.rrd` holds the same paths for the rerun viewer.\n")
    out.append(_table(["stage", "denoising step", "timestep", "spread at the end (m)", "mean spread (m)",
                       "mean Q along the paths", "SSN gained (mean)"],
                      [[r["stage"], f"{r['denoise_step'] + 1}/{r['n_steps']}", r["timestep"],
                        format_value(r["spread_end_m"]), format_value(r["spread_mean_m"]), format_value(r["mean_q"]),
                        format_value(r["ssn_gain_mean"])] for r in rows]))
    notes = []
    if len(rows) >= 2:
        a, b = rows[0]["spread_end_m"], rows[-1]["spread_end_m"]
        notes.append(f"Figs. 3/7: end-point spread {format_value(a)} m at the first stage, {format_value(b)} m at the "
                     f"last ({'narrower' if b < a else 'not narrower'}, from one state: no spread to test the gap "
                     "by; the paper describes scattered candidates that converge).")
    return "\n".join(out) + "\n", notes


def _differences(man: Mapping, results: Path, notes: Sequence[str]) -> str:
    out = ["## Where and why the numbers differ from the paper", ""]
    runs = man.get("runs", {})
    pf = PAPER_BUDGET["episodes"] * PAPER_BUDGET["episode_s"]
    if runs:
        frames = sorted({int(r["frames"]) for r in runs.values()})
        ups = sorted({float(r["train"]["updates_per_step"]) for r in runs.values()})
        seeds = len((man.get("preset") or {}).get("seeds") or {r["spec"]["seed"] for r in runs.values()})
        fig4_seeds = _fig4_seeds(man)
        if fig4_seeds:
            seeds = f"{seeds} ({len(fig4_seeds)} for Fig. 4's training curves)"
        share = ", ".join(f"{100 * f / pf:.3g} %" for f in frames)
        line = (f"- **Budget.** Our runs collected {', '.join(str(f) for f in frames)} frames ({share} of the "
                f"paper's {int(pf)}), with {', '.join(format_value(u) for u in ups)} gradient update(s) per frame "
                f"(Algorithm 1: 1), and {seeds} training seed(s).")
        if max(frames) < pf or max(ups) < 1.0:
            line += (" Policies trained on less data or with fewer updates than the paper's may be less converged "
                     "than its — the comparisons below are between methods at equal budget, not against the "
                     "paper's converged numbers (whose scale also differs by the task model, below).")
        out.append(line)
    configs = _run_configs(runs, results)
    cfg = next(iter(configs.values()), None)
    if cfg is not None:
        env = cfg.get("env", {})
        ch = env.get("channel", {})
        out.append(f"- **Task model.** The paper does not specify the task fully (it cites [30]); ours (`oceandiv/envs/data_collection.py`): "
                   f"{env.get('n_auv')} AUVs, {env.get('n_sensors')} sensor nodes on a "
                   f"{format_value(env.get('area_m', 0))} m square, Poisson data rates {env.get('data_rates')} "
                   f"units/s, collection within {format_value(env.get('collect_radius_m', 0))} m while hovering; "
                   f"SNs holding less than {format_value(100 * env.get('min_collect_fill', 0))} % of a buffer are "
                   "not collected (no farming of SSN / SDR by re-collecting an emptied node); "
                   + ("the autopilot holds its integrators while an AUV's propeller command is 0 "
                      "(`env.hold_when_stopped=true`)."
                      if env.get("hold_when_stopped", ABSENT_MEANS["env.hold_when_stopped"]) else "the autopilot integrates while an AUV hovers (`env.hold_when_stopped=false`, or runs saved "
                           "before the key: the README's Low-level controllers)."))
        out.append(f"- **SDR.** Summed Shannon rate per collection with the SNR in dB (`snr_convention="
                   f"{ch.get('snr_convention')}`), {format_value(ch.get('bandwidth_hz', 0))} Hz at "
                   f"{format_value(ch.get('frequency_khz', 0))} kHz, {ch.get('tx_power_w')} W; the predecessor "
                   "code's `legacy_linear` convention would inflate every rate about ten-fold.")
        seas = {}
        for c in configs.values():
            seas.setdefault(c["sea_state"]["name"], c["sea_state"])
        desc = "; ".join(f"{SEA_NAMES.get(n, n)}: Hs {format_value(s.get('hs_m', 0))} m, Tp "
                         f"{format_value(s.get('tp_s', 0))} s, mean current {format_value(s.get('current_mean_mps', 0))} m/s"
                         for n, s in seas.items() if n != "ideal")
        if desc:
            out.append(f"- **Sea states.** The paper names ES and VES without numbers; ours: {desc}.")
    out.append("- **EC** is the mean fleet propulsion + hotel power (W) over the episode, from our energy model; "
               "the paper does not define its EC.")
    out += [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


def results_markdown(results_dir: str | Path, md_path: str | Path, docs_dir: str | Path | None = None) -> str:
    """The RESULTS.md text for ``results_dir`` (figures copied to ``docs_dir`` when given)."""
    results = Path(results_dir)
    md_path = Path(md_path)
    man_path = results / "manifest.json"
    if not man_path.is_file():
        # refused before anything is written: a mistyped directory would otherwise replace a committed
        # report with a page of "could not be generated"
        what = "is not a directory" if not results.is_dir() else "has no manifest.json"
        raise FileNotFoundError(f"results_dir={str(results_dir)!r} {what}; it must be a results directory written "
                                "by recipes/reproduce.py (results/<preset>)")
    try:
        man = json.loads(man_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        # refused too: without the manifest the report knows neither its setup nor where its preset
        # writes it (recipes/results.py would fall back to the root RESULTS.md)
        raise ValueError(f"{man_path} could not be read ({type(e).__name__}: {e}); nothing was written") from None
    if not isinstance(man, dict):
        raise ValueError(f"{man_path} must hold a JSON object (the reproduction's manifest), got {type(man).__name__}")
    fig = _Fig(results, md_path, Path(docs_dir) if docs_dir is not None else None)

    def safe(section, *args):
        # A malformed file spoils its own section only, and says so in the report.
        try:
            return section(*args)
        except (KeyError, ValueError, TypeError, IndexError, ZeroDivisionError) as e:
            name = section.__name__.strip("_").replace("_", " ")
            return f"*The {name} could not be generated from {results}: {type(e).__name__}: {e}*\n", []

    preset = man.get("preset", {}).get("name", "?")
    head = [f"# Results: the paper's experiments, preset `{preset}`", "",
            f"<!-- Generated by oceandiv.experiments.results_md from {_shown_path(results, md_path.parent)} "
            "(manifest.json and the stage CSVs"
            + (f", copied to {_shown_path(Path(docs_dir) / 'data', md_path.parent)}" if docs_dir is not None else "")
            + "); "
            "do not edit by hand: rerun `make reproduce` or `python recipes/results.py`. -->", "",
            f"Figures 3-7 and Table II of {PAPER_SOURCE}, §III-B, as measured by this repository. Every number below "
            "is read from the CSVs of the results directory; the paper's values come from "
            "`oceandiv/experiments/paper.py` (transcribed from the paper) and are labelled as the paper's.", ""]
    parts, notes = [], []
    for section, stage, args in ((_table2_section, "table2", (results, man)), (_fig4_section, "fig4", (results, fig)),
                                 (_fig5_section, "fig5", (results, fig)), (_fig6_section, "fig6", (results, fig)),
                                 (_fig3_section, "fig3", (results, fig))):
        text, n = safe(section, *args)
        # the sea the stage ran in (its stage.json; a later invocation's preset may name another), else the preset's
        sea = ((((_stage_record(results, stage) or {}).get("spec") or {}).get("settings") or {}).get("sea_state")
               or ((man.get("preset") or {}).get(stage) or {}).get("sea_state"))
        if text.startswith("## "):
            first, _, rest = text.partition("\n")
            if sea:  # the single-sea figures say which sea they were run in
                first = f"{first} ({SEA_NAMES.get(sea, sea)})"
            if stale := _stale_note(results, stage):
                rest = f"\n{stale}{rest}"
            text = f"{first}\n{rest}"
        parts.append(text)
        notes += n
    setup, _ = safe(lambda m, r: (_setup(m, r), []), man, results)
    diff, _ = safe(lambda m, r, n: (_differences(m, r, n), []), man, results, notes)
    return "\n".join(head) + "\n" + setup + "\n" + "\n".join(parts) + "\n" + diff


#: The files of a results directory a report reads its numbers from (besides ``runs/*/run.json``).
#: The per-episode CSVs among them give the paired tests their units (Figs. 5, 6 and Table II evaluate
#: on shared env seeds / start states).
#: The stages' ``stage.json`` tell a section computed from runs since retrained.
REPORT_INPUTS = ("manifest.json", *(f"{d}/stage.json" for d in STAGE_DIRS.values()),
                 "table2/table2.csv", "table2/table2_episodes.csv", "fig4_training/fig4_final.csv",
                 "fig4_training/fig4_convergence.csv",
                 "fig5_controllers/fig5_errors.csv", "fig5_controllers/fig5_episodes.csv",
                 "fig6_selection/fig6_metrics.csv", "fig6_selection/fig6_episodes.csv",
                 "fig3_candidates/fig3_stages.csv")


def copy_report_inputs(results_dir: str | Path, data_dir: str | Path) -> list[Path]:
    """Copy what :func:`results_markdown` reads (:data:`REPORT_INPUTS` and the runs' ``run.json``),
    and the runs' per-episode ``training_curves.csv`` (Fig. 4's raw data; a few
    hundred kB in all, not checkpoints or trajectories) to ``data_dir``, laid out as a results directory, so a committed
    report's numbers can be checked, Fig. 4 redrawn (or combined with other reports' runs) and the
    report regenerated from the repository alone (``results_markdown(data_dir, ...)`` gives the same
    text except its figures)."""
    results, data = Path(results_dir), Path(data_dir)
    if data.resolve() == results.resolve() or data.resolve() in results.resolve().parents:
        return []  # a report regenerated from its committed inputs: they are already there
    man = results / "manifest.json"
    runs = json.loads(man.read_text()).get("runs", {}) if man.is_file() else {}
    names = [*REPORT_INPUTS,
             *(f"runs/{r}/{f}" for r in runs for f in ("run.json", "training_curves.csv"))]
    # written beside, then swapped in: nothing of an earlier report is left, and a failed copy keeps it
    fresh = data.with_name(data.name + ".new")
    if fresh.exists():
        shutil.rmtree(fresh)
    copied = []
    for name in names:
        src = results / name
        if src.is_file():
            (fresh / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, fresh / name)
            copied.append(data / name)
    if data.exists():
        shutil.rmtree(data)
    if copied:
        fresh.rename(data)
    return copied


def report_targets(preset: Mapping, results_dir: str | Path) -> tuple[Path, Path | None]:
    """Where a reproduction of ``preset`` (a preset config or a manifest's ``preset``) writes its report
    and copies its figures: ``preset.results_md`` (default ``<results_dir>/RESULTS.md``) and
    ``preset.docs_dir`` (default none: the report links the figures inside ``results_dir``)."""
    docs = preset.get("docs_dir")
    return Path(preset.get("results_md") or Path(results_dir) / "RESULTS.md"), (Path(docs) if docs else None)


def write_results_md(results_dir: str | Path, md_path: str | Path, docs_dir: str | Path | None = None) -> Path:
    """Write :func:`results_markdown` to ``md_path``; with ``docs_dir`` (a committed report) also copy
    its figures there and its inputs to ``<docs_dir>/data`` (:func:`copy_report_inputs`)."""
    md_path = Path(md_path)
    text = results_markdown(results_dir, md_path, docs_dir)
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(text)
    if docs_dir is not None:
        copy_report_inputs(results_dir, Path(docs_dir) / "data")
    return md_path
