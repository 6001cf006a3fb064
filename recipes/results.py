"""Generate RESULTS.md from a reproduction's results directory (its manifest.json and CSVs).

    python recipes/results.py results_dir=results/medium                 # -> RESULTS.md, figures -> docs/figures
    python recipes/results.py results_dir=results/quick out=/tmp/R.md docs_dir=null
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from oceandiv.config import CONF_DIR
from oceandiv.experiments.results_md import write_results_md


@hydra.main(config_path=str(CONF_DIR), config_name="results", version_base="1.3")
def main(cfg: DictConfig) -> None:
    path = write_results_md(cfg.results_dir, cfg.out, docs_dir=cfg.docs_dir)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
