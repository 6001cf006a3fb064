"""A still picture of a recorded episode, drawn from the ``.rrd`` file itself.

:func:`read_recording` reads a recording with rerun's own reader (``rerun.chunk.RrdReader``);
:func:`episode_arrays` turns what :class:`~oceandiv.viz.rerun_log.EpisodeRecorder` logged into
arrays; :func:`plot_recording` draws them as the viewer's default blueprint lays them out, for
documents and machines without a display: (a) the top view (east, north; m) with the seabed depth,
the sensor nodes coloured by their buffer fill at the last frame, the USV, each AUV's path and the
collection events; (b) reward, (c) power per AUV and the fleet's EC, (d) depth against its reference, per
AUV over the episode's steps. Every drawn value comes from the file, in the recording's view frame
(east, north, up = ``(y, x, -z)`` of NED; ``rerun_log.ned_to_view``).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from oceandiv.viz.plots import save

__all__ = ["read_recording", "episode_arrays", "plot_recording"]

_ROW_ID = "rerun.controls.RowId"


def read_recording(path: str | Path) -> tuple[dict[str, dict], dict[str, list[dict]]]:
    """``(static, temporal)`` of an ``.rrd``: entity path -> its static fields merged in logging
    order / its temporal rows (``{"step": ..., "Archetype:field": value, ...}``) in logging order.

    Durations and timestamps (e.g. the ``sim_time`` timeline) are read as int64 nanoseconds.
    """
    import pyarrow as pa
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {str(path)!r}")
    static_rows, rows = defaultdict(list), defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = {}
        for name in batch.schema.names:
            col = batch.column(name)
            if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
                col = col.cast(pa.int64())
            cols[name] = col.to_pylist()
        for values in zip(*cols.values()):
            (static_rows if chunk.is_static else rows)[chunk.entity_path].append(dict(zip(cols, values)))
    static = {}
    for entity, rs in static_rows.items():
        merged = {}
        for r in sorted(rs, key=lambda r: r[_ROW_ID]):  # row ids grow with logging time
            merged.update({k: v for k, v in r.items() if v is not None})
        static[entity] = merged
    return static, {k: sorted(v, key=lambda r: r[_ROW_ID]) for k, v in rows.items()}


def _last(rows: list[dict], field: str):
    for r in reversed(rows):
        if r.get(field) is not None:
            return r[field]
    return None


def _series(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(steps ``[T]``, values ``[T, n]``) of a ``Scalars`` entity."""
    rs = [r for r in rows if r.get("Scalars:scalars") is not None]
    if not rs:  # a recording of the initial state only (steps=0)
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    return (np.array([r["step"] for r in rs], dtype=np.int64),
            np.array([r["Scalars:scalars"] for r in rs], dtype=np.float64))


def _rgb(u32) -> np.ndarray:
    """rerun's packed ``0xRRGGBBAA`` colours -> RGB in [0, 1]."""
    u = np.asarray(u32, dtype=np.uint64)
    return np.stack(((u >> 24) & 255, (u >> 16) & 255, (u >> 8) & 255), -1).astype(np.float64) / 255.0


