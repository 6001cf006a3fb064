"""Matplotlib figures shared by the recipes, PNG and PDF.

Figures are built with ``matplotlib.figure.Figure`` (no pyplot), so writing them needs no display
and never changes the backend of the caller (a notebook keeps its inline figures)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from oceandiv.physics.kinematics import wrap_angle

__all__ = ["continuous_yaw", "plot_tracking", "plot_training_curves", "plot_training_grid", "plot_candidate_paths_2d",
           "plot_candidate_paths_3d", "plot_controller_comparison", "plot_selection_comparison", "smooth", "save"]


def save(fig, path: str | Path, pdf: bool = False) -> Path:
    """Write ``fig`` to ``path`` (PNG) and, when asked, a PDF beside it; close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    if pdf:
        fig.savefig(path.with_suffix(".pdf"), bbox_inches="tight")
    return path


def _np(x) -> np.ndarray:
    return x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def continuous_yaw(yaw, ref=None, axis: int = 0):
    """Headings ``yaw`` (rad, wrapped) without their 2 pi jumps along the time ``axis``
    (``np.unwrap``), and, given ``ref`` (rad, same shape), the reference placed within pi of them
    (``yaw + wrap(ref - yaw)``): a heading and its reference a few hundredths of a radian apart
    across south (+-pi) plot a few hundredths apart, not 2 pi. Returns ``yaw`` or ``(yaw, ref)``."""
    y = _np(yaw).astype(np.float64)
    # a missing sample (NaN) must not blank every later one, as np.unwrap's running sum would:
    # unwrap with each gap held at the last finite heading, then leave the gaps empty
    yt = np.moveaxis(y, axis, 0)
    finite = np.isfinite(yt)
    last = np.where(finite, np.arange(len(yt)).reshape(-1, *[1] * (yt.ndim - 1)), 0)
    np.maximum.accumulate(last, axis=0, out=last)
    held = np.take_along_axis(yt, last, axis=0)
    u = np.unwrap(np.where(np.isfinite(held), held, 0.0), axis=0)
    u = np.moveaxis(np.where(finite, u, np.nan), 0, axis)
    return u if ref is None else (u, u + wrap_angle(_np(ref).astype(np.float64) - y))


def plot_tracking(runs: Mapping[str, Mapping], path: str | Path, env_index: int = 0, auv_index: int = 0,
                  title: str | None = None, pdf: bool = False) -> Path:
    """Yaw and depth, reference vs actual, and fin commands of one vehicle, for one or more runs.

    Args:
        runs: label -> :meth:`oceandiv.simulation.ClosedLoop.rollout` output (tensors ``[T, E, A, ...]``).
        path: PNG path.
    """
    fig = Figure(figsize=(9, 8))
    axes = fig.subplots(3, 1, sharex=True)
    for i, (label, r) in enumerate(runs.items()):
        t = _np(r["t_s"])
        eta = _np(r["eta"])[:, env_index, auv_index]
        ref = _np(r["references"])[:, env_index, auv_index]
        cmd = _np(r["command"])[:, env_index, auv_index]
        color = f"C{i}"
        yaw, yaw_ref = continuous_yaw(eta[:, 5], ref[:, 0])
        axes[0].plot(t, np.degrees(yaw), color=color, label=f"{label} yaw")
        axes[1].plot(t, eta[:, 2], color=color, label=f"{label} depth")
        axes[2].plot(t, np.degrees(cmd[:, 0]), color=color, lw=0.8, label=f"{label} rudder")
        axes[2].plot(t, np.degrees(cmd[:, 1]), color=color, lw=0.8, ls="--", label=f"{label} stern plane")
        if i == 0:
            axes[0].plot(t, np.degrees(yaw_ref), "k:", label="reference")
            axes[1].plot(t, ref[:, 1], "k:", label="reference")
    axes[0].set_ylabel("yaw (deg)")
    axes[1].set_ylabel("depth (m)")
    axes[1].invert_yaxis()
    axes[2].set_ylabel("fin command (deg)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="best")
    if title:
        fig.suptitle(title)
    return save(fig, path, pdf)


def plot_training_curves(curves: Mapping[str, Mapping[str, Sequence[Sequence[float]]]], path: str | Path,
                         metrics: Sequence[str] = ("sdr_mbps", "ssn", "ec_w"), pdf: bool = False,
                         title: str | None = None) -> Path:
    """Per-episode metrics, mean and min-max band over seeds, one panel per metric.

    Args:
        curves: label -> metric -> list over seeds of per-episode values.
    """
    fig = Figure(figsize=(4.2 * len(metrics), 3.4))
    axes = fig.subplots(1, len(metrics), squeeze=False)
    for i, (label, per_metric) in enumerate(curves.items()):
        for ax, m in zip(axes[0], metrics):
            seeds = [np.asarray(s, dtype=float) for s in per_metric.get(m, []) if len(s)]
            if not seeds:
                continue
            n = min(len(s) for s in seeds)
            arr = np.stack([s[:n] for s in seeds])
            x = np.arange(1, n + 1)
            mean = arr.mean(0)
            ax.plot(x, mean, color=f"C{i}", label=label)
            if arr.shape[0] > 1:
                ax.fill_between(x, arr.min(0), arr.max(0), color=f"C{i}", alpha=0.2)
            ax.set_title(m)
            ax.set_xlabel("episode")
            ax.grid(alpha=0.3)
    for ax in axes[0]:
        if ax.lines:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, pdf)



