"""The paper's reproduction pipeline: `make reproduce` (quick preset) end to end, and its pieces.

The quick pipeline runs once as a subprocess (like `make reproduce PRESET=quick`); the tests then
check every stage's files, that Table II's Markdown says what its CSV says, that RESULTS.md is
built from the CSVs, and that a second invocation reuses the trained runs. The pieces (candidate
policies, shared starts, run caching, recording during training) are checked in-process on tiny
configs against independent references.
"""

import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oceandiv.experiments.candidates import RankedCandidatePolicy, StageCandidatePolicy, stage_steps
from oceandiv.experiments.io import read_csv, write_csv
from oceandiv.envs.transforms import unwrap
from oceandiv.experiments.rollouts import shared_start
from oceandiv.config import compose_config
from oceandiv.experiments.pipeline import STAGES, plan_runs, preset_run_config, reproduce
from oceandiv.experiments.runs import Unusable, ensure_trained, read_run, train_parallel, unusable_because
from oceandiv.experiments.table2 import table2_markdown
from oceandiv.training.builders import keys_for, make_agent, make_env, make_transformed_env
from oceandiv.training.checkpoint import checkpoint_path, load_checkpoint

ROOT = Path(__file__).resolve().parent.parent
TINY = ["experiment=quick", "env.episode_s=10.0", "train.episodes=2", "train.warmup_frames=10",
        "train.checkpoint_every=0", "train.progress=false"]
TINY_DIFFUSION = ["agent=diffusion_td3", "agent.diffusion.n_steps=5", "agent.diffusion.channels=[16,32]",
                  "agent.diffusion.embed_dim=32"]
STAGE_FILES = {
    "fig3_candidates": ["fig3_candidates_2d.png", "fig3_candidates_2d.pdf", "fig7_candidates_3d.png",
                        "fig7_candidates_3d.pdf", "fig3_paths.csv", "fig3_candidates.csv", "fig3_stages.csv",
                        "fig3_candidates.rrd"],
    "fig4_training": ["fig4_training_curves.png", "fig4_training_curves.pdf", "fig4_training_curves.csv",
                      "fig4_final.csv"],
    "fig5_controllers": ["fig5_tracking.png", "fig5_tracking.pdf", "fig5_episodes.csv", "fig5_errors.csv",
                         "fig5_trajectories.csv"],
    "fig6_selection": ["fig6_selection.png", "fig6_selection.pdf", "fig6_episodes.csv", "fig6_metrics.csv",
                       "fig6_trajectories.csv"],
    "table2": ["table2.csv", "table2.md", "table2_episodes.csv"],
}


