"""The shared Matplotlib figures (oceandiv.viz.plots): what they draw, read back from the figure."""

import math

import numpy as np

from oceandiv.viz import plots
from oceandiv.viz.plots import continuous_yaw


def test_continuous_yaw_removes_the_wraps_and_keeps_each_reference_beside_its_heading():
    two_pi = 2 * math.pi
    yaw = np.array([[3.0, 0.0], [-3.1, 0.5], [-2.9, 1.0], [3.1, 1.5]])  # [T, 2]: AUV 0 crosses south twice
    ref = np.array([[-3.0, 0.1], [3.1, 0.4], [3.0, 1.2], [-3.1, 1.4]])
    u, r = continuous_yaw(yaw, ref)
    np.testing.assert_allclose(u[:, 0], [3.0, two_pi - 3.1, two_pi - 2.9, 3.1])
    np.testing.assert_allclose(u[:, 1], yaw[:, 1])  # nothing to unwrap
    np.testing.assert_allclose(r - u, np.arctan2(np.sin(ref - yaw), np.cos(ref - yaw)))
    assert np.abs(r - u).max() < 0.5  # never 2 pi apart
    np.testing.assert_allclose(continuous_yaw(yaw[:, 0]), u[:, 0])  # the heading alone


def test_fig5_plot_draws_yaw_and_reference_without_the_wrap(tmp_path, monkeypatch):
    drawn = {}
    monkeypatch.setattr(plots, "save", lambda fig, path, pdf=False: drawn.setdefault("fig", fig) and path)
    t = np.arange(4.0)
    traj = {"pid": {"t_s": t, "yaw": np.array([3.1, -3.1, -3.0, 3.05]), "yaw_ref": np.array([-3.1, 3.1, 3.1, 3.1]),
                    "depth": t + 20, "depth_ref": t * 0 + 20}}
    stats = {"pid": {"yaw_err_mean": (0.1, 0.01), "yaw_err_std": (0.05, 0.0), "depth_err_mean": (1.0, 0.1),
                     "depth_err_std": (0.5, 0.0), "yaw_mse": (0.02, 0.0), "depth_mse": (1.5, 0.0)}}
    plots.plot_controller_comparison(traj, stats, tmp_path / "f.png")
    ax = next(a for a in drawn["fig"].axes if a.get_ylabel() == "yaw (deg)")
    yaw, ref = (np.radians(line.get_ydata()) for line in ax.get_lines()[:2])
    np.testing.assert_allclose(yaw, [3.1, 2 * math.pi - 3.1, 2 * math.pi - 3.0, 3.05])
    assert np.abs(ref - yaw).max() < 0.25  # the reference stays beside the heading


def test_fig5_plot_sets_the_under_way_errors_beside_the_all_steps_ones(tmp_path, monkeypatch):
    drawn = {}
    monkeypatch.setattr(plots, "save", lambda fig, path, pdf=False: drawn.setdefault("fig", fig) and path)
    t = np.arange(5.0)
    traj = {c: {"t_s": t, "yaw": t * 0.1, "yaw_ref": t * 0.0, "depth": t + 20, "depth_ref": t * 0 + 20} for c in ("pid", "smc")}
    base = {"yaw_err_mean": (0.1, 0.01), "yaw_err_std": (0.05, 0.0), "depth_err_mean": (1.0, 0.1),
            "depth_err_std": (0.5, 0.0), "yaw_mse": (0.02, 0.0), "depth_mse": (1.5, 0.0)}
    moving = {"yaw_err_mean_moving": (0.3, 0.02), "yaw_err_std_moving": (0.1, 0.0),
              "depth_err_mean_moving": (2.0, 0.2), "depth_err_std_moving": (0.7, 0.0)}

    def heights(stats):
        drawn.clear()
        plots.plot_controller_comparison(traj, stats, tmp_path / "f.png")
        yaw_panel = next(ax for ax in drawn["fig"].axes if ax.get_ylabel() == "yaw error mean |e| (rad)")
        return sorted(round(p.get_height(), 6) for p in yaw_panel.patches)

    assert heights({c: base for c in traj}) == [0.1, 0.1]
    assert heights({c: {**base, **moving} for c in traj}) == [0.1, 0.1, 0.3, 0.3]


def test_continuous_yaw_skips_a_missing_sample_instead_of_blanking_the_rest():
    two_pi = 2 * math.pi
    u = continuous_yaw(np.array([3.0, np.nan, -3.1, -3.0]))
    assert np.isnan(u[1])
    np.testing.assert_allclose(u[[0, 2, 3]], [3.0, two_pi - 3.1, two_pi - 3.0])
    np.testing.assert_allclose(continuous_yaw(np.array([np.nan, 3.0, -3.1]))[1:], [3.0, two_pi - 3.1])
    grid = continuous_yaw(np.array([[3.0, 0.0], [np.nan, 0.5], [-3.1, 1.0]]))  # along axis 0, per column
    np.testing.assert_allclose(grid[[0, 2]], [[3.0, 0.0], [two_pi - 3.1, 1.0]])
