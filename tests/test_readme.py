"""The README's Python examples run as written (the set-up commands are exercised by CI itself)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_exactly_two_setup_commands():
    setup = README.read_text().split("## Set up and run", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```bash\n(.*?)```", setup, flags=re.S)[0].strip().splitlines()
    assert [c.split("#")[0].strip() for c in commands] == ["make demo", "make test"]


# the one block left out is a call on an env and policy the README only names
@pytest.mark.parametrize("index", [i for i, b in enumerate(BLOCKS) if "record_episode(env, policy" not in b])
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(BLOCKS[index], f"README block {index}", "exec"), {})


@pytest.mark.parametrize("doc", ["README.md", "RESULTS.md"])
def test_every_image_the_docs_show_is_committed(doc):
    import subprocess

    root = README.parent
    text = (root / doc).read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text)
    assert images, f"{doc} shows no image"
    tracked = set(subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True,
                                 check=True).stdout.split())
    missing = [p for p in images if p not in tracked]
    assert not missing, f"{doc} links images that are not in the repository: {missing}"


REPORTS = [("RESULTS.md", "docs/figures/data"), ("docs/RESULTS_paper_es.md", "docs/figures/paper_es/data"),
           ("docs/RESULTS_paper_ves.md", "docs/figures/paper_ves/data"),
           ("docs/RESULTS_paper_ideal.md", "docs/figures/paper_ideal/data")]


@pytest.mark.parametrize("data", [d for _, d in REPORTS])
def test_committed_reports_presets_compose_as_their_manifests_recorded(data):
    """The README's `make reproduce PRESET=<name>` reruns what a committed report measured: the preset
    composes today to the settings its manifest recorded (seeds, overrides, stages), description aside.
    paper_ves once inherited paper_es's second seed while its report and description said one.
    A training override that sets a key added since to what its absence means (ABSENT_MEANS, e.g.
    env.hold_when_stopped=false) asks for the same runs, and is the only difference allowed."""
    import json

    import yaml
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from oceandiv.config import ABSENT_MEANS, CONF_DIR

    recorded = json.loads((README.parent / data / "manifest.json").read_text())["preset"]
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        now = OmegaConf.to_container(compose("reproduce", overrides=[f"preset={recorded['name']}"]).preset)

    def absent_as_before(override: str) -> bool:
        key, _, value = override.partition("=")
        return key in ABSENT_MEANS and yaml.safe_load(value) == ABSENT_MEANS[key]

    now["train_overrides"] = [o for o in now["train_overrides"] if not absent_as_before(o)]
    keys = (set(recorded) | set(now)) - {"description"}
    assert {k: now.get(k) for k in keys} == {k: recorded.get(k) for k in keys}


@pytest.mark.parametrize("report, data", REPORTS)
def test_committed_reports_are_what_their_committed_inputs_say(report, data):
    """Every table and statement of a committed report regenerates from the CSVs and manifest committed
    beside its figures (the figures themselves, and the header naming the source, aside)."""
    from oceandiv.experiments.results_md import results_markdown

    root = README.parent
    regenerated = results_markdown(root / data, root / report, docs_dir=None)

    def text_lines(md):
        return [ln for ln in md.splitlines() if ln.strip() and not ln.startswith(("![", "*Fig", "<!--"))]

    assert text_lines(regenerated) == text_lines((root / report).read_text())


@pytest.mark.parametrize("report, data", REPORTS)
def test_a_report_regenerated_from_its_committed_inputs_shows_the_committed_figures(report, data):
    """The copied inputs hold no figures: regenerated from them (`recipes/results.py results_dir=<data>`)
    the report linked the figures as missing instead of the copies beside its inputs."""
    from oceandiv.experiments.results_md import results_markdown

    root = README.parent
    regenerated = results_markdown(root / data, root / report, docs_dir=(root / data).parent)
    links = [ln for ln in regenerated.splitlines() if ln.startswith("![")]
    assert links and links == [ln for ln in (root / report).read_text().splitlines() if ln.startswith("![")]
    assert "missing.*" not in regenerated


def test_a_single_sea_section_names_the_sea_its_stage_ran_in(tmp_path):
    """A later invocation's preset (here one naming VES for Fig. 5) must not relabel the ES numbers."""
    import json
    import shutil

    from oceandiv.experiments.results_md import results_markdown

    data = tmp_path / "data"
    shutil.copytree(README.parent / "docs/figures/paper_es/data", data)
    man = json.loads((data / "manifest.json").read_text())
    man["preset"]["fig5"]["sea_state"] = "ves"
    (data / "manifest.json").write_text(json.dumps(man))
    md = results_markdown(data, tmp_path / "R.md")
    assert "## Fig. 5 — S-surface vs PID vs SMC under one policy (ES)" in md.splitlines()


# the reports committed since their runs' per-episode data is copied beside them
@pytest.mark.parametrize("data", ["docs/figures/data", "docs/figures/paper_ideal/data", "docs/figures/paper_es/data",
                                  "docs/figures/paper_ves/data"])
def test_committed_fig4_numbers_are_what_the_committed_training_curves_give(data, tmp_path):
    """Fig. 4's end-of-training means and stds (fig4_final.csv, which the report quotes) and its settling
    episodes (fig4_convergence.csv) recompute from
    the runs' committed training_curves.csv with the preset's window: nothing between a run's
    episodes and the report is lost or edited."""
    import csv
    import json

    from oceandiv.experiments.pipeline import _run_stage, stage_runs

    root = README.parent / data
    preset = json.loads((root / "manifest.json").read_text())["preset"]
    run_dirs = {spec: root / "runs" / spec.name for spec in stage_runs("fig4", preset)}
    for spec, d in run_dirs.items():
        assert (d / "training_curves.csv").is_file(), spec.name
    out = _run_stage("fig4", preset, tmp_path, run_dirs, "cpu")  # the reproduction's own Fig. 4 stage
    read = lambda p: list(csv.DictReader(open(p)))  # noqa: E731
    assert read(out["final_csv"]) == read(root / "fig4_training" / "fig4_final.csv")
    assert read(out["convergence_csv"]) == read(root / "fig4_training" / "fig4_convergence.csv")  # the settling episodes
