"""Matplotlib figures shared by the recipes, PNG and PDF.

Figures are built with ``matplotlib.figure.Figure`` (no pyplot), so writing them needs no display
and never changes the backend of the caller (a notebook keeps its inline figures)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

__all__ = ["plot_tracking", "plot_training_curves", "save"]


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
        axes[0].plot(t, np.degrees(eta[:, 5]), color=color, label=f"{label} yaw")
        axes[1].plot(t, eta[:, 2], color=color, label=f"{label} depth")
        axes[2].plot(t, np.degrees(cmd[:, 0]), color=color, lw=0.8, label=f"{label} rudder")
        axes[2].plot(t, np.degrees(cmd[:, 1]), color=color, lw=0.8, ls="--", label=f"{label} stern plane")
        if i == 0:
            axes[0].plot(t, np.degrees(np.arctan2(np.sin(ref[:, 0]), np.cos(ref[:, 0]))), "k:", label="reference")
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

