"""Generate a reproduction's RESULTS.md again from its results directory (manifest.json and CSVs).

By default the report and its figures go where the reproduction's preset writes them (the
manifest's ``preset.results_md`` and ``preset.docs_dir``: e.g. docs/RESULTS_paper_es.md and
docs/figures/paper_es/ for results/paper_es); ``out`` and ``docs_dir`` send them elsewhere.

    python recipes/results.py results_dir=results/medium                 # -> RESULTS.md, figures -> docs/figures
    python recipes/results.py results_dir=results/quick out=/tmp/R.md docs_dir=null
"""

from __future__ import annotations

import sys
import json

import hydra
from omegaconf import DictConfig

from oceandiv.config import CONF_DIR, check_recipe_keys, path_setting, refuse_multirun
from oceandiv.experiments.results_md import report_targets, write_results_md

PRESET_DOCS = "preset"


@hydra.main(config_path=str(CONF_DIR), config_name="results", version_base="1.3")
def main(cfg: DictConfig) -> None:
    check_recipe_keys(cfg, "results")
    results_dir = path_setting(cfg, "results_dir")
    if cfg.out is not None:
        path_setting(cfg, "out")
    man = results_dir / "manifest.json"
    try:
        data = json.loads(man.read_text()) if man.is_file() else {}
    except (OSError, json.JSONDecodeError):
        data = {}  # write_results_md refuses it, naming the file
    preset = data.get("preset", {}) if isinstance(data, dict) else {}
    md, docs = report_targets(preset, cfg.results_dir)
    if cfg.docs_dir != PRESET_DOCS:
        docs = cfg.docs_dir
    path = write_results_md(cfg.results_dir, cfg.out or md, docs_dir=docs)
    print(f"wrote {path}")


if __name__ == "__main__":
    refuse_multirun(sys.argv[1:], "results.py", "every job would write the same report")
    main()