def run_recipe(recipe, *overrides, cwd):
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / recipe), *overrides], cwd=cwd,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, (out.stdout[-2000:], out.stderr[-4000:])
    return out.stdout


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One quick reproduction (what `make reproduce PRESET=quick` runs), shared by the tests below."""
    out = tmp_path_factory.mktemp("reproduce") / "quick"
    stdout = run_recipe("reproduce.py", "preset=quick", f"out_dir={out}", cwd=out.parent)
    return out, stdout


def test_make_reproduce_runs_the_recipe_this_suite_runs():
    """`make reproduce PRESET=quick` is the command the quick fixture runs (recipes/reproduce.py preset=quick)."""
    import shutil

    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    # --no-print-directory: under `make test` this make is a sub-make, which would print directory lines
    out = subprocess.run(["make", "--no-print-directory", "-n", "reproduce", "PRESET=quick"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    runs = [ln.split() for ln in out.stdout.splitlines() if "recipes/reproduce.py" in ln]
    assert len(runs) == 1, out.stdout
    assert runs[0][0].endswith("/python") and runs[0][1:] == ["recipes/reproduce.py", "preset=quick"], out.stdout


# ----------------------------------------------------------------------------- the quick pipeline
def test_quick_pipeline_trains_every_run_it_needs(quick):
    out, stdout = quick
    man = json.loads((out / "manifest.json").read_text())
    runs = man["runs"]
    # Fig. 4: 2 agents x 3 seas; Table II per controller: + pid and smc under es and ves (1 seed)
    assert len(runs) == 10, sorted(runs)
    assert {r["status"] for r in runs.values()} == {"trained"}
    for name, r in runs.items():
        run = out / "runs" / name
        assert (run / "checkpoints" / "last.pt").stat().st_size > 0
        rows = read_csv(run / "training_curves.csv")
        assert len(rows) == r["episodes"] == 2
        assert r["frames"] == 2 * 20  # 2 episodes x 20 steps of 1 s
        # the command that trained it travels with the run (run.json) and into the manifest
        assert read_run(run)["commands"] == r["commands"] == [man["command"]]
    assert man["command"].startswith("python recipes/reproduce.py") and "preset=quick" in man["command"]
    if (ROOT / ".git").exists():  # the code that produced the results, stated in RESULTS.md
        assert re.fullmatch(r"[0-9a-f]{12}( \+ uncommitted changes [0-9a-f]{8})?", man["machine"]["code"]), man["machine"]


@pytest.mark.parametrize("stage", sorted(STAGE_FILES))
def test_each_figure_stage_writes_non_empty_png_pdf_and_csv(quick, stage):
    out, _ = quick
    for name in STAGE_FILES[stage]:
        path = out / stage / name
        assert path.is_file() and path.stat().st_size > 0, path
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        if name.endswith(".pdf"):
            assert path.read_bytes()[:5] == b"%PDF-"
        if name.endswith(".csv"):
            assert len(read_csv(path)) >= 1


def test_reference_rates_average_within_episodes_per_env_over_the_decision_period():
    from oceandiv.experiments.fig5_controllers import reference_rates

    episodes, steps, envs, auvs, dt = 2, 4, 3, 2, 0.5
    depth = np.zeros((episodes, steps, envs, auvs))
    yaw = np.zeros_like(depth)
    depth[0, :, 1, 0] = [10.0, 11.0, 10.0, 12.0]  # |changes| 1, 1, 2 over 3 decisions of 0.5 s: 8/3 m/s
    depth[1, :, 1, 0] = 50.0  # the next episode starts elsewhere: no change counted across the boundary
    depth[0, :, 1, 1] = 20.0  # a hovering AUV holds its reference: zero
    yaw[1, :, 2, 1] = [3.1, -3.1, -3.0, -3.0]  # across +-pi: wrapped changes 2 pi - 6.2 and 0.1
    y, d = reference_rates(yaw, depth, dt)
    assert y.shape == d.shape == (episodes, envs)
    want_d = np.zeros((episodes, envs))
    want_d[0, 1] = (8.0 / 3.0) / auvs
    np.testing.assert_allclose(d, want_d, atol=1e-12)
    want_y = np.zeros((episodes, envs))
    want_y[1, 2] = ((2 * np.pi - 6.2 + 0.1) / 3 / dt) / auvs
    np.testing.assert_allclose(y, want_y, atol=1e-9)


def test_csvs_hold_the_expected_shapes(quick):
    out, _ = quick
    paths = read_csv(out / "fig3_candidates" / "fig3_paths.csv")
    # 3 stages x 5 candidates x 2 AUVs x (5 decisions + the start)
    assert len(paths) == 3 * 5 * 2 * 6
    assert {r["stage"] for r in paths} == {1, 2, 3}
    stages = read_csv(out / "fig3_candidates" / "fig3_stages.csv")
    assert [r["denoise_step"] for r in stages] == stage_steps([0.0, 0.5, 1.0], 5) == [0, 2, 4]
    curves = read_csv(out / "fig4_training" / "fig4_training_curves.csv")
    assert {(r["sea_state"], r["agent"]) for r in curves} == {(s, a) for s in ("ideal", "es", "ves")
                                                             for a in ("diffusion_td3", "td3")}
    # the curve means are those of the runs' own training_curves.csv (1 seed: mean = that run's value)
    run_rows = read_csv(out / "runs" / "td3_ves_s_surface_s0" / "training_curves.csv")
    got = [r["mean"] for r in curves if (r["sea_state"], r["agent"], r["metric"]) == ("ves", "td3", "ssn")]
    assert got == pytest.approx([r["ssn"] for r in run_rows])
    errors = read_csv(out / "fig5_controllers" / "fig5_errors.csv")
    assert {r["controller"] for r in errors} == {"s_surface", "pid", "smc"}
    # the controller override acts: the same policy's fins move differently under each autopilot
    fin_tv = {r["controller"]: r["mean"] for r in errors if r["metric"] == "fin_tv"}
    assert len(set(fin_tv.values())) == 3, fin_tv
    # each episode's MSEs are those of its 1 Hz samples (the trajectories CSV holds episode 0):
    # yaw errors wrapped, mean over the steps and the fleet
    traj = read_csv(out / "fig5_controllers" / "fig5_trajectories.csv")
    first = [r for r in read_csv(out / "fig5_controllers" / "fig5_episodes.csv") if r["episode"] == 0]
    assert first
    for r in first:
        rows = [t for t in traj if (t["controller"], t["env"]) == (r["controller"], r["env"])]
        yaw_e = np.array([t["yaw_ref_rad"] - t["yaw_rad"] for t in rows])
        yaw_e = (yaw_e + np.pi) % (2 * np.pi) - np.pi
        depth_e = np.array([t["depth_ref_m"] - t["depth_m"] for t in rows])
        assert r["yaw_mse"] == pytest.approx(float((yaw_e ** 2).mean()), rel=1e-5)
        assert r["depth_mse"] == pytest.approx(float((depth_e ** 2).mean()), rel=1e-5)
        # the reference rates: mean |change| between consecutive decisions (1 s apart), yaw wrapped, per
        # AUV (never across two AUVs' rows), then the fleet mean
        by_auv = [[t for t in rows if t["auv"] == a] for a in sorted({t["auv"] for t in rows})]
        yaw_d = [np.diff([t["yaw_ref_rad"] for t in ts]) for ts in by_auv]
        depth_d = [np.diff([t["depth_ref_m"] for t in ts]) for ts in by_auv]
        want_yaw = np.mean([np.abs((d + np.pi) % (2 * np.pi) - np.pi).mean() for d in yaw_d])
        assert r["yaw_ref_rate"] == pytest.approx(float(want_yaw), rel=1e-5) and want_yaw > 0
        assert r["depth_ref_rate"] == pytest.approx(float(np.mean([np.abs(d).mean() for d in depth_d])), rel=1e-5)
        # the statistics under way (hovering steps left out) are written beside the all-steps ones
        assert 0 < r["yaw_err_mean_moving"] and 0 < r["depth_err_mean_moving"]
    metrics = read_csv(out / "fig6_selection" / "fig6_metrics.csv")
    assert {r["strategy"] for r in metrics} == {"OA", "CA1", "CA2", "CA3", "CA4", "TD3"}
    eq = {r["strategy"]: r["mean"] for r in metrics if r["metric"] == "expected_q"}
    # rank r executes the r-th best candidate at every decision; at the first decision OA's value is
    # the largest by construction (later states differ), so OA's E[Q] is not checked against the others.
    assert all(np.isfinite(v) for v in eq.values())
    table = read_csv(out / "table2" / "table2.csv")
    assert {(r["controller"], r["sea_state"]) for r in table} == {(c, s) for c in ("s_surface", "pid", "smc")
                                                                 for s in ("es", "ves")}
    episodes = read_csv(out / "table2" / "table2_episodes.csv")
    for r in table:  # one episode per cell: the summary is that episode's value (summarize: test_evaluation.py)
        vals = [e[r["metric"]] for e in episodes
                if (e["controller"], e["sea_state"]) == (r["controller"], r["sea_state"])]
        assert r["n"] == len(vals) == 1
        assert r["mean"] == pytest.approx(vals[0]) and r["std"] == 0.0
    for sea in ("es", "ves"):  # each cell ran its own autopilot: the energy differs between them
        ec = [e["ec_w"] for e in episodes if e["sea_state"] == sea]
        assert len(set(ec)) == 3, (sea, ec)


_NUM = re.compile(r"^(-?[\d.e+-]+) ± (-?[\d.e+-]+)$")


def _decimals_tolerance(text: str) -> float:
    """Half a unit of the last printed digit of ``text`` (a plain or %g-formatted number)."""
    mant, _, exp = text.partition("e")
    dec = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10 ** (-dec) * (10 ** int(exp) if exp else 1)


def _parse_markdown(md: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in md.strip().splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return head, [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]


def test_table2_markdown_matches_the_csv_it_read(quick):
    out, _ = quick
    csv_path = out / "table2" / "table2.csv"
    md = (out / "table2" / "table2.md").read_text()
    assert md == table2_markdown(csv_path)
    rows = read_csv(csv_path)
    head, body = _parse_markdown(md)
    assert len(body) == 6
    names = {"S-Surface": "s_surface", "PID": "pid", "SMC": "smc", "ES": "es", "VES": "ves"}
    col = {"sdr_mbps": "SDR", "ec_w": "EC", "ssn": "SSN"}
    for cells in body:
        ctrl, sea = names[cells[0]], names[cells[1]]
        for r in (r for r in rows if (r["controller"], r["sea_state"]) == (ctrl, sea)):
            assert int(cells[2]) == r["n"]
            for which, mean_key, std_key in (("ours", "mean", "std"), ("paper", "paper_mean", "paper_std")):
                j = next(i for i, h in enumerate(head) if h.startswith(col[r["metric"]]) and h.endswith(which))
                m = _NUM.match(cells[j])
                assert m, cells[j]
                for text, value in zip(m.groups(), (r[mean_key], r[std_key])):
                    assert abs(float(text) - value) <= _decimals_tolerance(text) + 1e-12, (cells[j], value)


def test_table2_markdown_follows_an_edited_csv(tmp_path):
    rows = [{"controller": c, "sea_state": s, "metric": m, "mean": v, "std": v / 10, "n": 4, "paper_mean": None,
             "paper_std": None}
            for c, s, base in (("pid", "es", 1.0), ("smc", "ves", 2.0))
            for m, v in (("sdr_mbps", 123.456 * base), ("ec_w", 4.2 * base), ("ssn", 0.5 * base))]
    path = write_csv(rows, tmp_path / "t.csv")
    head, body = _parse_markdown(table2_markdown(path))
    assert [b[:3] for b in body] == [["PID", "ES", "4"], ["SMC", "VES", "4"]]
    assert body[0][3] == "123.5 ± 12.3" and body[1][3] == "246.9 ± 24.7"
    assert body[0][5] == "4.2 ± 0.42" and body[1][7] == "1 ± 0.1"
    assert body[0][4] == ""  # no paper value for this (made-up) cell


def test_malformed_stage_csvs_are_named_with_what_is_wrong(tmp_path):
    from oceandiv.experiments.fig4_training import load_curves
    from oceandiv.experiments.results_md import _fig5_section

    rows = [{"controller": "pid", "sea_state": "es", "metric": "ssn", "mean": 1.0, "std": 0.1, "n": 4,
             "paper_mean": None}]
    with pytest.raises(ValueError, match=r"t.csv is not a Table II CSV: it lacks columns \['paper_std'\]"):
        table2_markdown(write_csv(rows, tmp_path / "t.csv"))
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match=r"empty.csv holds no rows"):
        table2_markdown(tmp_path / "empty.csv")
    run = tmp_path / "run"
    run.mkdir()
    (run / "training_curves.csv").write_text("episode,sdr_mbps,ssn,ec_w\n")  # a run stopped before its first episode
    with pytest.raises(ValueError, match=r"training_curves.csv holds no episodes"):
        load_curves({("es", "td3"): [run]})
    stage = tmp_path / "res" / "fig5_controllers"
    stage.mkdir(parents=True)
    text, _ = _fig5_section(tmp_path / "res", None)
    assert "fig5_errors.csv` is missing (run the `fig5` stage)" in text
    (stage / "fig5_errors.csv").write_text("controller,metric,mean,std,n\n")
    text, _ = _fig5_section(tmp_path / "res", None)
    assert "fig5_errors.csv` holds no rows (run the `fig5` stage)" in text


def test_results_md_is_generated_from_the_csvs(quick, tmp_path):
    out, _ = quick
    md = (out / "RESULTS.md").read_text()
    assert md.startswith("# Results")
    assert "python recipes/reproduce.py" in md and "preset=quick" in md
    assert (out / "table2" / "table2.md").read_text() in md
    for section in ("## Setup", "## Table II", "## Fig. 4", "## Fig. 5", "## Fig. 6", "## Figs. 3 and 7",
                    "## Where and why"):
        assert section in md
    man = json.loads((out / "manifest.json").read_text())
    sea = {"es": "ES", "ves": "VES", "ideal": "ideal"}[man["preset"]["fig5"]["sea_state"]]
    assert f"## Fig. 5 — S-surface vs PID vs SMC under one policy ({sea})\n" in md  # single-sea figures name it
    assert "| yaw mean abs err under way (rad) |" in md and "leaves out each AUV's hovering steps" in md
    assert re.search(r"- Code of the experiments: commit `[0-9a-f]{12}", md) or not (ROOT / ".git").exists()
    assert f"Generated by oceandiv.experiments.results_md from {out} " in md  # out_dir is not below the report
    assert "PDF beside it in `fig4_training`" in md  # a stage folder beside the report: a relative path
    codes = {tuple(r["code"]) for r in man["runs"].values()}
    assert len(codes) == 1 and len(next(iter(codes))) == 1  # one invocation trained them all
    if (ROOT / ".git").exists():
        assert f"- Code of the training runs: `{next(iter(codes))[0]}` (all {len(man['runs'])})" in md
    for img in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / img).is_file(), img
    # the diffusion settings the runs used are stated, read from their configs
    run = next(p for p in (out / "runs").iterdir() if p.name.startswith("diffusion_td3"))
    d = json.loads((run / "run.json").read_text())["config"]["agent"]["diffusion"]
    assert f"target={d['target']} precondition={d['precondition']} n_candidates={d['n_candidates']}" in md
    assert f"time_hidden={d['time_hidden']}" in md
    assert "the autopilot holds its integrators while an AUV's propeller command is 0 (`env.hold_when_stopped=true`)" in md
    # regenerate elsewhere with figures copied to a docs folder: links point at the copies
    run_recipe("results.py", f"results_dir={out}", f"out={tmp_path / 'R.md'}", f"docs_dir={tmp_path / 'docs'}",
               cwd=tmp_path)
    md2 = (tmp_path / "R.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md2)
    assert len(links) == 5 and all(link.startswith("docs/") and (tmp_path / link).is_file() for link in links)
    # its inputs beside the figures: the report regenerates from them alone (figures aside)
    data = tmp_path / "docs" / "data"
    assert (data / "manifest.json").read_bytes() == (out / "manifest.json").read_bytes()
    assert len(list((data / "runs").glob("*/run.json"))) == 10 and not list(data.rglob("*.pt"))
    for name in ("fig5_controllers/fig5_episodes.csv", "fig6_selection/fig6_episodes.csv"):  # per-episode data
        assert (data / name).read_bytes() == (out / name).read_bytes()
    for run in (out / "runs").iterdir():  # Fig. 4's raw per-episode data too
        assert (data / "runs" / run.name / "training_curves.csv").read_bytes() == \
            (run / "training_curves.csv").read_bytes()
    from oceandiv.experiments.results_md import results_markdown

    again = results_markdown(data, tmp_path / "R.md")
    from oceandiv.experiments.results_md import write_results_md

    write_results_md(data, tmp_path / "R2.md", docs_dir=tmp_path / "docs")  # from the copies: they stay
    assert (data / "manifest.json").read_bytes() == (out / "manifest.json").read_bytes()
    # by default the recipe writes where the reproduction's preset does (manifest preset.results_md,
    # preset.docs_dir), not over the root RESULTS.md
    own = tmp_path / "own"
    shutil.copytree(data, own)
    man_own = json.loads((own / "manifest.json").read_text())
    man_own["preset"].update(results_md=str(tmp_path / "own_report.md"), docs_dir=str(tmp_path / "own_docs"))
    (own / "manifest.json").write_text(json.dumps(man_own))
    run_recipe("results.py", f"results_dir={own}", cwd=tmp_path)
    assert (tmp_path / "own_report.md").is_file() and not (tmp_path / "RESULTS.md").exists()
    assert json.loads((tmp_path / "own_docs" / "data" / "manifest.json").read_text()) == man_own
    assert [ln for ln in again.splitlines() if "| S-Surface |" in ln] == [ln for ln in md2.splitlines()
                                                                          if "| S-Surface |" in ln]
    # a value changed in the CSV shows up in the regenerated file (nothing is cached or typed in)
    rows = read_csv(out / "fig6_selection" / "fig6_metrics.csv")
    for r in rows:
        if (r["strategy"], r["metric"]) == ("OA", "expected_q"):
            r["mean"], r["std"] = 777.25, 0.0
    edited = tmp_path / "edited"
    shutil.copytree(out, edited, ignore=shutil.ignore_patterns("runs", "logs"))
    write_csv(rows, edited / "fig6_selection" / "fig6_metrics.csv")
    assert "| OA | 777.2 ± 0 |" in results_markdown(edited, edited / "RESULTS.md")
    # the budget line states the share of the paper's frames; the caveat goes once the budget is the paper's
    assert "(0.0133 % of the paper's 300000)" in md and "may be less converged than its" in md
    man = json.loads((edited / "manifest.json").read_text())
    for r in man["runs"].values():
        r["frames"], r["train"]["updates_per_step"] = 300000, 1.0
    (edited / "manifest.json").write_text(json.dumps(man))
    full = results_markdown(edited, edited / "RESULTS.md")
    assert "(100 % of the paper's 300000)" in full and "may be less converged" not in full
    # Table II's caption states the settings its stage ran with, not a later invocation's preset
    assert "x 1 evaluation envs x 1 episode(s) (n)" in full
    man["preset"]["table2"].update(seeds=9, episodes=4)
    (edited / "manifest.json").write_text(json.dumps(man))
    assert "x 1 evaluation envs x 1 episode(s) (n)" in results_markdown(edited, edited / "RESULTS.md")
    # a missing stage is reported, not fatal
    shutil.rmtree(edited / "fig5_controllers")
    assert "Not in this reproduction" in results_markdown(edited, edited / "RESULTS.md")


def test_fig5_and_table2_refuse_a_policy_whose_episodes_may_end_early(tmp_path, monkeypatch):
    from oceandiv.experiments.fig5_controllers import controller_experiment
    from oceandiv.training.loop import Trainer

    ckpt = Trainer(compose_config([*TINY, "agent=td3", "env.terminate_on_collision=true"]), tmp_path).checkpoint()
    with pytest.raises(ValueError, match=r"trained with env.terminate_on_collision=true; Fig. 5 needs episodes"):
        controller_experiment(ckpt, {"pid": {"name": "pid"}}, tmp_path / "fig5")
    # Figs. 6 and 3 compare lock-step episodes too (Fig. 6 crashed after the work, or compared unequal lengths)
    from oceandiv.experiments.fig3_candidates import candidate_stages_experiment
    from oceandiv.experiments.fig6_selection import selection_experiment

    diff = Trainer(compose_config([*TINY, *TINY_DIFFUSION, "env.terminate_on_collision=true"]), tmp_path / "d").checkpoint()
    with pytest.raises(ValueError, match=r"trained with env.terminate_on_collision=true; Fig. 6 needs episodes"):
        selection_experiment(diff, None, tmp_path / "fig6")
    with pytest.raises(ValueError, match=r"trained with env.terminate_on_collision=true; the Fig. 3 / 7 experiment needs"):
        candidate_stages_experiment(diff, tmp_path / "fig3")
    full = Trainer(compose_config([*TINY, *TINY_DIFFUSION]), tmp_path / "full").checkpoint()
    with pytest.raises(ValueError, match=r"steps=15 from the shared state at step [0-9]+ \(start_steps=0\) run past the "
                                         r"episode's 10 steps: at most [0-9]+ fit"):
        candidate_stages_experiment(full, tmp_path / "fig3", steps=15, record=False)
    from oceandiv.experiments.table2 import Table2Cell, evaluate_table2

    swap = {c: {"controller": compose_config([f"controller={c}"])["controller"]} for c in ("pid", "smc")}
    with pytest.raises(ValueError, match=r"Table II cell \(pid, es\): .* trained with env.terminate_on_collision=true; "
                                         r"Table II needs episodes that run to their full length"):
        evaluate_table2([Table2Cell("pid", "es", [ckpt], swap["pid"], "s_surface")], tmp_path / "t2")
    good = Trainer(compose_config([*TINY, "agent=td3"]), tmp_path / "good").checkpoint()

    def evaluated(*a, **k):
        raise AssertionError("a cell was evaluated before every cell's checkpoints were checked")
    monkeypatch.setattr("oceandiv.training.evaluation.load_trained_agent", evaluated)
    with pytest.raises(ValueError, match=r"Table II cell \(smc, es\): "):  # the second cell's second seed
        evaluate_table2([Table2Cell("pid", "es", [good], swap["pid"], "s_surface"),
                         Table2Cell("smc", "es", [good, ckpt], swap["smc"], "s_surface")], tmp_path / "t2")
    assert not (tmp_path / "t2").exists()  # refused before any file is written
    with pytest.raises(ValueError, match=r"Table II cell \(pid, es\): .* are both of training seed 0; give each cell one "
                                         r"checkpoint per training seed"):
        evaluate_table2([Table2Cell("pid", "es", [good, good], swap["pid"], "s_surface")], tmp_path / "t2")
    assert not (tmp_path / "t2").exists()
    # a cell's labels must say what its checkpoints evaluate: its rows would be filed under another cell
    for cell, message in [
        (Table2Cell("pid", "es", [good]), r"controller='pid', but .* evaluates controller 's_surface'"),
        (Table2Cell("pid", "ves", [good], swap["pid"], "s_surface"), r"sea_state='ves', but .* evaluates sea_state 'es'"),
        (Table2Cell("pid", "es", [good], swap["pid"]), r"trained_with='pid', but .* was trained with controller 's_surface'"),
    ]:
        with pytest.raises(ValueError, match=r"Table II cell \(" + cell.controller + ", " + cell.sea_state + r"\): " + message):
            evaluate_table2([cell], tmp_path / "t2")
    assert not (tmp_path / "t2").exists()


def test_experiments_run_where_the_agent_was_loaded_not_on_the_runs_config_device(tmp_path):
    """device=None loads the agent on the CPU; the experiments' envs used to take the run's config device
    instead (a run trained on CUDA: 'CUDA is not available' here, a device mismatch on a GPU machine)."""
    from oceandiv.experiments.fig3_candidates import candidate_stages_experiment
    from oceandiv.experiments.fig5_controllers import controller_experiment
    from oceandiv.experiments.fig6_selection import selection_experiment
    from oceandiv.training.evaluation import load_trained_agent
    from oceandiv.training.loop import Trainer
    from oceandiv.viz.recording import record_trained_episode

    def on_cuda(ckpt):  # the checkpoint of a run whose config asked for CUDA
        data = torch.load(ckpt, weights_only=False)
        data["config"]["device"] = "cuda"
        torch.save(data, ckpt)
        return ckpt

    diff = on_cuda(Trainer(compose_config([*TINY, *TINY_DIFFUSION]), tmp_path / "d").checkpoint())
    td3 = on_cuda(Trainer(compose_config([*TINY, "agent=td3"]), tmp_path / "t").checkpoint())
    assert (controller_experiment(td3, {"pid": {"name": "pid"}}, tmp_path / "fig5", seeds=1))["errors_csv"].is_file()
    assert selection_experiment(diff, td3, tmp_path / "fig6")["metrics_csv"].is_file()
    assert candidate_stages_experiment(diff, tmp_path / "fig3", steps=3, record=False)["paths_csv"].is_file()
    agent, cfg = load_trained_agent(diff)
    assert agent.device == torch.device("cpu") and cfg["device"] == "cuda"
    assert record_trained_episode(agent, cfg, tmp_path / "ep.rrd", seed=1).is_file()


def test_fig5_and_table2_evaluate_the_trained_autopilot_with_the_gains_it_trained_with(tmp_path, monkeypatch):
    """A `controller.*` training override is what the policy's own autopilot ran with; Fig. 5 and
    Table II used to evaluate it at the conf/controller defaults instead."""
    from oceandiv.experiments import pipeline
    from oceandiv.training.loop import Trainer

    gains = {"zeta1": [3.0, 1.5], "disturbance": "none"}
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce")
    preset = cfg["preset"]
    run = tmp_path / "run"
    Trainer(compose_config([*TINY, *TINY_DIFFUSION, "controller.zeta1=[3.0,1.5]", "controller.disturbance=none"]),
            run).checkpoint()
    run_dirs = {spec: run for st in ("fig5", "table2") for spec in pipeline.stage_runs(st, preset)}
    seen = {}

    def fig5(checkpoint, controllers, out_dir, **kw):
        seen["fig5"] = {n: dict(c) for n, c in controllers.items()}
    monkeypatch.setattr("oceandiv.experiments.fig5_controllers.controller_experiment", fig5)
    pipeline._run_stage("fig5", preset, tmp_path, run_dirs, "cpu")
    defaults = {c: compose_config([f"controller={c}"])["controller"] for c in ("pid", "smc")}
    assert {k: seen["fig5"]["s_surface"][k] for k in gains} == gains
    assert seen["fig5"]["pid"] == defaults["pid"] and seen["fig5"]["smc"] == defaults["smc"]

    evaluated = []

    def load(path, device=None, overrides=None):
        evaluated.append({**load_checkpoint(path, mmap=True)["config"], **(overrides or {})}["controller"])
        raise StopIteration
    monkeypatch.setattr("oceandiv.training.evaluation.load_trained_agent", load)
    for ctrl in ("s_surface", "pid"):
        t2 = {**preset, "table2": {**preset["table2"], "controllers": [ctrl], "sea_states": ["es"], "policy": "shared"}}
        with pytest.raises(StopIteration):
            pipeline._run_stage("table2", t2, tmp_path, run_dirs, "cpu")
    assert {k: evaluated[0][k] for k in gains} == gains
    assert dict(evaluated[1]) == defaults["pid"]
    # and the stage records the gains it evaluated (a stage is redone when they change)
    trained = load_checkpoint(run / "checkpoints" / "last.pt", mmap=True)["config"]
    records = {spec: {"config": trained} for spec in run_dirs}
    recorded = pipeline._stage_spec("fig5", preset, records, "cpu")["controller_configs"]
    assert {k: recorded["s_surface"][k] for k in gains} == gains and recorded["pid"] == defaults["pid"]


def test_stage_steps_reads_fractions_or_indices_and_refuses_a_mix():
    assert stage_steps([0.0, 0.5, 1.0], 50) == [0, 24, 49]  # round(0.5 x 49) = 24 (banker's rounding)
    assert stage_steps([49, 0, 10], 50) == [0, 10, 49]
    with pytest.raises(ValueError, match=r"mixes step indices \(ints\) and fractions"):
        stage_steps([0, 0.5, 1], 50)  # as Hydra reads stages=[0,0.5,1]: 1 would be step 1, not the last
    with pytest.raises(ValueError, match=r"step index 50 outside \[0, 49\]"):
        stage_steps([0, 50], 50)
    with pytest.raises(ValueError, match=r"fraction 1.5 outside"):
        stage_steps([1.5], 50)
    with pytest.raises(ValueError, match="repeated denoising steps"):
        stage_steps([0.0, 0.01], 50)


def test_results_md_names_the_commits_that_trained_each_run():
    from oceandiv.experiments.results_md import _training_code

    runs = {"a": {"code": ["111111111111"]}, "b": {"code": ["111111111111"]},
            "c": {"code": ["111111111111", "222222222222"]}, "old": {}}
    assert _training_code(runs) == ("- Code of the training runs: `111111111111` (a, b); "
                                    "`111111111111` then `222222222222` (c); not recorded (old)")
    assert _training_code({"a": {"code": ["111111111111"]}}) == "- Code of the training runs: `111111111111` (all 1)"
    assert _training_code({"a": {}, "b": {"code": []}}) == (
        "- Code of the training runs: not recorded (all 2 were trained before `run.json` recorded it)")
    assert _training_code({}) == "- Code of the training runs: no runs"


def test_results_md_claims_an_order_only_beyond_ties_and_the_spread():
    from oceandiv.experiments.results_md import _order_note

    def cells(**means_stds):
        return {k: {"mean": m, "std": sd, "n": 9} for k, (m, sd) in means_stds.items()}

    name = str.upper
    tie = _order_note("SSN", cells(pid=(64 / 9, 1.0), smc=(64 / 9, 1.0), s=(6.0, 1.0)), max, "s", name)
    assert tie == "SSN: ours tied, PID and SMC at 7.11; paper S (no order to compare)."
    close = _order_note("SDR", cells(pid=(0.221, 0.15), smc=(0.219, 0.15)), max, "s", name)
    assert close.startswith("SDR: highest ours PID (0.221), not separated from SMC (0.219) by the t-test: "
                            "not distinguishable")
    # Welch: SE of the difference sqrt(2 / 8) = 0.5 on 16 degrees of freedom, t_0.975 = 2.120: gaps above 1.06
    assert _order_note("EC", cells(s=(10.0, 1.0), pid=(11.1, 1.0)), min, "s", name) == "EC: lowest ours S (10.0); paper S (agrees)."
    assert _order_note("EC", cells(s=(10.0, 1.0), pid=(10.9, 1.0)), min, "s", name).endswith("not distinguishable; paper S.")
    assert _order_note("EC", cells(s=(12.0, 1.0), pid=(10.0, 1.0)), min, "s", name).endswith("paper S (differs).")
    one = {"a": {"mean": 1.0, "std": 0.0, "n": 1}, "b": {"mean": 1.01, "std": 0.0, "n": 1}}
    assert "not distinguishable" in _order_note("X", one, max, "a", name)  # one value a cell: no spread
    # two seeds a side: 2 SE (0.024) is exceeded by the gap (0.0268), Welch's t-test (t = 2.2 on 1.4 df) is not
    two = {"d": {"mean": 0.792, "std": 0.01092, "n": 2}, "t": {"mean": 0.8188, "std": 0.00493, "n": 2}}
    assert "not distinguishable" in _order_note("SDR", two, max, "d", name)
    assert _order_note("SDR", {k: {**v, "n": 20} for k, v in two.items()}, max, "d", name) == \
        "SDR: highest ours T (0.819); paper D (differs)."
    # the leader against every cell: the next best is separated (11.1 vs 10.0), a third with a wide spread
    # (9.5 +- 4) is not, so no order is claimed and the unseparated cell is named
    wide = cells(s=(11.1, 1.0), pid=(10.0, 1.0), smc=(9.5, 4.0))
    assert _order_note("SSN", wide, max, "s", name) == ("SSN: highest ours S (11.1), not separated from SMC (9.5) "
                                                       "by the t-test: not distinguishable; paper S.")
    assert _order_note("SSN", {**wide, "smc": {**wide["smc"], "std": 1.0, "mean": 8.0}}, max, "s", name) == \
        "SSN: highest ours S (11.1); paper S (agrees)."
    # a NaN mean (a NaN in the stage CSV) is left out and named, wherever it sits: it used to empty the
    # leaders (an IndexError that lost the whole section) or rank as "not separated from PID (nan)"
    for first in (True, False):
        nan = {"pid": {"mean": float("nan"), "std": 0.0, "n": 9}}
        got = _order_note("EC", {**nan, **cells(s=(10.0, 1.0), smc=(11.1, 1.0))} if first else
                          {**cells(s=(10.0, 1.0), smc=(11.1, 1.0)), **nan}, min, "s", name)
        assert got == "EC (PID: no finite mean, not ranked): lowest ours S (10.0); paper S (agrees).", got
    assert _order_note("EC", {"pid": {"mean": float("nan"), "std": 0.0, "n": 9}, **cells(s=(10.0, 1.0))}, min, "s",
                       name) == "EC: fewer than two cells with a finite mean, no order (PID: no finite mean, not ranked)."


def test_fig4_statements_count_the_separated_sea_states_by_direction(tmp_path):
    from oceandiv.experiments.results_md import _fig4_section

    rows = []
    for sea, (d, t) in {"ideal": (10.0, 5.0), "es": (6.0, 6.5), "ves": (2.0, 9.0)}.items():
        for agent, mean in (("diffusion_td3", d), ("td3", t)):
            rows.append({"sea_state": sea, "agent": agent, "metric": "ssn", "episodes": 48, "last_episodes": 16,
                         "mean": mean, "std": 1.0, "seeds": 3})
    write_csv(rows, tmp_path / "fig4_training" / "fig4_final.csv")
    _, notes = _fig4_section(tmp_path, lambda *a: "")
    # Welch on 3 seeds a side (std 1): the gap must exceed t_0.975(4 df) x 1 = 2.78, so ES's 0.5 is no order
    assert notes == ["Fig. 4, end-of-training SSN: diffusion-TD3 / TD3 = ideal 2.00, ES 0.92, VES 0.22 (mean above "
                     "TD3's in 1 of 3 sea states; separated by the t-test over the seeds: above in 1, below in 1); the "
                     "paper reports higher for Diffusion+RL."]
    # one seed: the counts are of means alone, and the note says there was no test
    write_csv([{**r, "std": 0.0, "seeds": 1} for r in rows], tmp_path / "fig4_training" / "fig4_final.csv")
    _, notes = _fig4_section(tmp_path, lambda *a: "")
    assert notes == ["Fig. 4, end-of-training SSN: diffusion-TD3 / TD3 = ideal 2.00, ES 0.92, VES 0.22 (mean above "
                     "TD3's in 1 of 3 sea states; one training seed: no spread to test the order against); the "
                     "paper reports higher for Diffusion+RL."]


def test_results_md_states_the_exploration_noise_where_training_stopped(tmp_path):
    from oceandiv.experiments.results_md import _exploration_at_end

    d = compose_config(["agent=diffusion_td3"])["agent"]
    t = compose_config(["agent=td3"])["agent"]
    for name, agent in (("d", d), ("t", t)):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "run.json").write_text(json.dumps({"config": {"agent": agent}}))
    runs = {"d": {"frames": 48_000}, "t": {"frames": 48_000}}  # of the schedules' 200,000 frames
    assert _exploration_at_end(runs, tmp_path) == (
        "- Exploration noise where training stopped: diffusion_td3 proposal noise scale 0.808 (1 -> 0.2 over "
        "200000 frames), td3 exploration sigma 0.24 (0.3 -> 0.05 over 200000 frames)")
    runs = {"d": {"frames": 300_000}, "t": {"frames": 300_000}}  # past the decay: the end values
    assert "noise scale 0.2 (" in _exploration_at_end(runs, tmp_path)
    assert "sigma 0.05 (" in _exploration_at_end(runs, tmp_path)


def test_results_md_refuses_a_directory_that_is_not_a_reproduction(tmp_path):
    from oceandiv.experiments.results_md import write_results_md

    md = tmp_path / "RESULTS.md"
    md.write_text("the committed report")
    with pytest.raises(FileNotFoundError, match=r"results_dir='.*mediun' is not a directory; .*recipes/reproduce.py"):
        write_results_md(tmp_path / "mediun", md)
    with pytest.raises(FileNotFoundError, match=r"has no manifest.json"):
        write_results_md(tmp_path, md)
    (tmp_path / "manifest.json").write_text('{"preset": ')
    with pytest.raises(ValueError, match=r"manifest.json could not be read \(JSONDecodeError.*nothing was written"):
        write_results_md(tmp_path, md)
    (tmp_path / "manifest.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"must hold a JSON object"):
        write_results_md(tmp_path, md)
    assert md.read_text() == "the committed report"


def test_a_failed_rerun_leaves_no_record_passing_its_outputs_as_up_to_date(quick, tmp_path, monkeypatch):
    """A stage rerun rewrites its CSVs in place: a failure half-way left them beside the old settings'
    stage.json, so going back to those settings skipped the stage as up to date on mixed outputs."""
    import oceandiv.experiments.pipeline as pipeline

    out = tmp_path / "quick"
    shutil.copytree(quick[0], out)
    cfg = compose_config(["preset=quick", f"out_dir={out}", "stages=[fig4]", "train=false"], config_name="reproduce")
    logs = []
    reproduce(cfg, log=logs.append)
    assert any("[fig4] up to date, skipped" in m for m in logs)  # the copy's stage.json stands
    record = out / "fig4_training" / "stage.json"
    assert record.is_file()

    def fail_half_way(stage, preset, out_dir, run_dirs, device):
        (out_dir / "fig4_training" / "fig4_final.csv").write_text("half-written\n")
        raise RuntimeError("killed half-way")

    monkeypatch.setattr(pipeline, "_run_stage", fail_half_way)
    wider = compose_config(["preset=quick", f"out_dir={out}", "stages=[fig4]", "train=false", "+preset.fig4.settle_tol=0.2"],
                           config_name="reproduce")
    with pytest.raises(RuntimeError, match="killed half-way"):
        reproduce(wider, log=logs.append)
    assert not record.exists()
    monkeypatch.undo()
    logs.clear()
    reproduce(cfg, log=logs.append)  # the first settings again: recomputed, not skipped
    assert any("[fig4] running" in m for m in logs) and record.is_file()
    assert read_csv(out / "fig4_training" / "fig4_final.csv")


def test_force_on_some_stages_keeps_the_records_of_the_others(quick, tmp_path):
    """force=true emptied the whole manifest: the stages it did not redo kept their folders and CSVs
    but lost their commits, outputs and wall times, and the report said "not recorded"."""
    out = tmp_path / "quick"
    shutil.copytree(quick[0], out)
    before = json.loads((out / "manifest.json").read_text())
    cfg = compose_config(["preset=quick", f"out_dir={out}", "stages=[fig4]", "train=false", "force=true"],
                         config_name="reproduce")
    logs = []
    man = reproduce(cfg, log=logs.append)
    assert any("[fig4] running" in m for m in logs)
    assert man["stages"]["fig5"] == before["stages"]["fig5"] and man["stages"]["table2"] == before["stages"]["table2"]
    assert man["stages"]["fig4"]["finished_at"] >= before["stages"]["fig4"]["finished_at"]
    assert set(man["runs"]) == set(before["runs"])  # fig4's runs noted again, the others kept
    assert [i["stages"] for i in man["invocations"]][-1] == ["fig4"] and len(man["invocations"]) > 1
    # a forced call that fails before reaching its stage (here in training) leaves that stage to be
    # recomputed, not skipped as up to date without a record
    import oceandiv.experiments.pipeline as pipeline

    def training_fails(*a, **k):
        raise RuntimeError("training failed")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "ensure_trained", training_fails)
        with pytest.raises(RuntimeError, match="training failed"):
            reproduce({**cfg, "train": True}, log=logs.append)
    assert not (out / "fig4_training" / "stage.json").exists() and (out / "fig5_controllers" / "stage.json").is_file()
    logs.clear()
    man = reproduce(cfg, log=logs.append)
    assert any("[fig4] running" in m for m in logs) and "code" in man["stages"]["fig4"]
    # over every stage it records, force starts afresh
    only_fig4 = {**man, "stages": {"fig4": man["stages"]["fig4"]}}
    (out / "manifest.json").write_text(json.dumps(only_fig4))
    assert len(reproduce(cfg, log=logs.append)["invocations"]) == 1


def test_a_results_directory_without_its_figures_does_not_show_older_copies(tmp_path):
    """Only a report regenerated from its copied inputs (<docs_dir>/data) links the copies in docs_dir;
    a results directory whose PNGs are gone says so, not show the previous report's figures."""
    from oceandiv.experiments.results_md import results_markdown

    res = tmp_path / "results"
    shutil.copytree(ROOT / "docs/figures/paper_es/data", res)
    md = results_markdown(res, tmp_path / "R.md", docs_dir=ROOT / "docs/figures/paper_es")
    assert md.count("*Figure `") == 5 and "![" not in md