def episode_arrays(path: str | Path) -> dict[str, object]:
    """The episode an :class:`~oceandiv.viz.rerun_log.EpisodeRecorder` wrote to ``path``, as arrays
    (view frame, m; power W; reward per step):

    ``seabed_vertices [V, 3]``, ``seabed_triangles [F, 3]``, ``sensors [N, 3]``, ``sensor_rgb [N, 3]``
    (buffer fill at the last frame), ``usv [3]``, ``paths``: one ``[T, 3]`` per AUV, ``collections [C, 3]``
    (the SNs where a collection started, one row per collection), ``reward`` / ``power`` / ``depth``:
    ``(steps [T], values [T, n])`` with the series names in ``names``, ``auv_rgb [A, 3]``.
    """
    static, rows = read_recording(path)
    # entity paths are stored with a leading slash
    static = {k.lstrip("/"): v for k, v in static.items()}
    rows = {k.lstrip("/"): v for k, v in rows.items()}
    if "world/seabed" not in static or "world/sensors" not in static:
        raise ValueError(f"{str(path)!r} is not an episode recording of oceandiv's EpisodeRecorder "
                         f"(no world/seabed or world/sensors; entities: {sorted(static)})")
    n_auv = sum(1 for k in static if k.startswith("world/paths/auv"))
    seabed, sensors = static["world/seabed"], static["world/sensors"]
    paths = []
    for a in range(n_auv):
        strips = _last(rows.get(f"world/paths/auv{a}", []), "LineStrips3D:strips")
        paths.append(np.asarray(strips[0], dtype=np.float64) if strips else np.zeros((0, 3)))
    colors = _last(rows.get("world/sensors", []), "Points3D:colors")
    collections = _last(rows.get("world/collections", []), "Points3D:positions")
    out = {
        "seabed_vertices": np.asarray(seabed["Mesh3D:vertex_positions"], dtype=np.float64),
        "seabed_triangles": np.asarray(seabed["Mesh3D:triangle_indices"], dtype=np.int64),
        "sensors": np.asarray(sensors["Points3D:positions"], dtype=np.float64),
        "sensor_rgb": _rgb(colors) if colors else np.full((len(sensors["Points3D:positions"]), 3), 0.5),
        "usv": np.asarray(static["world/usv"]["Boxes3D:centers"][0], dtype=np.float64),
        "paths": paths,
        "collections": np.asarray(collections or np.zeros((0, 3)), dtype=np.float64).reshape(-1, 3),
        "auv_rgb": _rgb([static[f"world/paths/auv{a}"]["LineStrips3D:colors"][0] for a in range(n_auv)]),
        "names": {},
    }
    for key, entity in (("reward", "plots/reward"), ("power", "plots/power_w"), ("depth", "plots/depth_m")):
        out[key] = _series(rows.get(entity, []))
        out["names"][key] = list(static.get(entity, {}).get("SeriesLines:names", []))
    return out


def plot_recording(path: str | Path, out: str | Path | None = None, title: str | None = None,
                   pdf: bool = False) -> Path:
    """Draw the episode recorded in ``path`` (see the module docstring) to ``out`` (PNG; default:
    ``path`` with ``.png``). Returns the PNG's path."""
    ep = episode_arrays(path)
    out = Path(path).with_suffix(".png") if out is None else Path(out)
    fig = Figure(figsize=(12.5, 6.2))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.25, 1.0), wspace=0.32, hspace=0.35)
    ax = fig.add_subplot(grid[:, 0])
    v = ep["seabed_vertices"]
    depth = ax.tricontourf(v[:, 0], v[:, 1], ep["seabed_triangles"], -v[:, 2], levels=14, cmap="Blues", alpha=0.8)
    fig.colorbar(depth, ax=ax, fraction=0.04, pad=0.02, label="seabed depth (m)")
    s = ep["sensors"]
    ax.scatter(s[:, 0], s[:, 1], c=ep["sensor_rgb"], s=22, edgecolors="k", linewidths=0.4, zorder=3,
               label="sensor nodes (green empty - red full)")
    c = ep["collections"]
    if len(c):
        ax.scatter(c[:, 0], c[:, 1], s=140, facecolors="none", edgecolors="gold", linewidths=1.6, zorder=4,
                   label=f"collections ({len(c)})")
    for a, (p, rgb) in enumerate(zip(ep["paths"], ep["auv_rgb"])):
        if len(p):
            ax.plot(p[:, 0], p[:, 1], color=rgb, lw=1.6, zorder=5, label=f"AUV {a} path")
            ax.plot(p[-1, 0], p[-1, 1], "o", color=rgb, ms=6, mec="k", zorder=6)
    ax.plot(ep["usv"][0], ep["usv"][1], "ks", ms=8, zorder=6, label="USV")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax.set_title(title or f"{Path(path).name}: top view")
    rgb = {f"auv{a}": tuple(col) for a, col in enumerate(ep["auv_rgb"])}
    for row, (key, ylabel) in enumerate((("reward", "reward"), ("power", "power (W)"), ("depth", "depth (m)"))):
        axr = fig.add_subplot(grid[row, 1])
        steps, values = ep[key]
        names = ep["names"][key] or [f"{key} {i}" for i in range(values.shape[1])]
        for i, name in enumerate(names[:values.shape[1]]):
            base = name.split(" ")[0]
            axr.plot(steps, values[:, i], lw=1.0, color=rgb.get(base, "k"),
                     ls="--" if name.endswith("ref") else "-", label=name)
        if key == "depth":
            axr.invert_yaxis()  # depth grows downwards, as in the water
        axr.set_ylabel(ylabel)
        if len(steps):
            axr.legend(fontsize=6, ncol=2, loc="best")
        axr.grid(alpha=0.3)
    axr.set_xlabel("step")  # RL steps of env.rl_dt_s each
    return save(fig, out, pdf=pdf)
