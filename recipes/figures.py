"""One figure or table of the paper from a reproduction's runs (trained first if missing).

    python recipes/figures.py figure=fig3 preset=medium       # Figs. 3 and 7 (candidates per stage)
    python recipes/figures.py figure=fig4 preset=medium       # training curves
    python recipes/figures.py figure=table2 preset=medium     # or figure=fig5, fig6, results

Same settings as recipes/reproduce.py (conf/reproduce.yaml + preset); writes under
``out_dir/<figure folder>/`` (``results`` writes RESULTS.md from what is there).
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from oceandiv.config import CONF_DIR, check_recipe_keys
from oceandiv.experiments.pipeline import STAGES, reproduce


@hydra.main(config_path=str(CONF_DIR), config_name="figures", version_base="1.3")
def main(cfg: DictConfig) -> None:
    check_recipe_keys(cfg, "figures")
    if cfg.figure not in STAGES:
        raise ValueError(f"figure must be one of {list(STAGES)}, got {cfg.figure!r}")
    plain = OmegaConf.to_container(cfg, resolve=True)
    if any(o.lstrip("+~").split("=", 1)[0] == "stages" for o in HydraConfig.get().overrides.task):
        raise ValueError("figures.py runs the one stage named by figure=...; stages is reproduce.py's key "
                         "(python recipes/reproduce.py stages=[...])")
    plain["stages"] = [plain.pop("figure")]
    command = " ".join(["python recipes/figures.py", *HydraConfig.get().overrides.task])
    reproduce(plain, command=command)


if __name__ == "__main__":
    main()