def test_a_second_invocation_reuses_the_trained_runs(quick):
    out, _ = quick
    ckpt = out / "runs" / "td3_es_s_surface_s0" / "checkpoints" / "last.pt"
    before = ckpt.stat().st_mtime_ns
    stdout = run_recipe("figures.py", "figure=fig4", "preset=quick", f"out_dir={out}", cwd=out.parent)
    assert stdout.count(": done (2 episodes), skipped") == 6  # fig4 needs the 6 s_surface runs
    assert "[fig4] up to date, skipped" in stdout
    assert ckpt.stat().st_mtime_ns == before


# ----------------------------------------------------------------------------- pieces
@pytest.fixture(scope="module")
def tiny_agent():
    cfg = compose_config([*TINY, *TINY_DIFFUSION, "env.n_envs=1"])
    base = make_env(cfg, n_envs=3, seed=5)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    agent = make_agent(cfg["agent"], env, keys_for(base), seed=0)
    return cfg, env, agent


def test_stage_policy_executes_the_chosen_candidate_of_the_chosen_stage(tiny_agent):
    cfg, env, agent = tiny_agent
    actor = agent.diffusion_actor
    td = env.reset()
    steps = [0, 2, 4]
    actor.manual_seed(3)
    _, stages = actor.propose(td["agents", "state"], return_stages=steps)  # x: [E, A, K, S, H, act]
    stage_i, cand_i = torch.tensor([0, 2, 1]), torch.tensor([4, 0, 3])
    pol = StageCandidatePolicy(actor, steps, stage_i, cand_i, selector=agent.policy.selector)
    actor.manual_seed(3)
    out = pol(td.clone())
    for e in range(3):
        want = stages["x"][e, :, cand_i[e], stage_i[e], 0].clamp(-1, 1)
        torch.testing.assert_close(out["agents", "action"][e], want)
    # the last stage's sample is the actor's own candidate
    actor.manual_seed(3)
    cands = actor.propose(td["agents", "state"])
    torch.testing.assert_close(stages["x"][:, :, :, -1], cands)
    # and the written Q is the critic's value of that action
    q = agent.policy.selector.candidate_values(out, out["agents", "action"].unsqueeze(-2)).squeeze(-1)
    torch.testing.assert_close(out["agents", "executed_q"], q)
    with pytest.raises(ValueError, match="candidate_index"):
        StageCandidatePolicy(actor, steps, stage_i, torch.tensor([0, 5, 1]))
    with pytest.raises(ValueError, match="sorted"):
        StageCandidatePolicy(actor, [2, 0], stage_i, cand_i)


def test_rank_zero_is_the_critics_choice_and_ranks_follow_q(tiny_agent):
    cfg, env, agent = tiny_agent
    actor, selector = agent.diffusion_actor, agent.policy.selector
    td = env.reset()
    actor.manual_seed(11)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        ref = agent.eval_policy(td.clone())
    for rank in range(actor.n_candidates):
        actor.manual_seed(11)
        out = RankedCandidatePolicy(actor, selector, torch.full((3,), rank))(td.clone())
        q = ref["agents", "candidate_q"]  # [E, A, K]: same candidates (same seed), same values
        torch.testing.assert_close(out["agents", "candidate_q"], q)
        want_q = q.sort(-1, descending=True).values[..., rank]
        torch.testing.assert_close(out["agents", "executed_q"], want_q)
        if rank == 0:
            torch.testing.assert_close(out["agents", "action"], ref["agents", "action"])
            assert torch.equal(out["agents", "candidate_index"], ref["agents", "candidate_index"])


def test_rank_zero_is_the_selectors_choice_on_ties_and_under_joint(tiny_agent, monkeypatch):
    """Rank 0 (Fig. 6's OA) must be what the agent executes: argsort put a later tied candidate first,
    and ranked each AUV alone where a joint selector picks one index for the fleet by the mean Q."""
    cfg, env, agent = tiny_agent
    actor, selector = agent.diffusion_actor, agent.policy.selector
    td = env.reset()
    actor.manual_seed(3)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        E, A, K = agent.eval_policy(td.clone())["agents", "candidate_q"].shape

    def with_values(q):
        monkeypatch.setattr(selector, "candidate_values", lambda tensordict, cand: q.clone())

    def ranked(rank):
        actor.manual_seed(3)
        return RankedCandidatePolicy(actor, selector, torch.full((E,), rank))(td.clone())["agents", "candidate_index"]

    def chosen():
        actor.manual_seed(3)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return agent.eval_policy(td.clone())["agents", "candidate_index"]

    tied = torch.zeros(E, A, K)
    tied[..., 1] = tied[..., K - 1] = 1.0
    with_values(tied)
    assert (chosen() == 1).all() and torch.equal(ranked(0), chosen()) and (ranked(1) == K - 1).all()
    assert A >= 2
    q = torch.zeros(E, A, K)
    q[:, 0, 1], q[:, 1, 1], q[:, 1, 2] = 3.0, 1.5, 2.0  # AUV 1 alone prefers 2; the fleet's mean, 1
    with_values(q)
    monkeypatch.setattr(selector, "joint", True)
    assert (chosen() == 1).all() and torch.equal(ranked(0), chosen())
    assert (ranked(1) == 2).all()  # the fleet's runner-up (mean 1.0), for every AUV


