"""Fig. 4: training curves of diffusion-TD3 vs TD3 under ideal, ES and VES (SDR, SSN, EC).

Reads each run's ``training_curves.csv`` (one row per finished training episode, written by
``recipes/train.py`` and :func:`~oceandiv.experiments.runs.ensure_trained`) and writes

- ``fig4_training_curves.png/.pdf``: one column per sea state, one row per metric, per agent the
  mean over seeds with a +- 1 std band (curves smoothed over ``window`` episodes);
- ``fig4_training_curves.csv``: per sea state, agent, metric and episode the raw (unsmoothed)
  mean, std, min and max over seeds;
- ``fig4_final.csv``: per sea state, agent and metric the mean and std over seeds of each seed's
  mean over its last ``final_frac`` of episodes (what "by the end of training" compares).

Seeds of one condition are compared over the episodes they all have: a longer run is cut to the
shortest one's length (equal budgets; its end window is then not its own end), with a warning and
the number of episodes left out in ``fig4_final.csv``'s ``episodes_cut``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from oceandiv.experiments.io import write_csv
from oceandiv.experiments.runs import training_rows

__all__ = ["FIG4_METRICS", "training_curves_experiment", "load_curves"]

FIG4_METRICS = ("sdr_mbps", "ssn", "ec_w")


def load_curves(runs: Mapping[tuple[str, str], Sequence[str | Path]], metrics: Sequence[str] = FIG4_METRICS) -> dict:
    """``(sea_state, agent) -> run dirs`` to ``sea_state -> agent -> metric -> [per-seed arrays]``."""
    curves: dict = {}
    for (sea, agent), dirs in runs.items():
        per = curves.setdefault(sea, {}).setdefault(agent, {m: [] for m in metrics})
        for d in dirs:
            rows = training_rows(d)
            missing = [m for m in metrics if m not in rows[0]]
            if missing:
                raise ValueError(f"{d}/training_curves.csv lacks metrics {missing}")
            for m in metrics:
                per[m].append(np.array([r[m] for r in rows], dtype=float))
    return curves


def training_curves_experiment(runs: Mapping[tuple[str, str], Sequence[str | Path]], out_dir: str | Path, *,
                               metrics: Sequence[str] = FIG4_METRICS, window: int = 10,
                               final_frac: float = 0.1, title: str | None = None) -> dict[str, Path]:
    """Fig. 4 from the run directories ``(sea_state, agent) -> [run dir per seed]``."""
    from oceandiv.viz.plots import plot_training_grid

    if not 0.0 < final_frac <= 1.0:
        raise ValueError(f"final_frac must be in (0, 1], got {final_frac!r}")
    out = Path(out_dir)
    curves = load_curves(runs, metrics)
    rows, final = [], []
    for sea, per_agent in curves.items():
        for agent, per_metric in per_agent.items():
            for m, seeds in per_metric.items():
                n = min(len(s) for s in seeds)
                cut = sum(len(s) - n for s in seeds)
                if cut and m == metrics[0]:
                    warnings.warn(f"Fig. 4, {sea} / {agent}: seeds of {[len(s) for s in seeds]} episodes are cut to "
                                  f"their common {n}; curves and end-of-training means leave {cut} episodes out",
                                  stacklevel=2)
                arr = np.stack([s[:n] for s in seeds])
                for e in range(n):
                    col = arr[:, e]
                    rows.append({"sea_state": sea, "agent": agent, "metric": m, "episode": e + 1,
                                 "mean": float(col.mean()), "std": float(col.std()), "min": float(col.min()),
                                 "max": float(col.max()), "seeds": arr.shape[0]})
                tail = max(1, math.ceil(round(final_frac * n, 9)))  # 0.07 x 100 is 7.000000000000001
                per_seed = arr[:, -tail:].mean(1)
                final.append({"sea_state": sea, "agent": agent, "metric": m, "episodes": n, "episodes_cut": cut, "last_episodes": tail,
                              "mean": float(per_seed.mean()), "std": float(per_seed.std()), "seeds": arr.shape[0]})
    paths = {"curves_csv": write_csv(rows, out / "fig4_training_curves.csv"),
             "final_csv": write_csv(final, out / "fig4_final.csv")}
    n_min = min(len(s) for pa in curves.values() for pm in pa.values() for ss in pm.values() for s in ss)
    paths["png"] = plot_training_grid(curves, out / "fig4_training_curves.png", metrics=metrics,
                                      window=max(1, min(int(window), n_min)), pdf=True, title=title)
    return paths
