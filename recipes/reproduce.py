"""Reproduce the paper's Figs. 3-7 and Table II (what ``make reproduce`` runs).

    python recipes/reproduce.py                         # preset=paper (the paper's budget)
    python recipes/reproduce.py preset=medium           # about 60-90 min on one core
    python recipes/reproduce.py preset=quick            # the pipeline in minutes (tests)
    python recipes/reproduce.py preset=medium stages=[fig4,results]   # some stages only
    python recipes/reproduce.py preset=medium preset.seeds=[0,1,2] out_dir=results/medium3

Trains the runs the stages need (finished ones are skipped, interrupted ones resumed), writes each
figure as PNG + PDF with its CSVs under ``out_dir`` and generates RESULTS.md from them.
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from oceandiv.config import CONF_DIR, check_recipe_keys
from oceandiv.experiments.pipeline import reproduce


@hydra.main(config_path=str(CONF_DIR), config_name="reproduce", version_base="1.3")
def main(cfg: DictConfig) -> None:
    check_recipe_keys(cfg, "reproduce")
    command = " ".join(["python recipes/reproduce.py", *HydraConfig.get().overrides.task])
    reproduce(OmegaConf.to_container(cfg, resolve=True), command=command)


if __name__ == "__main__":
    main()