def test_copies_of_one_start_propose_the_same_candidates(tiny_agent):
    """Figs. 3 and 6 execute each candidate in an env of its own, all copies of one start: the
    copies must rank / stage the very K candidates of one proposal, not each a fresh draw (a
    figure's CA_r was the r-th best of another set than the one OA chose from)."""
    cfg, env, agent = tiny_agent
    actor, selector = agent.diffusion_actor, agent.policy.selector
    k = actor.n_candidates
    one = env.reset()[:1]
    same = one.expand(k).clone()  # k copies of one state
    actor.manual_seed(5)
    ranked = RankedCandidatePolicy(actor, selector, torch.arange(k), copies=k)(same.clone())
    q = ranked["agents", "candidate_q"]  # [k, A, K]
    assert all(torch.equal(q[0], q[e]) for e in range(k))  # one candidate set, valued once
    executed = ranked["agents", "executed_q"]
    assert (executed[:-1] >= executed[1:]).all()  # OA, CA1, ...: the ranks of that one set
    actor.manual_seed(5)
    last = actor.n_steps - 1
    staged = StageCandidatePolicy(actor, [0, last], torch.tensor([1] * k), torch.arange(k), copies=k)(same.clone())
    actor.manual_seed(5)
    chunks = actor.propose(one["agents", "state"])  # the one proposal of that state, same draws
    torch.testing.assert_close(staged["agents", "action"], chunks[0, :, :, 0].clamp(-1, 1).movedim(1, 0))
    with pytest.raises(ValueError, match="copies must divide the batch of 5 envs, got 2"):
        RankedCandidatePolicy(actor, selector, torch.arange(k), copies=2)(same.clone())


def test_shared_start_copies_one_state_exactly(tiny_agent):
    cfg, _, _ = tiny_agent
    st = shared_start(cfg, n_starts=2, copies=3, seed=21)
    base = unwrap(st.env)
    assert tuple(base.batch_size) == (6,)
    a = torch.full((6, 2, 3), 0.3)
    for _ in range(3):
        td = st.env.step(st.td.set(("agents", "action"), a))
        st.td = td["next"]
    obs = st.td["agents", "observation"]
    # copies of one start stay identical under identical actions; the two starts differ
    torch.testing.assert_close(obs[0], obs[2], rtol=0, atol=0)
    torch.testing.assert_close(obs[3], obs[5], rtol=0, atol=0)
    assert not torch.allclose(obs[0], obs[3])
    # and they equal a fresh env of that start (env 1 of seed 21) stepped with the same actions
    ref = make_transformed_env(make_env(cfg, n_envs=1, seed=21, first_env=1), int(cfg["agent"]["history_length"]))
    rtd = ref.reset()
    for _ in range(3):
        rtd = ref.step(rtd.set(("agents", "action"), a[:1]))["next"]
    torch.testing.assert_close(obs[3:4], rtd["agents", "observation"])


def test_code_version_tells_apart_uncommitted_code_but_not_docs(tmp_path):
    from oceandiv.experiments.runs import code_version

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    for name, text in (("oceandiv/a.py", "x = 1\n"), ("conf/c.yaml", "k: 1\n"), ("docs/R.md", "report\n")):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    head = code_version(tmp_path)
    assert re.fullmatch(r"[0-9a-f]{12}", head)
    (tmp_path / "docs/R.md").write_text("the report the results stage rewrote\n")  # not code
    (tmp_path / "notes.txt").write_text("untracked, outside the code paths\n")
    assert code_version(tmp_path) == head
    (tmp_path / "oceandiv/a.py").write_text("x = 2\n")
    one = code_version(tmp_path)
    (tmp_path / "oceandiv/a.py").write_text("x = 3\n")
    two = code_version(tmp_path)
    # two different edits of one commit are different code: a stage computed on one is stale on the other
    assert one.startswith(head + " + uncommitted changes ") and two.startswith(head) and one != two
    (tmp_path / "oceandiv/a.py").write_text("x = 1\n")
    assert code_version(tmp_path) == head
    (tmp_path / "conf/new.yaml").write_text("k: 2\n")  # an untracked config is code too
    assert code_version(tmp_path) not in (head, one, two)
    plain = tmp_path.parent / f"{tmp_path.name}_plain"
    plain.mkdir()
    assert code_version(plain) is None  # outside a checkout


def test_ensure_trained_skips_resumes_and_refuses_another_config(tmp_path, monkeypatch):
    import oceandiv.experiments.runs as runs_module

    cfg = compose_config([*TINY, "agent=td3", "seed=3"])
    logs = []
    monkeypatch.setattr(runs_module, "code_version", lambda: "aaaaaaaaaaaa")
    first = ensure_trained(cfg, tmp_path / "run", log=logs.append, command="python one.py")
    assert first["status"] == "trained" and first["episodes"] == 2
    assert first["code"] == ["aaaaaaaaaaaa"] and first["commands"] == ["python one.py"]
    monkeypatch.setattr(runs_module, "code_version", lambda: "bbbbbbbbbbbb")  # a later session's code
    again = ensure_trained(cfg, tmp_path / "run", log=logs.append, command="python two.py")
    assert again["commands"] == ["python one.py"]  # a skipped run keeps the command that trained it
    assert again["status"] == "skipped" and "skipped" in logs[-1]
    longer = compose_config([*TINY, "agent=td3", "seed=3", "train.episodes=4"])
    # what train=false accepts and plan_only lists as complete: the same criteria
    rec = read_run(tmp_path / "run")
    assert unusable_because(rec, cfg, tmp_path / "run") is None
    assert unusable_because(rec, longer, tmp_path / "run") == Unusable("short", "2 of 4 episodes")
    other = unusable_because(rec, compose_config([*TINY, "agent=td3", "seed=4"]), tmp_path / "run")
    assert other.kind == "other_config" and str(other).startswith("a run of another config (differs at ['seed'")
    assert unusable_because(None, cfg, tmp_path / "nowhere") == Unusable("missing", "missing")
    (tmp_path / "run" / "training_curves.csv").rename(tmp_path / "curves.csv")
    assert unusable_because(rec, cfg, tmp_path / "run").kind == "no_curves"
    (tmp_path / "curves.csv").rename(tmp_path / "run" / "training_curves.csv")
    checkpoint_path(tmp_path / "run").rename(tmp_path / "last.pt")
    assert unusable_because(rec, cfg, tmp_path / "run").kind == "no_checkpoint"
    assert unusable_because(rec, cfg, tmp_path / "run", need_checkpoint=False) is None
    (tmp_path / "last.pt").rename(checkpoint_path(tmp_path / "run"))  # back, for the resume below
    assert unusable_because({**rec, "complete": False}, cfg, tmp_path / "run").kind == "unfinished"
    with pytest.raises(ValueError, match=r"Unusable.kind must be one of \['missing', "):
        Unusable("gone", "gone")
    more = ensure_trained(longer, tmp_path / "run", log=logs.append, command="python two.py")
    assert more["status"] == "resumed" and more["episodes"] == 4
    assert more["code"] == read_run(tmp_path / "run")["code"] == ["aaaaaaaaaaaa", "bbbbbbbbbbbb"]
    assert read_run(tmp_path / "run")["commands"] == ["python one.py", "python two.py"]
    # an unfinished run that never checkpointed restarts from scratch: none of the old commits or time
    (tmp_path / "stub").mkdir()
    (tmp_path / "stub" / "run.json").write_text(json.dumps({**read_run(tmp_path / "run"), "config": cfg,
                                                            "complete": False, "wall_s": 1e6}))
    fresh = ensure_trained(cfg, tmp_path / "stub", log=logs.append)
    assert fresh["status"] == "trained" and fresh["code"] == ["bbbbbbbbbbbb"] and fresh["wall_s"] < 1e6
    assert fresh["commands"] == [None]
    rows = read_csv(tmp_path / "run" / "training_curves.csv")
    assert [r["episode"] for r in rows] == [0, 1, 2, 3]
    # the resumed run equals one trained for 4 episodes at once (exact resume)
    straight = ensure_trained(longer, tmp_path / "straight", log=logs.append)
    assert straight["status"] == "trained"
    assert rows == read_csv(tmp_path / "straight" / "training_curves.csv")
    other = compose_config([*TINY, "agent=td3", "seed=3", "sea_state=ves"])
    with pytest.raises(ValueError, match="sea_state"):
        ensure_trained(other, tmp_path / "run", log=logs.append)
    # a finished run whose checkpoint is gone is not silently retrained from scratch to extend it
    (tmp_path / "straight" / "checkpoints" / "last.pt").unlink()
    with pytest.raises(ValueError, match=r"straight holds a finished run of 4 episodes without its checkpoint "
                                         r".*last.pt, so it cannot be continued to 6 episodes"):
        ensure_trained(compose_config([*TINY, "agent=td3", "seed=3", "train.episodes=6"]), tmp_path / "straight",
                       log=logs.append)
    assert read_run(tmp_path / "straight")["episodes"] == 4


def test_a_run_resumed_after_an_interruption_keeps_the_time_of_its_first_part(tmp_path):
    """run.json gets its wall time only when a part completes; a run stopped after a checkpoint
    resumes from the checkpoint's own count (Progress.wall_s), or, for a checkpoint from before
    that count, from the first part's logged fps at the checkpoint's frame (recorded as an estimate)."""
    from oceandiv.training.checkpoint import load_checkpoint, save_checkpoint

    cfg = compose_config([*TINY, "agent=td3", "seed=3"])
    longer = compose_config([*TINY, "agent=td3", "seed=3", "train.episodes=4"])
    run, ck = tmp_path / "run", tmp_path / "run" / "checkpoints" / "last.pt"
    first = ensure_trained(cfg, run)
    part1, frames = load_checkpoint(ck)["progress"]["wall_s"], load_checkpoint(ck)["progress"]["frames"]
    assert 0 < part1 <= first["wall_s"]
    interrupted = {**read_run(run), "complete": False, "episodes": 0, "wall_s": 0.0}  # as a killed run leaves it
    (run / "run.json").write_text(json.dumps(interrupted))
    snapshot = load_checkpoint(ck)
    more = ensure_trained(longer, run)
    assert more["status"] == "resumed" and "wall_s_estimated_to_frame" not in more
    total = load_checkpoint(ck)["progress"]["wall_s"]  # the first part's time plus this part's loop
    assert total > part1 and more["wall_s"] >= total  # (run.json adds the collector's start and stop)

    # the same interruption with a checkpoint written before Progress.wall_s existed
    old = tmp_path / "old"
    shutil.copytree(run, old, ignore=shutil.ignore_patterns("last.pt"))
    snapshot["progress"].pop("wall_s")
    save_checkpoint(old / "checkpoints" / "last.pt", snapshot)
    (old / "run.json").write_text(json.dumps(interrupted))
    fps = [ln.split(",") for ln in (old / "train" / "scalars" / "train" / "fps.csv").read_text().splitlines()]
    logged = next(float(f) for step, f in fps if int(step) == frames)
    estimated = ensure_trained(longer, old)
    assert estimated["wall_s_estimated_to_frame"] == frames
    total = load_checkpoint(old / "checkpoints" / "last.pt")["progress"]["wall_s"]
    assert total > frames / logged and estimated["wall_s"] >= total


def test_recording_during_training_writes_rrds_and_leaves_training_unchanged(tmp_path):
    from rerun.chunk import RrdReader

    from oceandiv.training.loop import Trainer
    from oceandiv.viz.recording import RecordSettings, TrainingRecorder

    from oceandiv.viz.rrd_figure import episode_arrays

    # one env and 5-step batches: recordings fall between batches of the learned policy, whose
    # proposals and exploration must draw what they would have drawn without them
    rows, weights = {}, {}
    for every in (0, 1):
        cfg = compose_config([*TINY, *TINY_DIFFUSION, "seed=4", f"record.every={every}", "record.steps=3",
                              "env.n_envs=1", "train.episodes=4", "train.steps_per_batch=5"])
        trainer = Trainer(cfg, tmp_path / f"every{every}")
        hook = TrainingRecorder.from_config(trainer)
        assert (hook is None) == (every == 0)
        rows[every] = trainer.run(on_episode=hook).episode_rows
        weights[every] = {k: v.clone() for k, v in trainer.agent.td3_loss.state_dict().items()}
    assert rows[0] == rows[1]
    assert weights[0].keys() == weights[1].keys() and all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    rec = sorted((tmp_path / "every1" / "recordings").glob("*.rrd"))
    assert [p.name for p in rec] == [f"episode_0000{n}.rrd" for n in (1, 2, 3, 4)]
    # every recording is of the same task (record.seed's first episode), so they show the policy's progress
    eps = [episode_arrays(p) for p in rec]
    assert all(np.array_equal(e["sensors"], eps[0]["sensors"]) and np.array_equal(e["seabed_vertices"],
                                                                                  eps[0]["seabed_vertices"]) for e in eps)
    # the same weights record the same episode whatever the proposal generator's state (training moves it)
    first = episode_arrays(hook.record(98))["paths"][0]
    actor = trainer.agent.diffusion_actor
    torch.rand(100, generator=actor.generator(torch.device("cpu")))
    assert np.array_equal(episode_arrays(hook.record(99))["paths"][0], first)
    with pytest.raises(ValueError, match=r"^record.every=5 exceeds train.episodes=4: the run would record nothing"):
        TrainingRecorder(trainer, RecordSettings(every=5))
    entities = {c.entity_path for c in RrdReader(rec[0]).stream()}
    assert "/world/auv/0" in entities and "/plots/reward" in entities
    assert not (tmp_path / "every0" / "recordings").exists()
    with pytest.raises(ValueError, match="record.every"):
        TrainingRecorder.from_config(type("T", (), {"cfg": {"record": {"every": -1}}})())
    from oceandiv.viz.recording import RecordSettings

    with pytest.raises(ValueError, match=r"^record.every must be an integer >= 0, got True$"):  # True is 1
        RecordSettings(every=True)
    with pytest.raises(ValueError, match=r"^record.steps must be an integer >= 1, got 2.5$"):
        RecordSettings(steps=2.5)
    assert (RecordSettings(every=1e2).every, RecordSettings(seed=7.0).seed) == (100, 7)


def test_a_resumed_run_skips_the_recordings_an_uninterrupted_one_skips(tmp_path):
    """One env, 10-step episodes, no update before frame 25: episode 2's recording falls due with the
    policy of episode 1's, and is skipped; a run resumed after episode 1 recorded it (the update count
    of the last recording was not in the checkpoint)."""
    from oceandiv.training.loop import Trainer
    from oceandiv.viz.recording import TrainingRecorder

    class Stop(Exception):
        pass

    def run(out, resume=False, stop_at=None):
        cfg = compose_config([*TINY, *TINY_DIFFUSION, "record.every=1", "record.steps=2", "env.n_envs=1",
                              "train.episodes=4", "train.warmup_frames=25", "train.steps_per_batch=5",
                              "agent.batch_size=8", "train.checkpoint_every=1"])
        trainer = Trainer(cfg, out)
        if resume:
            trainer.load(out / "checkpoints" / "last.pt")
        hook = TrainingRecorder.from_config(trainer)

        def on_episode(row):
            hook(row)
            if row["episode"] + 1 == stop_at:  # the run stops here, its checkpoint after episode 1
                raise Stop

        try:
            trainer.run(on_episode=on_episode)
        except Stop:
            pass
        return sorted(p.name for p in (out / "recordings").glob("*.rrd"))

    full = run(tmp_path / "full")
    assert full == ["episode_00001.rrd", "episode_00003.rrd", "episode_00004.rrd"]
    assert run(tmp_path / "resumed", stop_at=2) == full[:1]
    assert run(tmp_path / "resumed", resume=True) == full


