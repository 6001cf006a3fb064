"""Table II: SDR, EC and SSN (mean +- std) of Diffusion+RL per low-level controller under ES and VES.

:func:`evaluate_table2` evaluates trained checkpoints (one or more training seeds per cell) with
``seeds`` batched evaluation envs x ``episodes`` deterministic episodes each and writes

- ``table2_episodes.csv``: one row per (controller, sea state, training seed, eval env, episode);
- ``table2.csv``: per controller, sea state and metric: ``mean``, ``std`` (population, over all
  episodes of the cell), ``n``, and the paper's ``paper_mean`` / ``paper_std``
  (:data:`~oceandiv.experiments.paper.PAPER_TABLE2`; empty where the paper has no value);

:func:`table2_markdown` renders ``table2.csv`` (only that file) as a Markdown table, ours beside
the paper's; :func:`write_table2_markdown` writes it as ``table2.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from oceandiv.config import run_seed
from oceandiv.experiments.io import read_csv, write_csv
from oceandiv.experiments.paper import PAPER_TABLE2
from oceandiv.experiments.rollouts import require_full_episodes, with_episode_s
from oceandiv.training.evaluation import summarize

__all__ = ["TABLE2_METRICS", "Table2Cell", "evaluate_table2", "summarize_table2", "table2_markdown",
           "write_table2_markdown", "format_value", "CONTROLLER_NAMES", "SEA_NAMES"]

TABLE2_METRICS = ("sdr_mbps", "ec_w", "ssn")
_HEADERS = {"sdr_mbps": "SDR (Mbit/s) ↑", "ec_w": "EC (W) ↓", "ssn": "SSN ↑"}
CONTROLLER_NAMES = {"s_surface": "S-Surface", "pid": "PID", "smc": "SMC"}
SEA_NAMES = {"ideal": "ideal", "es": "ES", "ves": "VES"}


@dataclass
class Table2Cell:
    """One (controller, sea state) cell: the checkpoints of its training seeds, the config groups
    the evaluation uses (``overrides``: ``controller`` / ``sea_state`` replace the trained ones) and
    the controller the policies were trained with (default: ``controller``)."""

    controller: str
    sea_state: str
    checkpoints: Sequence[str | Path]
    overrides: Mapping = field(default_factory=dict)
    trained_with: str | None = None


def format_value(v: float) -> str:
    """One decimal from 10 up (the paper's style), three significant digits below."""
    return f"{v:.1f}" if abs(v) >= 10 else f"{v:.3g}"


def evaluate_table2(cells: Sequence[Table2Cell], out_dir: str | Path, *, seeds: int = 3, episodes: int = 1,
                    seed: int = 10_000, episode_s: float | None = None, device=None) -> dict[str, Path]:
    """Evaluate every cell's checkpoints; write ``table2_episodes.csv``, ``table2.csv`` and ``table2.md``."""
    from oceandiv.training.checkpoint import load_checkpoint
    from oceandiv.training.evaluation import evaluate_agent, load_trained_agent

    if not cells:
        raise ValueError("evaluate_table2 needs at least one cell")
    keys = [(c.controller, c.sea_state) for c in cells]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:  # their episodes would be pooled into one table row
        raise ValueError(f"evaluate_table2: more than one cell for (controller, sea_state) {dupes}; give each "
                         "cell's training seeds as its checkpoints instead")
    for cell in cells:  # every cell checked before any is evaluated (mapped, not read: only the config)
        if not cell.checkpoints:
            raise ValueError(f"Table II cell ({cell.controller}, {cell.sea_state}) has no checkpoint")
        seen: dict[int, str] = {}
        for ckpt in cell.checkpoints:
            trained = load_checkpoint(ckpt, mmap=True)["config"]
            # the rows are grouped by training seed (the report's tests run over the seeds' means): two
            # policies of one seed would count as one seed
            s = run_seed(trained)
            if s in seen:
                raise ValueError(f"Table II cell ({cell.controller}, {cell.sea_state}): {ckpt} and {seen[s]} are both "
                                 f"of training seed {s}; give each cell one checkpoint per training seed")
            seen[s] = str(ckpt)
            evaluated = {**trained, **dict(cell.overrides)}
            # the labels name the row the episodes are pooled into: a wrong one files them under another cell
            for label, got in (("controller", evaluated["controller"]["name"]),
                               ("sea_state", evaluated["sea_state"]["name"]),
                               ("trained_with", trained["controller"]["name"])):
                want = getattr(cell, label) or cell.controller
                if got != want:
                    raise ValueError(f"Table II cell ({cell.controller}, {cell.sea_state}): {label}={want!r}, but "
                                     f"{ckpt} {'was trained with' if label == 'trained_with' else 'evaluates'} "
                                     f"{label.replace('trained_with', 'controller')} {got!r} (set the cell's "
                                     "overrides or its label)")
            # a cell's SSN and energy are per-episode sums: episodes cut at a collision would compare
            # controllers over unequal lengths (the cell that collides more, less time)
            require_full_episodes(evaluated, ckpt, f"Table II cell ({cell.controller}, {cell.sea_state})", "Table II")
    out = Path(out_dir)
    rows = []
    for cell in cells:
        for ckpt in cell.checkpoints:
            agent, cfg = load_trained_agent(ckpt, device=device, overrides=dict(cell.overrides))
            with_episode_s(cfg, episode_s)
            if agent.diffusion_actor is not None:
                agent.diffusion_actor.manual_seed(seed)
            _, ev = evaluate_agent(agent, cfg, episodes, seeds, seed=seed, baseline=False, device=device)
            for r in ev[agent.name]:
                rows.append({"controller": cell.controller, "sea_state": cell.sea_state, "agent": agent.name,
                             "trained_with": cell.trained_with or cell.controller,
                             "train_seed": run_seed(cfg), **r})
    paths = {"episodes_csv": write_csv(rows, out / "table2_episodes.csv")}
    paths["csv"] = write_csv(summarize_table2(rows), out / "table2.csv")
    paths["md"] = write_table2_markdown(paths["csv"], out / "table2.md")
    return paths


def summarize_table2(rows: Sequence[Mapping]) -> list[dict]:
    """Per (controller, sea state) in first-seen order and metric: mean, std (population), n, and the
    paper's values."""
    cells = list(dict.fromkeys((r["controller"], r["sea_state"]) for r in rows))
    out = []
    for ctrl, sea in cells:
        sel = [{m: float(r[m]) for m in TABLE2_METRICS} for r in rows
               if r["controller"] == ctrl and r["sea_state"] == sea]
        paper = PAPER_TABLE2.get((ctrl, sea), {})
        for m, v in summarize(sel, TABLE2_METRICS).items():
            pm, ps = paper.get(m, (None, None))
            out.append({"controller": ctrl, "sea_state": sea, "metric": m, **v, "paper_mean": pm, "paper_std": ps})
    return out


def table2_markdown(csv_path: str | Path) -> str:
    """The Markdown Table II of ``table2.csv``: one row per controller x sea state, for each metric
    our ``mean ± std`` (n episodes) beside the paper's."""
    rows = read_csv(csv_path)
    need = {"controller", "sea_state", "metric", "mean", "std", "n", "paper_mean", "paper_std"}
    if not rows:
        raise ValueError(f"{csv_path} holds no rows: it is not a Table II CSV (columns {sorted(need)})")
    if missing := need - set(rows[0]):
        raise ValueError(f"{csv_path} is not a Table II CSV: it lacks columns {sorted(missing)} (needs {sorted(need)})")
    cells = list(dict.fromkeys((r["controller"], r["sea_state"]) for r in rows))
    metrics = list(dict.fromkeys(r["metric"] for r in rows))
    by = {(r["controller"], r["sea_state"], r["metric"]): r for r in rows}
    head = ["controller", "sea", "n"]
    for m in metrics:
        head += [f"{_HEADERS.get(m, m)} ours", f"{_HEADERS.get(m, m)} paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for ctrl, sea in cells:
        first = by[(ctrl, sea, metrics[0])]
        cols = [CONTROLLER_NAMES.get(ctrl, ctrl), SEA_NAMES.get(sea, sea), str(first["n"])]
        for m in metrics:
            r = by.get((ctrl, sea, m))
            if r is None:
                cols += ["", ""]
                continue
            cols.append(f"{format_value(r['mean'])} ± {format_value(r['std'])}")
            cols.append("" if r["paper_mean"] is None else f"{format_value(r['paper_mean'])} ± {format_value(r['paper_std'])}")
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"


def write_table2_markdown(csv_path: str | Path, md_path: str | Path) -> Path:
    md_path = Path(md_path)
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(table2_markdown(csv_path))
    return md_path
