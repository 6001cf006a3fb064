"""The command-line recipes run end to end on tiny budgets (as subprocesses, like a user would)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(recipe, *overrides, cwd):
    extra = [] if any(o.startswith("hydra.run.dir=") for o in overrides) else [f"hydra.run.dir={cwd}/hydra"]
    cmd = [sys.executable, str(ROOT / "recipes" / recipe), *overrides, *extra]
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_simulate_prints_the_metrics_table_and_writes_the_plot(tmp_path):
    out = run("simulate.py", "duration_s=15", "step_at_s=5", "second_at_s=10", f"out_dir={tmp_path}", cwd=tmp_path)
    assert "| yaw_err_mean_deg |" in out
    assert (tmp_path / "tracking.png").stat().st_size > 0
    rows = json.loads((tmp_path / "metrics.json").read_text())
    assert set(rows) == {"auv0", "auv1"}


def test_baselines_print_the_table_for_each_policy(tmp_path):
    out = run("baselines.py", "sea_state=ideal", "env.episode_s=10", "seeds=2", f"out_dir={tmp_path}", cwd=tmp_path)
    assert "| greedy |" in out and "| random |" in out
    summary = json.loads((tmp_path / "baselines.json").read_text())["summary"]
    assert summary["greedy"]["ssn"]["n"] == 2


def test_train_then_evaluate_a_checkpoint(tmp_path):
    run("train.py", "experiment=quick", "agent=td3", "train.episodes=2", "seed=3", "eval.episodes=1", "eval.seeds=1",
        "eval.record=true", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    out = run("evaluate.py", f"checkpoint={ckpt}", "seeds=1", "record=true", f"out_dir={tmp_path}/eval", cwd=tmp_path)
    assert "| td3 |" in out and "| greedy |" in out and "seed=10003 " in out
    table = (tmp_path / "eval" / "evaluation.csv").read_text()
    # by default on the run's own evaluation envs (seed + 10000): the table train.py wrote, again
    assert table.startswith("policy,metric,mean,std,n") and table == (tmp_path / "run" / "evaluation.csv").read_text()
    for d in ("run", "eval"):  # each recording, and the still drawn from it
        assert (tmp_path / d / "episode.rrd").stat().st_size > 0
        assert (tmp_path / d / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_recording_options_on_a_tracking_run_say_why_nothing_is_recorded(tmp_path):
    """The recordings draw the data-collection scene: a Tracking-v0 run evaluates and says it records
    nothing (evaluate.py's record defaults to true), and record.py refuses the checkpoint by name."""
    out = run("train.py", "env=tracking", "env.n_envs=2", "env.episode_steps=10", "agent=td3", "train.episodes=2",
              "train.warmup_frames=10", "agent.batch_size=8", "train.progress=false", "eval.episodes=1",
              "eval.record=true", "device=cpu", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    assert "eval.record: rerun recordings are of the data-collection task; env=tracking is not recorded" in out
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    out = run("evaluate.py", f"checkpoint={ckpt}", f"out_dir={tmp_path}/eval", cwd=tmp_path)
    assert "| td3 |" in out and "record: rerun recordings are of the data-collection task" in out
    assert not (tmp_path / "eval" / "episode.rrd").exists()
    cmd = [sys.executable, str(ROOT / "recipes" / "record.py"), f"checkpoint={ckpt}", f"out={tmp_path}/ep.rrd",
           f"hydra.run.dir={tmp_path}/hydra"]
    bad = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "the checkpoint's run has env.name=tracking" in bad.stderr, bad.stderr[-2000:]


def test_resume_continues_the_run_with_its_own_config_and_refuses_another(tmp_path):
    run("train.py", "experiment=quick", "agent=td3", "sea_state=ideal", "train.episodes=2", "eval.episodes=0",
        "eval.record=false", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    ckpt = tmp_path / "run" / "checkpoints" / "last.pt"
    # no experiment / sea_state on the command line: the run's own (quick, ideal) continue, 2 -> 4 episodes
    # without hydra.run.dir: Hydra's files of this call go beside the run, not to a new outputs/ folder
    done = subprocess.run([sys.executable, str(ROOT / "recipes" / "train.py"), f"resume={ckpt}", "train.episodes=4",
                           "eval.episodes=0", "eval.record=false"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "trained 4 episodes" in done.stdout
    resumes = list((tmp_path / "run" / "resumes").iterdir())
    assert len(resumes) == 1 and (resumes[0] / ".hydra" / "overrides.yaml").is_file()
    assert not (tmp_path / "outputs").exists()
    from oceandiv.training.checkpoint import load_checkpoint
    cfg = load_checkpoint(ckpt)["config"]
    assert cfg["sea_state"]["name"] == "ideal" and cfg["train"]["episodes"] == 4 and cfg["env"]["n_envs"] == 2
    cmd = [sys.executable, str(ROOT / "recipes" / "train.py"), f"resume={ckpt}", "sea_state=ves", "train.episodes=6",
           f"hydra.run.dir={tmp_path}/hydra"]
    bad = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "'sea_state=ves' changes ['sea_state." in bad.stderr, bad.stderr[-2000:]


@pytest.mark.parametrize("recipe, overrides, message", [
    ("evaluate.py", ["checkpoint=none.pt", "seeds=0"], "seeds must be an integer >= 1, got 0"),
    ("evaluate.py", ["checkpoint=none.pt", "seed=9223372036854775808"], "seed must be <= 9223372036854775807"),
    ("evaluate.py", ["checkpoint=none.pt", "seed=-1"], "seed must be an integer >= 0, got -1"),
    ("record.py", ["seed=-1"], "seed must be an integer >= 0, got -1"),
    ("baselines.py", ["policies=[]"], "policies must name at least one baseline (greedy, random), got []"),
    # checked before the work, not a bare TypeError after it
    ("baselines.py", ["out_dir=null"], "out_dir must be a path (a non-empty string), got None"),
    ("simulate.py", ["out_dir=null"], "out_dir must be a path (a non-empty string), got None"),
    ("record.py", ["out=null"], "out must be a path (a non-empty string), got None"),
    # the references step at the first physics period at or after it: 10.02 s measured from before the step
    ("simulate.py", ["step_at_s=10.02"], "step_at_s must be a whole multiple of physics_dt_s=0.05, got 10.02"),
    ("simulate.py", ["-m", "sea_state=es,ves"], "simulate.py runs one job, not a sweep (-m): every job would write"),
    ("evaluate.py", ["--multirun", "checkpoint=none.pt", "seed=1,2"], "evaluate.py runs one job, not a sweep (-m)"),
    # its files would land in the checkpoint's grandparent, beside unrelated files
    ("evaluate.py", ["checkpoint=models/best.pt"], "checkpoint='models/best.pt' is not inside a run's checkpoints/ "
                                                   "directory, so it has no run directory to write into: set out_dir="),
    ("baselines.py", ["episodes=1.5"], "episodes must be an integer >= 1, got 1.5"),
    ("record.py", ["candidate_steps=0"], "candidate_steps must be an integer >= 1, got 0"),
    ("simulate.py", ["rpm=2000"], r"rpm must be in (0, 1525.0] (remus100.rpm_max), got 2000.0"),
    ("simulate.py", ["duration_s=60"], "step_at_s=10.0, second_at_s=70.0 and duration_s=60.0 must satisfy"),
    ("simulate.py", ["step_at_s=0.01"], "must satisfy physics_dt_s=0.05 <= step_at_s"),
    ("record.py", ["steps=0"], "steps must be an integer >= 1, got 0"),
    ("record.py", ["png=maybe"], "png must be true or false, got 'maybe'"),
    ("record.py", ["stage_output=foo"], "stage_output must be one of ['x', 'x0'], got 'foo'"),
    ("record.py", ["stages=0.5"], "stages must be a list of denoising stages (fractions in [0, 1] or step indices), "
                                  "got 0.5"),
    ("evaluate.py", ["checkpoint=none.pt", "baseline=no"], "baseline must be true or false, got 'no'"),
    ("baselines.py", ["env=tracking"], "the scripted baselines drive the data-collection task (env=data_collection)"),
    ("baselines.py", ["policies=greedy", "episodes=0"], "episodes must be an integer >= 1, got 0"),
    ("baselines.py", ["env.n_envs=5", "seeds=1"], "env.n_envs=5 is not used here: the batch is one env per seed"),
    ("reproduce.py", ["force=no", "plan_only=true"], "force must be true or false, got 'no'"),
    ("figures.py", ["figure=fig4", "stages=[fig5,table2]", "plan_only=true"], "figures.py runs the one stage named by "
                                                                              "figure=...; stages is reproduce.py's key"),
])
def test_recipes_refuse_bad_values_of_their_own_keys_by_name(recipe, overrides, message, tmp_path):
    cmd = [sys.executable, str(ROOT / "recipes" / recipe), *overrides, f"hydra.run.dir={tmp_path}/hydra"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    assert out.returncode != 0 and message in out.stderr, out.stderr[-2000:]
    assert not (tmp_path / "multirun").exists()  # a refused sweep leaves no Hydra folder behind


@pytest.mark.parametrize("recipe, bad", [("simulate.py", "+n_auvs=4"), ("reproduce.py", "+stage=fig4")])
def test_a_recipe_refuses_a_key_added_with_plus_before_any_work(tmp_path, recipe, bad):
    cmd = [sys.executable, str(ROOT / "recipes" / recipe), bad, f"out_dir={tmp_path}/out", "plan_only=true"
           if recipe == "reproduce.py" else "duration_s=1", f"hydra.run.dir={tmp_path}/hydra"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    key = bad.lstrip("+").split("=")[0]
    assert out.returncode != 0 and f"unknown top-level key(s) ['{key}']" in out.stderr, out.stderr[-2000:]
    assert not (tmp_path / "out").exists()