def test_a_failed_recording_during_training_warns_and_training_goes_on(tmp_path, monkeypatch):
    import oceandiv.viz.recording as recording
    from oceandiv.training.loop import Trainer

    def broken(*args, **kwargs):
        raise OSError("No space left on device")

    monkeypatch.setattr(recording, "record_episode", broken)
    cfg = compose_config([*TINY, *TINY_DIFFUSION, "record.every=2", "record.steps=2", "train.episodes=4"])
    trainer = Trainer(cfg, tmp_path)
    with pytest.warns(UserWarning, match=r"recording of episode 2 failed and training goes on \(OSError: No space"):
        progress = trainer.run(on_episode=recording.TrainingRecorder.from_config(trainer))
    assert progress.episodes == 4 and (tmp_path / "checkpoints" / "last.pt").exists()
    assert "recorded_at_updates" not in progress.hooks  # a failed one is not "the last recording"


def test_record_recipe_draws_the_candidates_of_every_stage(quick, tmp_path):
    from rerun.chunk import RrdReader

    out, _ = quick
    ckpt = out / "runs" / "diffusion_td3_es_s_surface_s0" / "checkpoints" / "last.pt"
    rrd = tmp_path / "ep.rrd"
    run_recipe("record.py", f"checkpoint={ckpt}", f"out={rrd}", "candidates_at=2", "candidate_steps=3", "steps=6",
               cwd=tmp_path)
    from oceandiv.viz.rrd_figure import read_recording

    entities = {c.entity_path for c in RrdReader(rrd).stream()}
    assert {f"/world/candidates/stage_{s}/k{k}" for s in (1, 2, 3) for k in range(5)} <= entities
    assert "/world/paths/auv1" in entities
    _, rows = read_recording(rrd)
    start = {a: next(r["Transform3D:translation"][0] for r in rows[f"/world/auv/{a}"] if r["step"] == 2)
             for a in range(2)}
    for s in (1, 2, 3):
        for k in range(5):
            (row,) = rows[f"/world/candidates/stage_{s}/k{k}"]
            assert row["step"] == 2  # logged at the state they were executed from
            strips = row["LineStrips3D:strips"]
            assert len(strips) == 2 and all(len(st) == 4 for st in strips)  # the start and 3 candidate steps
            for a in range(2):  # every AUV's strip starts where that AUV was at step 2
                np.testing.assert_allclose(np.array(strips[a][0]), np.array(start[a]), atol=1e-3)
            assert "Q(first decision)=" in row["LineStrips3D:labels"][0]


def test_candidates_are_refused_where_the_recording_would_never_reach_them(quick, tmp_path):
    """The state after a full episode's last step is terminal, and a step past the recorded ones is
    never reached: refused before anything is recorded (they used to write a recording without
    candidates); stages that do not fit the checkpoint's denoising steps, by the recipe before the episode."""
    from oceandiv.training.evaluation import load_trained_agent
    from oceandiv.viz.recording import record_agent_episode

    out, _ = quick
    ckpt = out / "runs" / "diffusion_td3_es_s_surface_s0" / "checkpoints" / "last.pt"
    agent, cfg = load_trained_agent(ckpt)
    base = make_env(cfg, n_envs=1, seed=3)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    n = base.cfg.max_steps
    rrd = tmp_path / "a.rrd"
    with pytest.raises(ValueError, match=rf"^candidates_at must be an integer step in \[0, {n - 1}\] \(the recorded "
                                         rf"episode's {n} steps, the last one ending it\), got {n}$"):
        record_agent_episode(env, agent.eval_policy, rrd, agent=agent, cfg=cfg, candidates_at=n)
    with pytest.raises(ValueError, match=r"^candidates_at must be an integer step in \[0, 4\] \(the recorded "
                                         r"episode's 4 steps\), got 5$"):
        record_agent_episode(env, agent.eval_policy, rrd, agent=agent, cfg=cfg, candidates_at=5, steps=4)
    assert not rrd.exists()
    bad = subprocess.run([sys.executable, str(ROOT / "recipes" / "record.py"), f"checkpoint={ckpt}", f"out={rrd}",
                          "candidates_at=2", "stages=[0,0.5,1]"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert bad.returncode != 0 and "mixes step indices (ints) and fractions (floats)" in bad.stderr, bad.stderr[-2000:]
    assert not rrd.exists()


def test_recordings_of_a_trained_agent_are_repeatable_and_candidates_leave_the_episode_alone(quick, tmp_path):
    """The proposals are sampled even in deterministic mode: a recording seeds them (it used to depend
    on what had used the actor before), and executing the candidates at a step does not change the
    episode recorded after it (they drew from the actor's generator)."""
    from oceandiv.training.evaluation import load_trained_agent
    from oceandiv.viz.recording import record_agent_episode, record_trained_episode
    from oceandiv.viz.rrd_figure import episode_arrays

    out, _ = quick
    agent, cfg = load_trained_agent(out / "runs" / "diffusion_td3_es_s_surface_s0" / "checkpoints" / "last.pt")
    actor = agent.diffusion_actor
    first = episode_arrays(record_trained_episode(agent, cfg, tmp_path / "a.rrd", seed=3))["paths"]
    torch.rand(100, generator=actor.generator(torch.device("cpu")))  # as an evaluation would have
    again = episode_arrays(record_trained_episode(agent, cfg, tmp_path / "b.rrd", seed=3))["paths"]
    assert all(np.array_equal(x, y) for x, y in zip(first, again))

    def episode(**kw):
        base = make_env(cfg, n_envs=1, seed=3)
        env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
        actor.manual_seed(11)
        path = record_agent_episode(env, agent.eval_policy, tmp_path / f"c{len(kw)}.rrd", steps=8, agent=agent,
                                    cfg=cfg, **kw)
        return episode_arrays(path)["paths"]

    # record.py seeds the proposals from its env seed too: its recording is the same episode
    run_recipe("record.py", f"checkpoint={out / 'runs' / 'diffusion_td3_es_s_surface_s0' / 'checkpoints' / 'last.pt'}",
               "seed=3", f"out={tmp_path / 'r.rrd'}", "png=false", cwd=tmp_path)
    assert all(np.array_equal(x, y) for x, y in zip(first, episode_arrays(tmp_path / "r.rrd")["paths"]))

    plain, with_candidates = episode(), episode(candidates_at=2, candidate_steps=3)
    assert all(np.array_equal(x, y) for x, y in zip(plain, with_candidates))
    base = make_env(cfg, n_envs=1, seed=3)
    n = base.cfg.max_steps
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys_for(base))
    with pytest.raises(ValueError, match=rf"^candidates_at={n - 2} \+ candidate_steps=30 runs past the episode's {n} "
                                         r"steps: at most 2 candidate steps fit from there"):
        record_agent_episode(env, agent.eval_policy, tmp_path / "d.rrd", agent=agent, cfg=cfg, candidates_at=n - 2)
    assert not (tmp_path / "d.rrd").exists()


def test_reproduce_refuses_a_flag_it_would_misread_and_takes_one_stage_by_name(tmp_path):
    """force=no was bool("no") = True: it retrained every finished run and emptied the stage folders."""
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}", "plan_only=true"], config_name="reproduce")
    for key in ("force", "train", "plan_only"):
        with pytest.raises(ValueError, match=rf"^{key} must be true or false, got 'no'$"):
            reproduce({**cfg, key: "no"}, log=lambda m: None)
    assert not list(tmp_path.iterdir())  # refused before anything was written
    with pytest.raises(ValueError, match=r"^train_jobs must be an integer >= 1"):  # also when only planning
        reproduce({**cfg, "train_jobs": 0}, log=lambda m: None)
    assert reproduce({**cfg, "train_jobs": 2.0}, log=lambda m: None)["plan"]  # a whole float counts
    one = reproduce({**cfg, "stages": "fig6"}, log=lambda m: None)["plan"]
    assert [r["run"] for r in one] == ["diffusion_td3_es_s_surface_s0", "td3_es_s_surface_s0"]


def test_plan_lists_each_needed_run_once_and_presets_are_checked(tmp_path):
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}", "plan_only=true"], config_name="reproduce")
    logs = []
    plan = reproduce(cfg, log=logs.append)["plan"]
    names = [r["run"] for r in plan]
    assert len(names) == len(set(names)) == 10 and all(r["state"] == "missing" for r in plan)
    assert {r["frames"] for r in plan} == {40}
    only = reproduce({**cfg, "stages": ["fig6"]}, log=logs.append)["plan"]
    assert [r["run"] for r in only] == ["diffusion_td3_es_s_surface_s0", "td3_es_s_surface_s0"]
    medium = compose_config(["preset=medium", "plan_only=true", f"out_dir={tmp_path}"], config_name="reproduce")
    assert len(reproduce(medium, log=logs.append)["plan"]) == 12  # table2.policy=shared reuses the Fig. 4 runs
    with pytest.raises(ValueError, match="preset.table2.policy"):
        reproduce({**cfg, "preset": {**cfg["preset"], "table2": {**cfg["preset"]["table2"], "policy": "bogus"}}})
    with pytest.raises(ValueError, match="unknown stage"):
        reproduce({**cfg, "stages": ["fig9"]})
    with pytest.raises(ValueError, match="unknown preset key"):
        reproduce({**cfg, "preset": {**cfg["preset"], "sea_state": "es"}})
    # refused before training, where stage fig5 / fig6 would refuse it after all of it
    with pytest.raises(ValueError, match=r"give run .* env.terminate_on_collision=true, which stage fig3 refuses"):
        reproduce({**cfg, "preset": {**cfg["preset"], "train_overrides": ["env.terminate_on_collision=true"]}})
    with pytest.raises(ValueError, match=r"give run diffusion_td3_es_s_surface_s0 agent.diffusion.include_actor=true, "
                                         r"which Fig. 6 refuses"):
        reproduce({**cfg, "stages": ["fig6"], "preset": {**cfg["preset"], "agent_overrides": {
            "diffusion_td3": ["agent.diffusion.include_actor=true"]}}})
    with pytest.raises(ValueError, match=r"preset.seeds must be a non-empty list of distinct integers, got \[True\]"):
        reproduce({**cfg, "preset": {**cfg["preset"], "seeds": [True]}})  # not seed 1


@pytest.mark.parametrize("stage, key, value, message", [
    ("fig5", "controllers", ["s_surface", "lqr"], r"preset.fig5.controllers must be a non-empty list of \['pid', "),
    ("table2", "seeds", 0, r"preset.table2.seeds must be an integer >= 1, got 0"),
    ("fig4", "final_frac", 1.5, r"preset.fig4.final_frac must be a fraction in \(0, 1\], got 1.5"),
    ("fig4", "settle_tol", 0, r"preset.fig4.settle_tol must be a number > 0 \(the settling band"),
    # quick: 2 episodes a run; 2 + ceil(0.1 x 2) > 2 failed only in the fig4 stage, after the training
    ("fig4", "window", 2, r"preset.fig4.window=2 and preset.fig4.final_frac=0.1 \(the last 1 episodes\) do not fit "
                          r"the shortest run's 2 episodes"),
    ("fig6", "sea_state", "calm", r"preset.fig6.sea_state must be one of \['es', 'ideal', 'ves'\], got 'calm'"),
    ("fig3", "stages", [0, 0.5, 1], r"preset.fig3.stages \[0, 0.5, 1\] mixes step indices"),
    ("fig3", "stages", [0, 5], r"preset.fig3.stages: step index 5 outside \[0, 4\] for n_steps=5"),  # quick: 5 steps
    ("fig5", "n_startz", 3, r"unknown preset.fig5 key\(s\) \['n_startz'\]"),
    ("eval", "episode_s", -5.0, r"preset.eval.episode_s must be null or a number > 0"),
    ("eval", "seed", 0, r"preset.eval.seed=0 is one of preset.seeds \[0\]: the experiments would evaluate on "),
])
def test_every_stage_setting_is_checked_before_any_training(stage, key, value, message, tmp_path):
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce")
    preset = {**cfg["preset"], stage: {**cfg["preset"][stage], key: value}}
    with pytest.raises(ValueError, match=message):
        reproduce({**cfg, "preset": preset}, log=lambda m: None)
    assert not (tmp_path / "runs").exists()  # refused before the first run was trained
    missing = {**cfg["preset"], "fig6": {}}
    with pytest.raises(ValueError, match=r"preset.fig6.sea_state is required"):
        reproduce({**cfg, "preset": missing}, log=lambda m: None)
    # a stage that does not run needs no settings
    assert reproduce({**cfg, "preset": missing, "stages": ["fig4"], "plan_only": True}, log=lambda m: None)["plan"]


def test_fig4_window_is_checked_against_the_shortest_run(tmp_path):
    """The check read the first run's budget only: a shorter TD3 budget passed, then failed after training."""
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce")
    preset = {**cfg["preset"], "agent_overrides": {**cfg["preset"]["agent_overrides"], "td3": ["train.episodes=1"]}}
    with pytest.raises(ValueError, match=r"do not fit the shortest run's 1 episodes"):
        reproduce({**cfg, "preset": preset, "stages": ["fig4"]}, log=lambda m: None)
    assert not (tmp_path / "runs").exists()


