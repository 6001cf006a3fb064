"""Fig. 4: training curves of diffusion-TD3 vs TD3 under ideal, ES and VES (SDR, SSN, EC).

Reads each run's ``training_curves.csv`` (one row per finished training episode, written by
``recipes/train.py`` and :func:`~oceandiv.experiments.runs.ensure_trained`) and writes

- ``fig4_training_curves.png/.pdf``: one column per sea state, one row per metric, per agent the
  mean over seeds with a +- 1 std band (curves smoothed over ``window`` episodes);
- ``fig4_training_curves.csv``: per sea state, agent, metric and episode the raw (unsmoothed)
  mean, std, min and max over seeds;
- ``fig4_final.csv``: per sea state, agent and metric the mean and std over seeds of each seed's
  mean over its last ``final_frac`` of episodes (what "by the end of training" compares);
- ``fig4_convergence.csv``: per sea state, agent, metric and seed the episode at which the curve
  settles (:func:`settling_episode`), what the paper's "reaching stability within approximately
  300 episodes" is checked against.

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

__all__ = ["FIG4_METRICS", "training_curves_experiment", "load_curves", "settling_episode"]

FIG4_METRICS = ("sdr_mbps", "ssn", "ec_w")


def load_curves(runs: Mapping[tuple[str, str], Sequence[str | Path]], metrics: Sequence[str] = FIG4_METRICS) -> dict:
    """``(sea_state, agent) -> run dirs`` to ``sea_state -> agent -> metric -> [per-seed arrays]``."""
    curves: dict = {}
    for (sea, agent), dirs in runs.items():
        per = curves.setdefault(sea, {}).setdefault(agent, {m: [] for m in metrics})
        for d in dirs:
            rows = training_rows(d)
            if not rows:
                raise ValueError(f"{d}/training_curves.csv holds no episodes")
            missing = [m for m in metrics if m not in rows[0]]
            if missing:
                raise ValueError(f"{d}/training_curves.csv lacks metrics {missing}")
            for m in metrics:
                per[m].append(np.array([r[m] for r in rows], dtype=float))
    return curves


def end_episodes(n: int, final_frac: float) -> int:
    """How many of a curve's ``n`` last episodes are "the end of training" at ``final_frac``
    (at least 1; 0.07 x 100 is 7.000000000000001 in floating point, and its ceiling must be 7)."""
    return max(1, math.ceil(round(final_frac * n, 9)))


def settling_episode(x: np.ndarray, window: int, tail: int, tol: float) -> dict[str, float | int]:
    """When one seed's per-episode curve ``x`` settles: the first episode ``e`` (1-based) from which
    on the trailing mean over ``window`` episodes stays within ``tol`` x |end - start| of the end
    level, where ``end`` is the mean of the last ``tail`` episodes (Fig. 4's end-of-training value)
    and ``start`` the mean of the first ``window``. A settling time in the control-engineering sense
    (the 10 % band of a step response's change, here of the learning curve's), on the smoothed curve
    because single episodes are noisy. A curve still outside the band at its last episode settles
    at ``len(x) + 1`` (not within the budget); one that never leaves it, at ``window``. So does a
    curve that enters the band only within the last ``tail`` episodes: there the trailing mean
    overlaps the episodes that define the end level (with ``window == tail`` its last value *is*
    the end level), so being inside says nothing about having settled. ``window + tail`` must not
    exceed ``len(x)`` (else even a flat curve's first window overlaps its end level). Returns
    ``{"start", "end", "band", "settled_episode"}``."""
    n = len(x)
    if not 1 <= window <= n or not 1 <= tail <= n:
        raise ValueError(f"window ({window}) and tail ({tail}) must be in [1, {n}] for a curve of {n} episodes")
    if window + tail > n:  # the first window would overlap the end level: inside it says nothing
        raise ValueError(f"window ({window}) + tail ({tail}) must be <= {n} for a curve of {n} episodes: "
                         "the first window and the end-of-training episodes must not overlap")
    if not tol > 0:
        raise ValueError(f"settle_tol must be > 0, got {tol!r}")
    x = np.asarray(x, dtype=float)
    bad = np.nonzero(~np.isfinite(x))[0]
    if len(bad):  # NaN compares as inside any band: it would read as settled
        raise ValueError(f"settling_episode: non-finite values at episodes {(bad + 1).tolist()[:10]}")
    trailing = np.convolve(x, np.ones(window) / window, mode="valid")  # [i]: episodes i+1 .. i+window
    start, end = float(x[:window].mean()), float(x[-tail:].mean())
    band = tol * abs(end - start)
    # a flat curve has band 0: summation rounding (1e-16 relative) must not read as leaving it
    slack = 1e-9 * max(abs(start), abs(end))
    outside = np.nonzero(np.abs(trailing - end) > band + slack)[0]
    # the trailing mean ending at episode i + window is outside: settled from the episode after it
    settled = window if len(outside) == 0 else int(outside[-1]) + window + 1
    if settled > n - tail:
        settled = n + 1
    return {"start": start, "end": end, "band": band, "settled_episode": settled}


def training_curves_experiment(runs: Mapping[tuple[str, str], Sequence[str | Path]], out_dir: str | Path, *,
                               metrics: Sequence[str] = FIG4_METRICS, window: int = 10,
                               final_frac: float = 0.1, settle_tol: float = 0.1,
                               title: str | None = None) -> dict[str, Path]:
    """Fig. 4 from the run directories ``(sea_state, agent) -> [run dir per seed]``; ``window``
    episodes smooth the plotted curves and the settling test, ``settle_tol`` is the settling band
    (:func:`settling_episode`)."""
    from oceandiv.viz.plots import plot_training_grid

    if not 0.0 < final_frac <= 1.0:
        raise ValueError(f"final_frac must be in (0, 1], got {final_frac!r}")
    out = Path(out_dir)
    curves = load_curves(runs, metrics)
    rows, final, settle = [], [], []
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
                tail = end_episodes(n, final_frac)
                per_seed = arr[:, -tail:].mean(1)
                final.append({"sea_state": sea, "agent": agent, "metric": m, "episodes": n, "episodes_cut": cut, "last_episodes": tail,
                              "mean": float(per_seed.mean()), "std": float(per_seed.std()), "seeds": arr.shape[0]})
                w = max(1, min(int(window), n))
                if w + tail > n:
                    raise ValueError(f"Fig. 4, {sea} / {agent}: curves of {n} episodes are too short for the settling "
                                     f"test with window={window} and final_frac={final_frac} (the last {tail} "
                                     f"episodes): window + last episodes must be <= {n}; lower fig4.window or "
                                     "fig4.final_frac, or train more episodes")
                for i, (d, x) in enumerate(zip(runs[(sea, agent)], arr)):
                    settle.append({"sea_state": sea, "agent": agent, "metric": m, "run": Path(d).name, "seed_index": i,
                                   "episodes": n, "window": w, "tol": settle_tol,
                                   **settling_episode(x, w, tail, settle_tol)})
    paths = {"curves_csv": write_csv(rows, out / "fig4_training_curves.csv"),
             "final_csv": write_csv(final, out / "fig4_final.csv"),
             "convergence_csv": write_csv(settle, out / "fig4_convergence.csv")}
    n_min = min(len(s) for pa in curves.values() for pm in pa.values() for ss in pm.values() for s in ss)
    paths["png"] = plot_training_grid(curves, out / "fig4_training_curves.png", metrics=metrics,
                                      window=max(1, min(int(window), n_min)), pdf=True, title=title)
    return paths