_AUV_STYLES = ("-", "--", ":", "-.")


def smooth(values, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` samples (the first samples average what exists)."""
    v = np.asarray(values, dtype=float)
    if not (isinstance(window, int) and window >= 1):
        raise ValueError(f"smooth window must be an integer >= 1, got {window!r}")
    if window == 1 or v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    n = np.arange(1, v.size + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


_METRIC_LABELS = {"sdr_mbps": "SDR (Mbit/s)", "ssn": "SSN", "ec_w": "EC (W)", "return": "return",
                  "data_mbit": "data (Mbit)"}


def plot_training_grid(curves: Mapping[str, Mapping[str, Mapping[str, Sequence[Sequence[float]]]]],
                       path: str | Path, metrics: Sequence[str] = ("sdr_mbps", "ssn", "ec_w"),
                       window: int = 1, pdf: bool = False, title: str | None = None) -> Path:
    """Paper Fig. 4: one column per condition (sea state), one row per metric; per agent the mean
    over seeds of the (``window``-smoothed) per-episode values with a +- 1 std band.

    Args:
        curves: condition -> agent -> metric -> list over seeds of per-episode values.
    """
    conds = list(curves)
    if not conds:
        raise ValueError("plot_training_grid: no curves")
    fig = Figure(figsize=(4.2 * len(conds), 2.9 * len(metrics)))
    axes = fig.subplots(len(metrics), len(conds), squeeze=False, sharex="col")
    agents = list(dict.fromkeys(a for c in conds for a in curves[c]))
    for j, cond in enumerate(conds):
        for i, m in enumerate(metrics):
            ax = axes[i][j]
            for a_i, agent in enumerate(agents):
                seeds = [smooth(s, window) for s in curves[cond].get(agent, {}).get(m, []) if len(s)]
                if not seeds:
                    continue
                n = min(len(s) for s in seeds)
                arr = np.stack([s[:n] for s in seeds])
                x = np.arange(1, n + 1)
                mean, std = arr.mean(0), arr.std(0)
                n_seeds = arr.shape[0]
                ax.plot(x, mean, color=f"C{a_i}", label=f"{agent} ({n_seeds} seed{'s' if n_seeds > 1 else ''})")
                if arr.shape[0] > 1:
                    ax.fill_between(x, mean - std, mean + std, color=f"C{a_i}", alpha=0.2)
            if i == 0:
                ax.set_title(cond)
            if j == 0:
                ax.set_ylabel(_METRIC_LABELS.get(m, m))
            if i == len(metrics) - 1:
                ax.set_xlabel("episode")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, pdf)


def _candidate_legend(ax, k: int, q) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=f"C{i}", label=f"k={i}" + ("" if q is None else f" (Q={q[i]:.3g})"))
               for i in range(k)]
    ax.legend(handles=handles, fontsize=6, loc="best")


def plot_candidate_paths_2d(paths, stage_labels: Sequence[str], path: str | Path, sensors=None, q=None,
                            area_m: float | None = None, margin_m: float = 15.0, title: str | None = None,
                            pdf: bool = False) -> Path:
    """Paper Fig. 3: top view (east, north) of K candidate paths per denoising stage.

    Args:
        paths: NED positions ``[S, K, T, A, 3]`` (m); colour = candidate, line style = AUV.
        stage_labels: S panel titles. sensors: optional sensor-node positions ``[N, 3]`` (NED).
        q: optional ``[S, K]`` values shown in the legends.
        area_m: the task area's side (m), drawn as a dashed border when given.
        margin_m: the view is the square around all paths plus this margin (m).
    """
    p = _np(paths)
    if p.ndim != 5 or p.shape[-1] != 3:
        raise ValueError(f"paths must have shape [S, K, T, A, 3], got {list(p.shape)}")
    S, K, _, A, _ = p.shape
    qv = None if q is None else _np(q)
    fig = Figure(figsize=(4.4 * S, 4.6))
    axes = fig.subplots(1, S, squeeze=False, sharex=True, sharey=True)[0]
    # A square window around all paths (+ margin_m); the task area's border is drawn dashed.
    lo, hi = p[..., :2].reshape(-1, 2).min(0) - margin_m, p[..., :2].reshape(-1, 2).max(0) + margin_m
    half = (hi - lo).max() / 2
    mid = (hi + lo) / 2
    lim = ((mid[1] - half, mid[1] + half), (mid[0] - half, mid[0] + half))  # (east, north)
    for s, ax in enumerate(axes):
        if sensors is not None:
            sn = _np(sensors)
            ax.scatter(sn[:, 1], sn[:, 0], s=6, color="0.6", marker="s", label="sensor nodes", zorder=1)
        for k in range(K):
            for a in range(A):
                ax.plot(p[s, k, :, a, 1], p[s, k, :, a, 0], color=f"C{k}", ls=_AUV_STYLES[a % 4], lw=1.2, zorder=2)
                ax.plot(p[s, k, -1, a, 1], p[s, k, -1, a, 0], "o", color=f"C{k}", ms=3, zorder=3)
        ax.plot(p[s, 0, 0, :, 1], p[s, 0, 0, :, 0], "k^", ms=6, label="start", zorder=4)
        ax.set_title(stage_labels[s], fontsize=9)
        ax.set_xlabel("east (m)")
        ax.set_aspect("equal", adjustable="box")
        if area_m is not None:
            ax.plot([0, area_m, area_m, 0, 0], [0, 0, area_m, area_m, 0], color="0.4", ls="--", lw=0.8, zorder=1)
        ax.set_xlim(*lim[0])
        ax.set_ylim(*lim[1])
        ax.grid(alpha=0.3)
        _candidate_legend(ax, K, None if qv is None else qv[s])
    axes[0].set_ylabel("north (m)")
    fig.suptitle((title + "\n" if title else "") + "line style: AUV (solid 0, dashed 1); dot: end; triangle: start; "
                 "dashed box: task area",
                 fontsize=9)
    fig.tight_layout()
    return save(fig, path, pdf)


def plot_candidate_paths_3d(paths, stage_labels: Sequence[str], path: str | Path, seabed=None, sensors=None,
                            title: str | None = None, pdf: bool = False) -> Path:
    """Paper Fig. 7: the candidate paths per denoising stage in 3-D (east, north, up = -depth) over
    the seabed (``seabed``: NED grid ``[n, n, 3]``) with the sensor nodes and the sea surface."""
    p = _np(paths)
    if p.ndim != 5 or p.shape[-1] != 3:
        raise ValueError(f"paths must have shape [S, K, T, A, 3], got {list(p.shape)}")
    S, K, _, A, _ = p.shape
    fig = Figure(figsize=(5.0 * S, 4.8))
    for s in range(S):
        ax = fig.add_subplot(1, S, s + 1, projection="3d")
        if seabed is not None:
            g = _np(seabed)
            ax.plot_surface(g[..., 1], g[..., 0], -g[..., 2], color="tan", alpha=0.35, linewidth=0, shade=True)
            lo, hi = g[..., 1].min(), g[..., 1].max()
            lo2, hi2 = g[..., 0].min(), g[..., 0].max()
            xx, yy = np.meshgrid([lo, hi], [lo2, hi2])
            ax.plot_surface(xx, yy, np.zeros_like(xx), color="lightskyblue", alpha=0.15, linewidth=0)
        if sensors is not None:
            sn = _np(sensors)
            ax.scatter(sn[:, 1], sn[:, 0], -sn[:, 2], s=5, color="0.35", marker="s", depthshade=False)
        for k in range(K):
            for a in range(A):
                ax.plot(p[s, k, :, a, 1], p[s, k, :, a, 0], -p[s, k, :, a, 2], color=f"C{k}", ls=_AUV_STYLES[a % 4],
                        lw=1.3)
        ax.set_title(stage_labels[s], fontsize=9)
        ax.set_xlabel("east (m)", fontsize=8)
        ax.set_ylabel("north (m)", fontsize=8)
        ax.set_zlabel("up (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.view_init(elev=28, azim=-60)
    if title:
        fig.suptitle(title, fontsize=9)
    return save(fig, path, pdf)


def _bars(ax, labels: Sequence[str], stats: Mapping[str, Mapping], metric: str, ylabel: str, paper=None,
          shift: float = 0.0, width: float = 0.8, **bar) -> None:
    means = [stats[lb][metric][0] if metric in stats[lb] else np.nan for lb in labels]
    stds = [stats[lb][metric][1] if metric in stats[lb] else 0.0 for lb in labels]
    x = np.arange(len(labels))
    ax.bar(x + shift, means, width, yerr=stds, color=[f"C{i}" for i in range(len(labels))], capsize=3, alpha=0.85,
           **bar)
    if paper is not None:
        for i, lb in enumerate(labels):
            if lb in paper:
                ax.plot([i - 0.4, i + 0.4], [paper[lb], paper[lb]], "k--", lw=1)
    ax.set_xticks(x, labels, fontsize=7, rotation=0)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.grid(alpha=0.3, axis="y")


def plot_controller_comparison(traj: Mapping[str, Mapping], stats: Mapping[str, Mapping[str, tuple]],
                               path: str | Path, title: str | None = None, pdf: bool = False) -> Path:
    """Paper Fig. 5: (a) yaw and depth, actual vs reference, of one AUV per controller; (b) the
    tracking-error statistics (mean |e| with the std of |e| as error bar, beside it, hatched, the same
    under way when ``stats`` has the ``*_moving`` metrics; and the MSE).

    Args:
        traj: controller -> ``t_s, yaw, yaw_ref`` (rad), ``depth, depth_ref`` (m), arrays ``[T]``.
        stats: controller -> metric -> (mean, std over episodes), metrics ``yaw_err_mean``,
            ``yaw_err_std``, ``depth_err_mean``, ``depth_err_std``, ``yaw_mse``, ``depth_mse``.
    """
    labels = list(traj)
    fig = Figure(figsize=(13, 6.5))
    gs = fig.add_gridspec(2, 3, width_ratios=[2.2, 1, 1])
    ay, ad = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0])
    for i, lb in enumerate(labels):
        r = traj[lb]
        yaw, yaw_ref = continuous_yaw(r["yaw"], r["yaw_ref"])
        ay.plot(r["t_s"], np.degrees(yaw), color=f"C{i}", lw=1.1, label=f"{lb}")
        ay.plot(r["t_s"], np.degrees(yaw_ref), color=f"C{i}", lw=0.8, ls=":", label=f"{lb} reference")
        ad.plot(r["t_s"], r["depth"], color=f"C{i}", lw=1.1, label=f"{lb}")
        ad.plot(r["t_s"], r["depth_ref"], color=f"C{i}", lw=0.8, ls=":", label=f"{lb} reference")
    ay.set_ylabel("yaw (deg)")
    ad.set_ylabel("depth (m)")
    ad.invert_yaxis()
    ad.set_xlabel("time (s)")
    for ax in (ay, ad):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, ncol=3)
    ay.set_title("(a) yaw and depth: actual (solid) and reference (dotted), AUV 0", fontsize=9)
    panels = [(gs[0, 1], "yaw_err_mean", "yaw error mean |e| (rad)", "(b) mean |e|, error bar: std of |e|"),
              (gs[1, 1], "depth_err_mean", "depth error mean |e| (m)", None),
              (gs[0, 2], "yaw_mse", "yaw MSE (rad^2)", "(b) MSE, error bar: std over episodes"),
              (gs[1, 2], "depth_mse", "depth MSE (m^2)", None)]
    for spec, m, ylabel, head in panels:
        ax = fig.add_subplot(spec)
        if head:
            ax.set_title(head, fontsize=9)
        if m.endswith("_err_mean"):
            # error bar: the std of |e| within episodes (the paper's sigma), averaged over episodes
            def within(metric):
                std_m = metric.replace("_mean", "_std")
                return {lb: {metric: (stats[lb][metric][0], stats[lb].get(std_m, (0.0, 0.0))[0])} for lb in labels}
            moving = f"{m}_moving"
            if all(moving in stats[lb] for lb in labels):  # beside it, the same under way (hovering left out)
                _bars(ax, labels, within(m), m, ylabel, shift=-0.2, width=0.4, label="every step")
                _bars(ax, labels, within(moving), moving, ylabel, shift=0.2, width=0.4, hatch="//", label="under way")
                ax.legend(fontsize=6)
            else:
                _bars(ax, labels, within(m), m, ylabel)
        else:
            _bars(ax, labels, stats, m, ylabel)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, pdf)


def plot_selection_comparison(traj: Mapping[str, Mapping], stats: Mapping[str, Mapping[str, tuple]],
                              path: str | Path, title: str | None = None, paper: Mapping | None = None,
                              pdf: bool = False) -> Path:
    """Paper Fig. 6: the critic's choice (OA) vs the other candidates (CA1..) vs TD3 from one state.

    Top: yaw and depth of AUV 0 and the executed action's Q over time; bottom: bars of E[Q], SDR,
    EC and SSN (mean +- std over start states).

    Args:
        traj: strategy -> ``t_s, yaw, yaw_ref, depth, depth_ref, q`` arrays ``[T]``.
        stats: strategy -> metric -> (mean, std), metrics ``expected_q``, ``sdr_mbps``, ``ec_w``, ``ssn``.
        paper: optional metric -> strategy -> the paper's value (dashed marks).
    """
    labels = list(traj)
    fig = Figure(figsize=(14, 7.5))
    gs = fig.add_gridspec(2, 12)
    ay, ad, aq = fig.add_subplot(gs[0, 0:4]), fig.add_subplot(gs[0, 4:8]), fig.add_subplot(gs[0, 8:12])
    for i, lb in enumerate(labels):
        r = traj[lb]
        ay.plot(r["t_s"], np.degrees(continuous_yaw(r["yaw"])), color=f"C{i}", lw=1.0, label=lb)
        ad.plot(r["t_s"], r["depth"], color=f"C{i}", lw=1.0, label=lb)
        aq.plot(r["t_s"][:len(r["q"])], r["q"], color=f"C{i}", lw=1.0, label=lb)  # Q(s_t, a_t) at t
    ay.set_ylabel("yaw (deg)")
    ad.set_ylabel("depth (m)")
    ad.invert_yaxis()
    aq.set_ylabel("Q of the executed action")
    for ax in (ay, ad, aq):
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    ay.legend(fontsize=7)
    ay.set_title("(a) yaw, AUV 0", fontsize=9)
    ad.set_title("(a) depth, AUV 0", fontsize=9)
    aq.set_title("(b) Q over the episode (TD3: its own critic)", fontsize=9)
    paper = paper or {}
    for j, (m, ylabel) in enumerate((("expected_q", "E[Q]"), ("sdr_mbps", "SDR (Mbit/s)"), ("ec_w", "EC (W)"),
                                     ("ssn", "SSN"))):
        ax = fig.add_subplot(gs[1, 3 * j:3 * j + 3])
        _bars(ax, labels, stats, m, ylabel, paper.get(m))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, pdf)