def test_record_recipe_refuses_candidates_of_a_td3_checkpoint_by_name(quick, tmp_path):
    out, _ = quick
    ckpt = out / "runs" / "td3_es_s_surface_s0" / "checkpoints" / "last.pt"
    bad = subprocess.run([sys.executable, str(ROOT / "recipes" / "record.py"), f"checkpoint={ckpt}",
                          f"out={tmp_path}/ep.rrd", "candidates_at=2"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=900)
    assert bad.returncode != 0
    assert f"candidates_at needs a diffusion_td3 checkpoint; checkpoint={ckpt} is a td3 run" in bad.stderr
    assert not (tmp_path / "ep.rrd").exists()


def test_record_recipe_without_checkpoint_records_the_greedy_baseline(tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "greedy.rrd"
    out = run_recipe("record.py", "sea_state=ves", "controller=pid", f"out={rrd}", "steps=4", cwd=tmp_path)
    assert "greedy baseline sea_state=ves controller=pid" in out  # what was recorded, as asked
    entities = {c.entity_path for c in RrdReader(rrd).stream()}
    assert "/world/auv/0" in entities and "/plots/reward" in entities
    assert (tmp_path / "greedy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the still drawn from it


def test_agent_settings_state_the_time_mlp_width_of_runs_from_before_the_key(tmp_path):
    from oceandiv.experiments.results_md import _agent_settings

    for name, diffusion in (("old", {"target": "q_best", "embed_dim": 256}),
                            ("new", {"target": "q_best", "embed_dim": 256, "time_hidden": 256})):
        (tmp_path / "runs" / name).mkdir(parents=True)
        config = {"agent": {"name": "diffusion_td3", "diffusion": diffusion}}
        (tmp_path / "runs" / name / "run.json").write_text(json.dumps({"config": config}))
    line = _agent_settings({"old": {}, "new": {}}, tmp_path)
    assert "target=q_best time_hidden=1024 (1 runs)" in line and "target=q_best time_hidden=256 (1 runs)" in line


def _quick_run_configs(names):
    preset = compose_config(["preset=quick", "out_dir=unused"], config_name="reproduce")["preset"]
    specs = [s for s in plan_runs(["fig6"], preset) if s.name in names]
    return {s: preset_run_config(s, preset) for s in specs}


def test_parallel_training_computes_what_serial_training_computed(quick, tmp_path):
    out, _ = quick
    configs = _quick_run_configs({"diffusion_td3_es_s_surface_s0", "td3_es_s_surface_s0"})
    done = []
    records = train_parallel(configs, {s: tmp_path / s.name for s in configs}, jobs=2, log=lambda m: None,
                             on_done=lambda spec, rec: done.append(spec.name), command="python par.py")
    assert sorted(done) == sorted(s.name for s in configs)
    for spec, rec in records.items():
        assert rec["status"] == "trained" and rec["complete"] and rec["frames"] == 40
        assert read_run(tmp_path / spec.name)["commands"] == ["python par.py"]  # from the worker process
        serial = read_csv(out / "runs" / spec.name / "training_curves.csv")
        assert serial and read_csv(tmp_path / spec.name / "training_curves.csv") == serial
    again = train_parallel(configs, {s: tmp_path / s.name for s in configs}, jobs=2, log=lambda m: None)
    assert {r["status"] for r in again.values()} == {"skipped"}


def test_a_failed_parallel_run_is_named_and_the_others_finish(tmp_path):
    configs = _quick_run_configs({"td3_es_s_surface_s0"})
    (good,) = configs
    bad = dataclasses.replace(good, seed=1)
    configs[bad] = {**configs[good], "train": {**configs[good]["train"], "steps_per_batch": 0}}
    with pytest.raises(RuntimeError, match=r"1 of 2 training run\(s\) failed: bad: .*steps_per_batch"):
        train_parallel(configs, {good: tmp_path / "good", bad: tmp_path / "bad"}, jobs=2, log=lambda m: None)
    assert json.loads((tmp_path / "good" / "run.json").read_text())["complete"]
    with pytest.raises(ValueError, match="train_jobs must be an integer >= 1"):
        reproduce({**compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce"),
                   "train_jobs": 0})


def _longer(cfg, episodes):
    return {**cfg, "train": {**cfg["train"], "episodes": episodes}}


def test_a_killed_parallel_run_is_named_and_an_interrupt_stops_the_workers(tmp_path):
    import multiprocessing
    import os
    import signal
    import threading
    import time

    (td3,) = _quick_run_configs({"td3_es_s_surface_s0"}).items()
    spec, cfg = td3
    victim = dataclasses.replace(spec, seed=1)
    configs = {victim: _longer(cfg, 400), spec: cfg}  # the victim is costlier: it starts first
    dirs = {spec: tmp_path / "survivor", victim: tmp_path / "victim"}
    errors = []
    thread = threading.Thread(target=lambda: errors.append(pytest.raises(
        RuntimeError, train_parallel, configs, dirs, jobs=2, log=lambda m: None)))
    thread.start()
    deadline = time.monotonic() + 60
    while not [p for p in multiprocessing.active_children() if p.name == "train-victim"]:
        assert time.monotonic() < deadline, "no worker process started"
        time.sleep(0.05)
    (proc,) = [p for p in multiprocessing.active_children() if p.name == "train-victim"]
    os.kill(proc.pid, signal.SIGKILL)
    thread.join(120)
    assert not thread.is_alive()
    assert re.search(r"1 of 2 training run\(s\) failed: victim: its process exited with code -9", str(errors[0].value))
    assert json.loads((dirs[spec] / "run.json").read_text())["complete"]

    def interrupt(key, record):
        raise KeyboardInterrupt

    long_run = {victim: _longer(cfg, 4000), spec: cfg}  # minutes of training if it were left running
    with pytest.raises(KeyboardInterrupt):  # not waiting for the long run: it would not complete (below)
        train_parallel(long_run, {spec: tmp_path / "short", victim: tmp_path / "long"}, jobs=2, log=lambda m: None,
                       on_done=interrupt)
    assert not [p for p in multiprocessing.active_children() if p.name.startswith("train-")]
    stopped = read_run(tmp_path / "long")  # None if it was stopped before it began
    assert stopped is None or not stopped["complete"]


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``, from /proc."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:  # ended while listed
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads the process tree from /proc")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_killed_parent_leaves_no_training_worker_behind(tmp_path, sig):
    """kill / scancel (SIGTERM) or SIGKILL of the process running train_parallel: its non-daemon
    worker used to train on, orphaned, for the whole run (here 4000 episodes, minutes)."""
    import os
    import signal
    import time

    ((_, cfg),) = _quick_run_configs({"td3_es_s_surface_s0"}).items()
    (tmp_path / "cfg.json").write_text(json.dumps(_longer(cfg, 4000)))
    script = ("import json, pathlib, sys\n"
              "from oceandiv.experiments.runs import train_parallel\n"
              "cfg = json.loads(pathlib.Path(sys.argv[1]).read_text())\n"
              "train_parallel({'long': cfg}, {'long': pathlib.Path(sys.argv[2])}, jobs=1, log=lambda m: None)\n")
    parent = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "cfg.json"), str(tmp_path / "long")])
    workers = []
    try:
        deadline = time.monotonic() + 120
        while read_run(tmp_path / "long") is None:  # the worker has begun the run
            assert parent.poll() is None and time.monotonic() < deadline, "the worker did not start the run"
            time.sleep(0.2)
        workers = [p for p in _children(parent.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]
        assert workers, "no training worker found"
        os.kill(parent.pid, getattr(signal, sig))
        parent.wait(30)
        deadline = time.monotonic() + 60
        while any(_alive(p) for p in workers):
            assert time.monotonic() < deadline, f"training worker(s) {workers} outlived their parent's {sig}"
            time.sleep(0.2)
    finally:
        parent.kill()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    assert not read_run(tmp_path / "long")["complete"]


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "conf" / "preset").glob("*.yaml")))
def test_every_preset_composes_each_run_it_plans(name, tmp_path):
    """Each preset's overrides compose into valid training settings (a typo fails here, not hours in)."""
    from oceandiv.training.loop import TrainSettings

    cfg = compose_config([f"preset={name}", f"out_dir={tmp_path}", "plan_only=true"], config_name="reproduce")
    plan = reproduce(cfg, log=lambda m: None)["plan"]
    assert plan and all(r["frames"] > 0 and r["state"] == "missing" for r in plan)
    preset = cfg["preset"]
    for spec in plan_runs(STAGES, preset):
        rc = preset_run_config(spec, preset)
        TrainSettings(**rc["train"])
        assert (rc["agent"]["name"], rc["sea_state"]["name"], rc["seed"]) == (spec.agent, spec.sea_state, spec.seed)


def test_fig4_combines_seeds_over_their_common_episodes(tmp_path):
    """Two seeds of 5 and 4 episodes: the curves cover the 4 both have, mean and population std per
    episode over the seeds; "end of training" is each seed's mean over its last ceil(0.5 x 4) = 2
    episodes, then the mean and std of those over seeds."""
    from oceandiv.experiments.fig4_training import training_curves_experiment

    a = [1.0, 2.0, 3.0, 4.0, 100.0]  # the 5th episode is beyond the common length: never read
    b = [3.0, 2.0, 7.0, 0.0]
    dirs = []
    for name, sdr in (("s0", a), ("s1", b)):
        write_csv([{"episode": i, "sdr_mbps": v, "ssn": 2 * v, "ec_w": 300.0 + v} for i, v in enumerate(sdr)],
                  tmp_path / name / "training_curves.csv")
        dirs.append(tmp_path / name)
    with pytest.warns(UserWarning, match=r"es / td3: seeds of \[5, 4\] episodes are cut to their common 4.*1 episodes out"):
        paths = training_curves_experiment({("es", "td3"): dirs}, tmp_path / "fig4_training", window=2, final_frac=0.5)
    rows = [r for r in read_csv(paths["curves_csv"]) if r["metric"] == "sdr_mbps"]
    assert [r["episode"] for r in rows] == [1, 2, 3, 4]
    assert [r["mean"] for r in rows] == [2.0, 2.0, 5.0, 2.0]
    assert [r["std"] for r in rows] == [1.0, 0.0, 2.0, 2.0]
    assert [(r["min"], r["max"], r["seeds"]) for r in rows] == [(1.0, 3.0, 2), (2.0, 2.0, 2), (3.0, 7.0, 2),
                                                                 (0.0, 4.0, 2)]
    final = {r["metric"]: r for r in read_csv(paths["final_csv"])}
    # per seed: (3 + 4) / 2 = 3.5 and (7 + 0) / 2 = 3.5; SSN doubles, EC shifts by 300
    assert (final["sdr_mbps"]["mean"], final["sdr_mbps"]["std"]) == (3.5, 0.0)
    assert (final["ssn"]["mean"], final["ec_w"]["mean"]) == (7.0, 303.5)
    assert (final["sdr_mbps"]["episodes"], final["sdr_mbps"]["last_episodes"], final["sdr_mbps"]["episodes_cut"]) \
        == (4, 2, 1)
    from oceandiv.experiments.results_md import _fig4_section

    text, _ = _fig4_section(tmp_path, lambda *a: "")
    assert "leaving out 1 episodes of ES td3" in text
    b[2] = 5.0  # seeds that end apart: std of the per-seed tails (3.5 and 2.5)
    write_csv([{"episode": i, "sdr_mbps": v, "ssn": 2 * v, "ec_w": 300.0 + v} for i, v in enumerate(b)],
              tmp_path / "s1" / "training_curves.csv")
    with pytest.warns(UserWarning, match="cut to their common 4"):
        paths = training_curves_experiment({("es", "td3"): dirs}, tmp_path / "fig4b", window=2, final_frac=0.5)
    final = {r["metric"]: r for r in read_csv(paths["final_csv"])}
    assert (final["sdr_mbps"]["mean"], final["sdr_mbps"]["std"]) == (3.0, 0.5)
    assert paths["png"].stat().st_size > 0


def test_settling_episode_is_where_the_trailing_mean_last_leaves_the_band():
    from oceandiv.experiments.fig4_training import settling_episode

    step = np.array([0.0] * 4 + [10.0] * 6)
    # start 0, end 10, band 1; trailing means over 2 ending at episodes 2..10: 0 0 0 5 10 10 10 10 10
    got = settling_episode(step, window=2, tail=2, tol=0.1)
    assert got == {"start": 0.0, "end": 10.0, "band": 1.0, "settled_episode": 6}
    assert settling_episode(step, window=2, tail=2, tol=0.6)["settled_episode"] == 5  # 5 is within 6 of 10
    late = np.array([0.0, 0.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 3.0, 10.0])
    # the dip at episode 9 leaves the trailing mean at 6.5 through episode 10: not settled in the budget
    assert settling_episode(late, window=2, tail=1, tol=0.1)["settled_episode"] == 11
    falling = 100.0 - step  # the band is of |end - start|: a falling curve settles where the rising one did
    assert settling_episode(falling, window=2, tail=2, tol=0.1)["settled_episode"] == 6
    assert settling_episode(np.full(7, 0.1), window=3, tail=2, tol=0.1)["settled_episode"] == 3  # flat: at once
    # inside the band only within the end window: that says nothing (the last trailing mean over
    # window == tail episodes is the end level itself), so not settled in the budget
    assert settling_episode(np.r_[np.zeros(8), np.full(2, 10.0)], window=2, tail=2, tol=0.1)["settled_episode"] == 11
    collapse = np.r_[np.zeros(3), np.full(5, 10.0), np.full(3, 4.0)]  # learned, then fell in the last 3
    assert settling_episode(collapse, window=3, tail=3, tol=0.1)["settled_episode"] == 12
    with pytest.raises(ValueError, match=r"window \(11\) and tail \(2\) must be in \[1, 10\]"):
        settling_episode(step, window=11, tail=2, tol=0.1)
    with pytest.raises(ValueError, match=r"non-finite values at episodes \[3\]"):
        settling_episode(np.where(np.arange(10) == 2, np.nan, step), window=2, tail=2, tol=0.1)
    with pytest.raises(ValueError, match="settle_tol must be > 0, got -0.1"):
        settling_episode(step, window=2, tail=2, tol=-0.1)
    # a first window overlapping the end level would call even a flat curve unsettled
    assert settling_episode(np.ones(10), window=5, tail=5, tol=0.1)["settled_episode"] == 5
    with pytest.raises(ValueError, match=r"window \(6\) \+ tail \(5\) must be <= 10"):
        settling_episode(np.ones(10), window=6, tail=5, tol=0.1)


def test_fig4_convergence_table_and_notes_come_from_each_seeds_settling_episode(tmp_path):
    """Two seeds an agent: diffusion-TD3's curves jump at episode 3 and 5, TD3's at 7 and 8, so with a
    window of 2 they settle at 4 / 6 and 8 / 9; the report shows mean ± std over seeds and the
    TD3 / diffusion-TD3 ratio 8.5 / 5 = 1.7, and a seed still moving at the end as not settled."""
    from oceandiv.experiments.fig4_training import training_curves_experiment
    from oceandiv.experiments.results_md import _fig4_section

    runs = {}
    for agent, jumps in (("diffusion_td3", (2, 4)), ("td3", (6, 7))):
        for seed, j in enumerate(jumps):
            d = tmp_path / "runs" / f"{agent}_es_s{seed}"
            write_csv([{"episode": i, "sdr_mbps": float(i >= j), "ssn": 10.0 * (i >= j), "ec_w": 300.0}
                       for i in range(10)], d / "training_curves.csv")
            runs.setdefault(("es", agent), []).append(d)
    paths = training_curves_experiment(runs, tmp_path / "fig4_training", window=2, final_frac=0.1)
    rows = read_csv(paths["convergence_csv"])
    settled = {(r["agent"], r["run"]): r["settled_episode"] for r in rows if r["metric"] == "ssn"}
    assert settled == {("diffusion_td3", "diffusion_td3_es_s0"): 4, ("diffusion_td3", "diffusion_td3_es_s1"): 6,
                       ("td3", "td3_es_s0"): 8, ("td3", "td3_es_s1"): 9}
    assert {r["settled_episode"] for r in rows if r["metric"] == "ec_w"} == {2}  # flat: settled at the first window
    text, notes = _fig4_section(tmp_path, lambda *a: "")
    assert "| ES | diffusion_td3 | 5 ± 1 | 5 ± 1 | 2 ± 0 |" in text
    assert "| ES | td3 | 8.5 ± 0.5 | 8.5 ± 0.5 | 2 ± 0 |" in text
    conv = [n for n in notes if n.startswith("Fig. 4, convergence of SSN")]
    assert conv == ["Fig. 4, convergence of SSN: TD3's / diffusion-TD3's settling episode = ES 1.70 (diffusion-TD3 "
                    "settles earlier in 1 of 1 sea states; separated by the t-test over the seeds: earlier in 0, later "
                    "in 0); the paper reports about 2 (\"almost twice as fast\")."]  # 4 +- 1 apart at 2 seeds: not separated
    write_csv([{"episode": i, "sdr_mbps": float(i == 9), "ssn": 10.0 * (i == 9), "ec_w": 300.0} for i in range(10)],
              runs[("es", "td3")][1] / "training_curves.csv")  # jumps in its last episode: outside to the end
    training_curves_experiment(runs, tmp_path / "fig4_training", window=2, final_frac=0.1)
    text, notes = _fig4_section(tmp_path, lambda *a: "")
    assert "| ES | td3 | 9.5 ± 1.5 (1 not settled) |" in text
    assert "ES 1.90 (a lower bound: not all TD3 seeds settled)" in next(n for n in notes if "convergence of SSN" in n)
    write_csv([{"episode": i, "sdr_mbps": float(i == 9), "ssn": 10.0 * (i == 9), "ec_w": 300.0} for i in range(10)],
              runs[("es", "diffusion_td3")][0] / "training_curves.csv")  # now diffusion-TD3 too: no bound either way
    training_curves_experiment(runs, tmp_path / "fig4_training", window=2, final_frac=0.1)
    _, notes = _fig4_section(tmp_path, lambda *a: "")
    conv = next(n for n in notes if "convergence of SSN" in n)
    assert "(no bound: seeds of both agents not settled)" in conv
    # diffusion-TD3 reads as earlier (8.5 < 9.5), but its unsettled seed's true episode may be later: no order
    assert "settles earlier in 0 of 1 sea states, undecided in 1 where the agent reading as earlier has seeds " \
        "not settled; separated by the t-test over the seeds: earlier in 0, later in 0)" in conv
    (tmp_path / "fig4_training" / "fig4_convergence.csv").unlink()  # a report made before the file existed
    text, notes = _fig4_section(tmp_path, lambda *a: "")
    assert "Convergence: *Not in this reproduction: `" in text and "fig4_convergence.csv` is missing (run the `fig4` " \
        "stage).*" in text and not any("convergence" in n for n in notes)  # said, not silently dropped


def test_fig4_end_window_is_the_exact_fraction_of_the_episodes(tmp_path):
    from oceandiv.experiments.fig4_training import training_curves_experiment

    write_csv([{"episode": i, "sdr_mbps": float(i), "ssn": 0.0, "ec_w": 0.0} for i in range(100)],
              tmp_path / "s0" / "training_curves.csv")
    paths = training_curves_experiment({("es", "td3"): [tmp_path / "s0"]}, tmp_path / "fig4", final_frac=0.07)
    final = {r["metric"]: r for r in read_csv(paths["final_csv"])}["sdr_mbps"]
    # 0.07 x 100 is 7.000000000000001 in floating point: its ceiling must still be 7 episodes, 93..99
    assert (final["last_episodes"], final["mean"]) == (7, 96.0)


def test_fig4_refuses_curves_too_short_for_the_settling_test(tmp_path):
    from oceandiv.experiments.fig4_training import training_curves_experiment

    write_csv([{"episode": i, "sdr_mbps": 1.0, "ssn": 0.0, "ec_w": 0.0} for i in range(4)],
              tmp_path / "s0" / "training_curves.csv")
    # 3 + ceil(0.5 x 4) = 5 > 4: even this flat curve's first window overlaps its end level
    with pytest.raises(ValueError, match=r"es / td3: curves of 4 episodes are too short .* window=3 and "
                                         r"final_frac=0.5 \(the last 2 episodes\).*lower fig4.window"):
        training_curves_experiment({("es", "td3"): [tmp_path / "s0"]}, tmp_path / "fig4", window=3, final_frac=0.5)


def test_table2_orders_are_tested_over_training_seeds_not_episodes(tmp_path):
    """Two training seeds x 3 envs a controller: the envs of a seed share its policy, so a gap that is
    large against the spread within seeds but small against the seeds' spread claims no order."""
    from oceandiv.experiments.results_md import _table2_section

    eps, table = [], []
    for ctrl, shift in (("s_surface", 0.0), ("pid", 2.0)):
        vals = []
        for seed, offset in ((0, 0.0), (1, 2.0)):
            for env in range(3):
                v = 10.0 + offset + shift + 0.01 * env
                vals.append(v)
                eps.append({"controller": ctrl, "sea_state": "es", "train_seed": seed, "env": env,
                            "sdr_mbps": v, "ec_w": 300.0 + v, "ssn": v})
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
        for m, mu in (("sdr_mbps", mean), ("ec_w", 300.0 + mean), ("ssn", mean)):
            table.append({"controller": ctrl, "sea_state": "es", "metric": m, "mean": mu, "std": std, "n": 6,
                          "paper_mean": 1.0, "paper_std": 0.1})
    write_csv(table, tmp_path / "table2" / "table2.csv")
    man = {"preset": {"table2": {"seeds": 3, "episodes": 1}}}
    write_csv(eps, tmp_path / "table2" / "table2_episodes.csv")
    _, notes = _table2_section(tmp_path, man)
    assert notes and all("(t-test over the 2 training seeds' means)" in n and "not distinguishable" in n
                         for n in notes), notes
    # (over the 6 episodes, Welch would separate the 2.0 gap: 2.0 > t(10 df) x sqrt(2 / 5) = 1.41; over the
    # seeds it needs > t(2 df) x sqrt(2) = 6.1.) One training seed with a small spread: the gap separates
    write_csv([{**r, "train_seed": 0} for r in eps], tmp_path / "table2" / "table2_episodes.csv")
    for r in table:
        r["std"] = 0.01
    write_csv(table, tmp_path / "table2" / "table2.csv")
    _, notes = _table2_section(tmp_path, man)
    assert notes[0] == ("ES, SDR (Mbit/s) (t-test over each cell's 6 episodes, one training seed's policy): "
                        "highest ours PID (13.0); paper S-Surface (differs)."), notes
    # without per-seed episodes (older results) the cells pool the manifest's seeds' episodes, which
    # cluster by seed: no t-test over them as if independent, so no order claimed
    (tmp_path / "table2" / "table2_episodes.csv").unlink()
    _, notes = _table2_section(tmp_path, {"preset": {**man["preset"], "seeds": [0, 1]}})
    assert notes[0] == ("ES, SDR (Mbit/s): no order claimed: the cells pool 2 training seeds' episodes, and the "
                        "per-episode rows that give each seed's mean (table2_episodes.csv) are missing or "
                        "incomplete."), notes
    # a sea the paper's Table II has no row for (ideal): ordered all the same, with no paper to agree with
    write_csv([{**r, "train_seed": 0, "sea_state": "ideal"} for r in eps], tmp_path / "table2" / "table2_episodes.csv")
    write_csv([{**r, "sea_state": "ideal", "paper_mean": "", "paper_std": ""} for r in table],
              tmp_path / "table2" / "table2.csv")
    text, notes = _table2_section(tmp_path, man)
    assert text.startswith("## Table II — controllers under ideal") and "Ours / paper" not in text
    assert notes[0] == ("ideal, SDR (Mbit/s) (t-test over each cell's 6 episodes, one training seed's policy): "
                        "highest ours PID (13.0)."), notes
    # a controller of ours the paper's Table II lacks: still ordered (the note was dropped), the paper's
    # choice among its own controllers not set against ours
    one_seed = [{**r, "train_seed": 0} for r in eps]
    write_csv(one_seed + [{**r, "controller": "mpc"} for r in one_seed if r["controller"] == "s_surface"],
              tmp_path / "table2" / "table2_episodes.csv")
    write_csv(table + [{**r, "controller": "mpc"} for r in table if r["controller"] == "s_surface"],
              tmp_path / "table2" / "table2.csv")
    _, notes = _table2_section(tmp_path, man)
    assert notes[0] == ("ES, SDR (Mbit/s) (t-test over each cell's 6 episodes, one training seed's policy) (the "
                        "paper has no mpc: its choice not compared): highest ours PID (13.0)."), notes


def test_table2_pairs_the_seeds_means_when_each_seed_s_policy_ran_every_controller(tmp_path):
    """policy=shared: seed s's one policy was evaluated with every controller, so the cells pair by
    seed. A gap steady from seed to seed (2.0, 2.1) against seeds that differ by 2.0 is an order under
    the paired test; Welch's over the same seeds' means (per-controller policies) claims none."""
    from oceandiv.experiments.results_md import _table2_section

    eps, table = [], []
    for ctrl, gaps in (("s_surface", (0.0, 0.0)), ("pid", (2.0, 2.1))):
        vals = []
        for seed, offset in ((0, 0.0), (1, 2.0)):
            for env in range(3):
                v = 10.0 + offset + gaps[seed] + 0.01 * env
                vals.append(v)
                eps.append({"controller": ctrl, "sea_state": "es", "train_seed": seed, "env": env,
                            "sdr_mbps": v, "ec_w": 300.0 - v, "ssn": v})
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
        for m, mu in (("sdr_mbps", mean), ("ec_w", 300.0 - mean), ("ssn", mean)):
            table.append({"controller": ctrl, "sea_state": "es", "metric": m, "mean": mu, "std": std, "n": 6,
                          "paper_mean": 1.0, "paper_std": 0.1})
    write_csv(table, tmp_path / "table2" / "table2.csv")
    write_csv(eps, tmp_path / "table2" / "table2_episodes.csv")
    _, notes = _table2_section(tmp_path, {"preset": {"table2": {"seeds": 3, "episodes": 1, "policy": "shared"}}})
    assert notes[0] == ("ES, SDR (Mbit/s) (paired t-test over the 2 training seeds' means: each seed's policy ran "
                        "every controller): highest ours PID (13.1); paper S-Surface (differs)."), notes
    assert notes[2].startswith("ES, EC (W) (paired t-test over the 2 training seeds' means") and "lowest ours PID" in \
        notes[2] and "not separated" not in notes[2], notes
    _, notes = _table2_section(tmp_path, {"preset": {"table2": {"seeds": 3, "episodes": 1}}})
    assert notes[0].startswith("ES, SDR (Mbit/s) (t-test over the 2 training seeds' means): highest ours PID "
                               "(13.1), not separated from S-Surface"), notes


def test_fig5_and_table2_pair_the_cells_on_their_shared_episodes(tmp_path):
    """Controllers measured on the same env seeds: a gap smaller than the envs' spread but steady
    from env to env is an order under the paired test (Welch's would not claim it); per-episode rows
    that do not average to the summary are refused; rows that cannot be paired fall back to Welch."""
    from oceandiv.experiments.results_md import _fig5_section, _table2_section

    per_env = {"s_surface": [1.0, 2.0, 3.0], "pid": [1.1, 2.12, 3.1], "smc": [1.3, 2.3, 3.35]}
    eps, summary = [], []
    for c, vals in per_env.items():
        eps += [{"controller": c, "episode": 0, "env": e, "yaw_err_mean": v, "depth_err_mean": v} for e, v in
                enumerate(vals)]
        mu = sum(vals) / 3
        std = math.sqrt(sum((v - mu) ** 2 for v in vals) / 3)
        summary += [{"controller": c, "metric": m, "mean": mu, "std": std, "n": 3} for m in ("yaw_err_mean", "depth_err_mean")]
    write_csv(summary, tmp_path / "fig5_controllers" / "fig5_errors.csv")
    _, notes = _fig5_section(tmp_path, lambda *a: "")
    assert notes[0].startswith("Fig. 5, yaw mean abs err (rad): lowest ours S-Surface (2), not separated"), notes
    write_csv(eps, tmp_path / "fig5_controllers" / "fig5_episodes.csv")
    _, notes = _fig5_section(tmp_path, lambda *a: "")
    assert notes[0] == ("Fig. 5, yaw mean abs err (rad) (paired t-test over the 3 shared episodes): lowest ours "
                        "S-Surface (2); paper S-Surface (agrees)."), notes
    write_csv([{**r, "env": r["env"] + (r["controller"] == "smc")} for r in eps],
              tmp_path / "fig5_controllers" / "fig5_episodes.csv")  # SMC on other envs: nothing to pair
    _, notes = _fig5_section(tmp_path, lambda *a: "")
    assert "paired" not in notes[0] and "not separated" in notes[0], notes
    write_csv([{**r, "yaw_err_mean": r["yaw_err_mean"] + 0.5 * (r["controller"] == "pid")} for r in eps],
              tmp_path / "fig5_controllers" / "fig5_episodes.csv")
    with pytest.raises(ValueError, match=r"fig5_episodes.csv: pid's yaw_err_mean averages 2.60.* over its 3 rows, "
                                         r"but the summary it belongs to says 2.10"):
        _fig5_section(tmp_path, lambda *a: "")
    # Table II, one training seed: each controller's own policy on the same evaluation envs
    t_eps = [{"controller": r["controller"], "sea_state": "es", "train_seed": 0, "episode": 0, "env": r["env"],
              "sdr_mbps": r["yaw_err_mean"], "ssn": r["yaw_err_mean"], "ec_w": 300.0 + r["yaw_err_mean"]} for r in eps]
    table = [{"controller": r["controller"], "sea_state": "es", "metric": m, "mean": r["mean"] + (300.0 if m == "ec_w" else 0.0),
              "std": r["std"], "n": 3, "paper_mean": 1.0, "paper_std": 0.1}
             for r in summary if r["metric"] == "yaw_err_mean" for m in ("sdr_mbps", "ec_w", "ssn")]
    write_csv(table, tmp_path / "table2" / "table2.csv")
    write_csv(t_eps, tmp_path / "table2" / "table2_episodes.csv")
    _, notes = _table2_section(tmp_path, {"preset": {"seeds": [0], "table2": {"seeds": 3, "episodes": 1}}})
    assert notes[0] == ("ES, SDR (Mbit/s) (paired t-test over the 3 evaluation episodes the cells share, one training "
                        "seed's policy): highest ours SMC (2.32); paper S-Surface (differs)."), notes
    assert notes[2].startswith("ES, EC (W) (paired t-test over the 3 evaluation episodes the cells share, one training "
                               "seed's policy): lowest ours S-Surface (302.0); paper"), notes


def test_fig6_statements_claim_orders_by_the_t_test(tmp_path):
    from oceandiv.experiments.results_md import _fig6_section

    rows = []
    for s, (q, sdr) in {"OA": (0.49, 0.80), "CA1": (0.52, 0.70), "CA2": (0.5, 0.7), "CA3": (0.6, 0.7),
                        "CA4": (0.74, 0.7), "TD3": (0.1, 0.81)}.items():
        rows += [{"strategy": s, "metric": "expected_q", "mean": q, "std": 0.5, "n": 2},
                 {"strategy": s, "metric": "sdr_mbps", "mean": sdr, "std": 0.01, "n": 2},
                 {"strategy": s, "metric": "ssn", "mean": 27.0, "std": 0.0, "n": 2},
                 {"strategy": s, "metric": "ec_w", "mean": 390.0, "std": 5.0, "n": 2}]
    write_csv(rows, tmp_path / "fig6_selection" / "fig6_metrics.csv")
    _, notes = _fig6_section(tmp_path, lambda *a: "")
    text = " ".join(notes)
    assert "by construction" not in text and "(differs)" not in text
    assert notes[0].startswith("Fig. 6, E[Q] among the diffusion candidates: highest ours CA4 (0.74), not separated")
    assert notes[1].startswith("Fig. 6, E[Q] among the diffusion candidates: lowest ours OA (0.49), not separated")
    assert notes[2].startswith("Fig. 6, SDR (Mbit/s), OA vs TD3: highest ours TD3 (0.81), not separated from OA (0.8)")
    assert notes[3] == "Fig. 6, SSN, OA vs TD3: ours tied, OA and TD3 at 27.0; paper OA (no order to compare)."


def test_the_report_names_the_commit_that_computed_each_stage(quick):
    """An invocation that skips every stage records its own machine but must not relabel the
    stages: each stage keeps the commit that computed it, and the report names those."""
    from oceandiv.experiments.results_md import _experiments_code

    out, _ = quick
    man = json.loads((out / "manifest.json").read_text())
    computed = {name: st.get("code") for name, st in man["stages"].items() if name != "results"}
    assert computed and len(set(computed.values())) == 1
    assert set(computed.values()) == {man["machine"]["code"]}
    stages = {"fig3": {"status": "skipped", "code": "aaaa"}, "fig4": {"status": "done", "code": "aaaa"},
              "table2": {"status": "done", "code": "bbbb"}, "results": {"status": "done"}}
    assert _experiments_code(stages, {"code": "cccc"}) == \
        "- Code of the experiments: commit `aaaa` (fig3, fig4); commit `bbbb` (table2)"
    assert _experiments_code({k: stages[k] for k in ("fig3", "fig4")}, {"code": "cccc"}) == \
        "- Code of the experiments: commit `aaaa`"
    # a skipped stage without its own commit was computed by an earlier invocation: not the machine's
    assert _experiments_code({"fig3": {"status": "skipped"}}, {"code": "cccc"}) == \
        "- Code of the experiments: commit not recorded"
    # manifests from before the per-stage record: the machine's commit, as they always said
    assert _experiments_code({"fig3": {"status": "done"}}, {"code": "cccc"}) == "- Code of the experiments: commit `cccc`"
    assert _experiments_code({}, {}) == "- Code of the experiments: commit not recorded"


def test_shared_starts_refuse_another_task_by_name():
    """The tracking env snapshots too, but shared starts step the data-collection task's episode."""
    from oceandiv.config import compose_config
    from oceandiv.experiments.rollouts import start_state

    with pytest.raises(ValueError, match=r"data-collection task \(env.name=data_collection\), got env 'tracking'"):
        start_state(compose_config(["env=tracking", "device=cpu"]), 1, 0)


def test_table2_refuses_two_cells_for_one_controller_and_sea(tmp_path):
    """Their episodes would be pooled into one row (e.g. a policy trained with PID and one trained with
    S-surface, both evaluated with PID): refused before any checkpoint is loaded."""
    from oceandiv.experiments.table2 import Table2Cell, evaluate_table2

    cells = [Table2Cell("pid", "es", [tmp_path / "a.pt"]), Table2Cell("pid", "es", [tmp_path / "b.pt"], trained_with="s_surface"),
             Table2Cell("smc", "es", [tmp_path / "c.pt"])]
    with pytest.raises(ValueError, match=r"more than one cell for \(controller, sea_state\) \[\('pid', 'es'\)\]"):
        evaluate_table2(cells, tmp_path)
    assert not list(tmp_path.iterdir())


def test_fig4_seeds_add_runs_read_from_their_curves_alone(tmp_path, monkeypatch):
    """`preset.fig4.seeds` widens Fig. 4 to more training seeds than the other stages read; Fig. 4 loads
    no policy, so a run whose checkpoint is gone (curves copied from a committed report) stands for it
    and is not retrained, while a stage that loads the policy refuses that run by name."""
    import oceandiv.experiments.pipeline as pipeline
    from oceandiv.experiments.pipeline import checkpointed_runs, stage_runs

    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}", "preset.sea_states=[es]",
                          "+preset.fig4.seeds=[0,1]", "stages=[fig4,results]"], config_name="reproduce")
    preset = cfg["preset"]
    assert [s.seed for s in stage_runs("fig4", preset)] == [0, 1, 0, 1]  # diffusion_td3, td3
    assert {s.seed for s in stage_runs("table2", preset)} == {0}  # the other stages keep preset.seeds
    assert checkpointed_runs(["fig4"], preset) == {}
    assert {s.name: st for s, st in checkpointed_runs(["fig4", "fig6", "fig5"], preset).items()} == {
        "diffusion_td3_es_s_surface_s0": ["fig6", "fig5"], "td3_es_s_surface_s0": ["fig6"]}
    for k, spec in enumerate(stage_runs("fig4", preset)):  # finished runs without checkpoints
        rc = preset_run_config(spec, preset)
        d = tmp_path / "runs" / spec.name
        write_csv([{"episode": i, "sdr_mbps": 0.1 * (i + k), "ssn": float(i + k), "ec_w": 300.0 + k} for i in range(2)],
                  d / "training_curves.csv")
        (d / "run.json").write_text(json.dumps({"config": rc, "complete": True, "episodes": 2, "frames": 40,
                                                "updates": 30, "wall_s": 1.0, "code": ["0123456789ab"]}))
    plan = {r["run"]: r["state"] for r in reproduce({**cfg, "plan_only": True}, log=lambda m: None)["plan"]}
    assert set(plan.values()) == {"complete (curves)"} and len(plan) == 4
    plan = reproduce({**cfg, "plan_only": True, "stages": ["fig4", "fig6"]}, log=lambda m: None)["plan"]
    assert {r["run"]: r["state"] for r in plan} == {
        "diffusion_td3_es_s_surface_s0": "without its checkpoint", "td3_es_s_surface_s0": "without its checkpoint",
        "diffusion_td3_es_s_surface_s1": "complete (curves)", "td3_es_s_surface_s1": "complete (curves)"}
    # a stage that loads a policy refuses a finished run whose checkpoint is gone, before anything is
    # written; with train=true too (retraining would replace its curves)
    with pytest.raises(ValueError, match=r"run diffusion_td3_es_s_surface_s0 in .* is without its checkpoint, and "
                                         r"train=false"):
        reproduce({**cfg, "stages": ["fig4", "fig6"], "train": False}, command="refused", log=lambda m: None)
    with pytest.raises(ValueError, match=r"run diffusion_td3_es_s_surface_s0 in .* is complete but without its "
                                         r"checkpoint, which stage\(s\) \['fig6'\] load; delete .*diffusion_td3_es_s_"
                                         r"surface_s0 to retrain it from scratch, or request only stages that read "
                                         r"training curves \(\['fig4'\]\)"):
        reproduce({**cfg, "stages": ["fig4", "fig6"]}, command="refused", log=lambda m: None)
    # ... and when asked for more episodes than it was trained with, or trained with another config:
    # refused before any run trains (not after the runs before it)
    overrides = preset["train_overrides"]
    with pytest.raises(ValueError, match=r"run diffusion_td3_es_s_surface_s0 in .* is complete but without its "
                                         r"checkpoint, so it cannot be continued to more episodes \(2 of 3 "
                                         r"episodes\); delete "):
        reproduce({**cfg, "preset": {**preset, "train_overrides": [*overrides, "train.episodes=3"]}},
                  command="refused", log=lambda m: None)
    with pytest.raises(ValueError, match=r"run diffusion_td3_es_s_surface_s0 in .* is a run of another config "
                                         r"\(differs at .*updates_per_step.*\); delete .*, pass force=true"):
        reproduce({**cfg, "preset": {**preset, "train_overrides": [*overrides, "train.updates_per_step=0.25"]}},
                  command="refused", log=lambda m: None)
    with pytest.raises(ValueError, match=r"unknown preset.agent_overrides key\(s\) \['diffusion'\]; allowed: the "
                                         r"agents \['diffusion_td3', 'td3'\]"):
        reproduce({**cfg, "preset": {**preset, "agent_overrides": {"diffusion": ["agent.diffusion.n_steps=3"]}}},
                  command="refused", log=lambda m: None)
    assert not (tmp_path / "manifest.json").exists()

    def no_training(*a, **k):
        raise AssertionError("a curves-only run was sent to training")

    monkeypatch.setattr(pipeline, "ensure_trained", no_training)
    monkeypatch.setattr(pipeline, "train_parallel", no_training)
    # a manifest from before the invocation history: its one command is kept as the first
    (tmp_path / "manifest.json").write_text(json.dumps({"command": "legacy", "last_invocation": "2026-01-02 03:04:05"}))
    logs = []
    man = reproduce({**cfg, "train_jobs": 2}, command="first", log=logs.append)
    assert sum("skipped (training curves: all the requested stages read)" in m for m in logs) == 4
    assert {r["status"] for r in man["runs"].values()} == {"skipped"} and len(man["runs"]) == 4
    final = read_csv(tmp_path / "fig4_training" / "fig4_final.csv")
    assert {r["seeds"] for r in final} == {2}
    td3 = {r["metric"]: r for r in final if r["agent"] == "td3"}
    assert (td3["ec_w"]["mean"], td3["ec_w"]["std"]) == (302.5, 0.5)  # runs 2 and 3: seeds 0 and 1 both read
    assert json.loads((tmp_path / "fig4_training" / "stage.json").read_text())["spec"]["seeds"] == [0, 1]
    assert man["stages"]["fig4"]["seeds"] == [0, 1]
    md = (tmp_path / "RESULTS.md").read_text()
    assert "- Seeds: training [0] (Fig. 4's training curves: [0, 1]);" in md
    assert "and 1 (2 for Fig. 4's training curves) training seed(s)." in md
    # a run retrained (or extended) after a stage read it: the report says the section is out of date
    changed = tmp_path / "runs" / "td3_es_s_surface_s1" / "run.json"
    original = changed.read_text()
    changed.write_text(json.dumps({**json.loads(original), "episodes": 3, "finished_at": "2026-01-02 03:04:05"}))
    reproduce({**cfg, "stages": ["results"]}, command="report", log=logs.append)
    md = (tmp_path / "RESULTS.md").read_text()
    assert ("## Fig. 4 — training curves, diffusion-TD3 vs TD3\n\n*Out of date: computed from runs that have changed "
            "since: td3_es_s_surface_s1 (read at 2 episodes, finished None; now 3 episodes, finished 2026-01-02 "
            "03:04:05). Rerun the `fig4` stage to update this section.*") in md
    assert md.count("*Out of date") == 1
    changed.write_text(original)
    reproduce({**cfg, "stages": ["results"]}, command="report", log=logs.append)
    assert "Out of date" not in (tmp_path / "RESULTS.md").read_text()
    # force with train=false recomputes the stages from the runs as they are (none retrained or deleted)
    reproduce({**cfg, "force": True, "train": False, "stages": ["fig4"]}, command="forced", log=logs.append)
    assert all((tmp_path / "runs" / n / "run.json").is_file() for n in man["runs"])
    reproduce({**cfg, "stages": ["results"]}, command="again", log=logs.append)
    reproduce({**cfg, "stages": ["results"]}, command="again", log=logs.append)
    md = (tmp_path / "RESULTS.md").read_text()
    when = r"[0-9-]+ [0-9:]+"
    # force over every stage computed before starts a new history; a command repeated in a row is shown once
    assert re.search(rf"- Commands recorded in the manifest, in order: `forced` \({when}; stages fig4\); then `again` "
                     rf"\(last at {when}, 2 invocations\)\n", md), md
    assert "- Machine (the latest invocation): " in md
    with pytest.raises(ValueError, match=r"preset.fig4.seeds must be null \(preset.seeds\) or a non-empty list of "
                                         r"distinct integers \(training seeds\), got \[1, 1\]"):
        reproduce({**cfg, "preset": {**preset, "fig4": {**preset["fig4"], "seeds": [1, 1]}}}, log=lambda m: None)
    # a rerun over fewer seeds: the runs no stage reads any more leave the manifest (and the report's
    # setup and compute), not their directories
    logs = []
    man = reproduce({**cfg, "preset": {**preset, "fig4": {**preset["fig4"], "seeds": [0]}}}, command="fewer",
                    log=logs.append)
    assert sorted(man["runs"]) == ["diffusion_td3_es_s_surface_s0", "td3_es_s_surface_s0"]
    assert any("dropped from the manifest" in m and "'td3_es_s_surface_s1'" in m for m in logs)
    assert (tmp_path / "runs" / "td3_es_s_surface_s1" / "run.json").is_file()
    assert "over 2 run(s)" in (tmp_path / "RESULTS.md").read_text()


def test_the_report_lists_the_manifests_invocations_in_order():
    from oceandiv.experiments.results_md import _commands

    legacy = {"command": "python a.py", "last_invocation": "2026-01-02 03:04:05"}
    assert _commands(legacy) == "- Command: `python a.py`"
    man = {"invocations": [{"command": "python a.py", "at": None, "stages": None},
                           {"command": "python b.py", "at": "2026-01-03 00:00:00", "stages": ["fig4", "results"],
                            "finished": "2026-01-03 00:01:00"},
                           {"command": "python c.py", "at": "2026-01-04 00:00:00", "stages": ["table2"],
                            "finished": None}]}
    assert _commands(man) == ("- Commands recorded in the manifest, in order: `python a.py` (time not recorded); then "
                              "`python b.py` (2026-01-03 00:00:00; stages fig4, results); then `python c.py` "
                              "(2026-01-04 00:00:00; stages table2; did not finish)")


def test_the_report_names_the_commands_of_runs_trained_elsewhere():
    """A run copied in from another results directory keeps the command that trained it (run.json
    ``commands``); the report names it where the manifest does not, and says nothing otherwise."""
    from oceandiv.experiments.results_md import _training_commands

    man = {"invocations": [{"command": "python r.py preset=p"}, {"command": "python r.py preset=p stages=[fig4]"}]}
    runs = {"a_s0": {"commands": ["python r.py preset=p"]}, "b_s0": {"code": ["abc"]},
            "a_s2": {"commands": ["python r.py preset=p preset.seeds=[2] out_dir=x"]},
            "b_s2": {"commands": [None, "python r.py preset=p preset.seeds=[2] out_dir=x"]},
            "c_s2": {"commands": ["python r.py preset=p preset.seeds=[2] out_dir=x"]}}
    assert _training_commands(runs, man) == (
        "- Runs trained by commands not among the manifest's (from their `run.json`): "
        "`python r.py preset=p preset.seeds=[2] out_dir=x` (a_s2, c_s2); "
        "not recorded then `python r.py preset=p preset.seeds=[2] out_dir=x` (b_s2)")
    assert _training_commands({k: runs[k] for k in ("a_s0", "b_s0")}, man) == ""


@pytest.mark.parametrize("preset, sea", [("paper_es", "es"), ("paper_ves", "ves"), ("paper_ideal", "ideal"),
                                         ("large", "es")])
def test_committed_runs_are_still_the_runs_their_presets_ask_for(preset, sea):
    """A key added to conf/ since (agent.diffusion.ddim_eta) must not make the committed runs "a run
    of another config": the pipeline would refuse to rerun their experiments (train=false) or retrain them."""
    from oceandiv.config import config_differences
    from oceandiv.experiments.runs import RunSpec

    p = compose_config([f"preset={preset}"], config_name="reproduce")["preset"]
    data = ROOT / "docs" / "figures" / ("" if preset == "large" else preset) / "data"
    for agent in ("diffusion_td3", "td3"):
        rec = json.loads((data / "runs" / f"{agent}_{sea}_s_surface_s0" / "run.json").read_text())
        assert config_differences(rec["config"], preset_run_config(RunSpec(agent, sea, "s_surface", 0), p)) == []
    # what the absence means is the only value it matches
    d = preset_run_config(RunSpec("diffusion_td3", sea, "s_surface", 0), p)
    other = json.loads(json.dumps(d))
    other["agent"]["diffusion"]["ddim_eta"] = 0.5
    trimmed = json.loads(json.dumps(d))
    del trimmed["agent"]["diffusion"]["ddim_eta"]
    assert config_differences(trimmed, d) == [] and config_differences(trimmed, other) == ["agent.diffusion.ddim_eta"]
    # runs saved before env.hold_when_stopped were trained without the hold: the preset asks for false
    saved = json.loads((data / "runs" / f"diffusion_td3_{sea}_s_surface_s0" / "run.json").read_text())["config"]
    assert d["env"]["hold_when_stopped"] is False and "hold_when_stopped" not in saved["env"]
    held = json.loads(json.dumps(d))
    held["env"]["hold_when_stopped"] = True
    assert config_differences(saved, held) == ["env.hold_when_stopped"]


def test_candidates_an_episode_never_reached_leave_the_recording_at_its_part_name(tmp_path, monkeypatch):
    """An episode that ends before candidates_at used to be renamed to the final name, a whole-looking
    recording without its candidates beside the error."""
    from oceandiv.viz import recording

    cfg = compose_config([*TINY, *TINY_DIFFUSION])
    base = make_env(cfg, n_envs=1, seed=0)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]))
    agent = make_agent(cfg["agent"], env)

    def ends_at_once(rec, env, policy, steps=None, on_state=None):  # as if the episode terminated at step 1
        env.reset()
        rec.log_step(env)
        return 1

    monkeypatch.setattr(recording, "run_recorded_episode", ends_at_once)
    rrd = tmp_path / "ep.rrd"
    with pytest.raises(ValueError, match=r"^the episode ended after 1 steps, before candidates_at=3: pick an earlier"):
        recording.record_agent_episode(env, agent.eval_policy, rrd, agent=agent, cfg=cfg, candidates_at=3,
                                       candidate_steps=2, steps=8)
    assert not rrd.exists() and (tmp_path / "ep.rrd.part").stat().st_size > 0


@pytest.mark.parametrize("where, override, message", [
    ("agent_overrides", "+agent.lr_actr=1", r"agent\.lr_actr"),
    ("train_overrides", "train.updates_per_step=-1", r"train\.updates_per_step"),
    ("train_overrides", "+train.episods=2", r"train\.episods")])
def test_a_preset_override_a_run_would_refuse_fails_before_any_training(tmp_path, where, override, message):
    """Each run's config was only checked when its Trainer was built: at preset=paper, a bad TD3
    override failed after the diffusion-TD3 runs before it had trained."""
    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce")
    preset = dict(cfg["preset"])
    if where == "agent_overrides":
        preset["agent_overrides"] = {**(preset.get("agent_overrides") or {}),
                                     "td3": [*(preset.get("agent_overrides") or {}).get("td3", []), override]}
    else:
        preset["train_overrides"] = [*preset.get("train_overrides", []), override]
    for plan_only in (True, False):
        with pytest.raises(ValueError, match=rf"^run \w+ \(preset\.train_overrides, .*{message}"):
            reproduce({**cfg, "preset": preset, "plan_only": plan_only}, log=lambda m: None)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "manifest.json").exists()


def test_fig6_takes_checkpoints_of_one_task_as_the_pipeline_compares_runs():
    """A key one run was saved without reads as what its absence means (env.hold_when_stopped=false
    for a run saved before it); another sea or a changed key is refused by group."""
    from oceandiv.experiments.fig6_selection import _check_same_task

    cfg = compose_config(["agent=td3"])
    old = json.loads(json.dumps(cfg))
    del old["env"]["hold_when_stopped"]
    pinned = json.loads(json.dumps(cfg))
    pinned["env"]["hold_when_stopped"] = False
    _check_same_task(old, pinned, "a", "b")
    with pytest.raises(ValueError, match=r"differ in \['env'\]"):
        _check_same_task(old, cfg, "a", "b")
    other = json.loads(json.dumps(cfg))
    other["sea_state"]["name"] = "ves"
    with pytest.raises(ValueError, match=r"differ in \['sea_state'\]"):
        _check_same_task(cfg, other, "a", "b")
