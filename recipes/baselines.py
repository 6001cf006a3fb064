"""Evaluate the scripted baseline policies (greedy steer-to-target, random) on the IoUT task.

    python recipes/baselines.py                                  # es sea, 2 seeds x 1 episode
    python recipes/baselines.py sea_state=ideal seeds=4 episodes=2 env.episode_s=300

Prints the metrics table (mean +- std over seeds x episodes) and writes CSV + JSON to ``out_dir``.
"""

from __future__ import annotations

import sys
import hydra
from omegaconf import DictConfig

from oceandiv.config import (CONF_DIR, check_recipe_keys, int_setting, names_setting, path_setting, refuse_multirun,
                             seed_setting, set_threads)
from oceandiv.envs.baselines import make_baseline
from oceandiv.training.builders import make_env
from oceandiv.training.evaluation import format_table, run_episodes, summarize, write_table


@hydra.main(config_path=str(CONF_DIR), config_name="baselines", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    check_recipe_keys(cfg, "baselines")
    set_threads(cfg.threads)
    seeds, episodes, seed = int_setting(cfg, "seeds", 1), int_setting(cfg, "episodes", 1), seed_setting(cfg)
    policies, out_dir = names_setting(cfg, "policies"), path_setting(cfg, "out_dir")
    if not policies:
        raise ValueError("policies must name at least one baseline (greedy, random), got []")
    if cfg.env.name != "data_collection":
        raise ValueError(f"the scripted baselines drive the data-collection task (env=data_collection), got "
                         f"env={cfg.env.name}")
    if cfg.env.n_envs != seeds:
        raise ValueError(f"env.n_envs={cfg.env.n_envs} is not used here: the batch is one env per seed, "
                         f"seeds={seeds}; set seeds instead")
    env = make_env(cfg, n_envs=seeds)
    rows, summaries = {}, {}
    for name in policies:
        policy = make_baseline(str(name), env.cfg, seed=seed)
        rows[name] = run_episodes(env, policy, episodes, seed=seed)
        summaries[name] = summarize(rows[name])
    print(f"sea_state={env.sea.name} controller={cfg.controller.name} seeds={seeds} episodes={episodes} "
          f"episode_s={env.cfg.episode_s:g}")
    print(format_table(summaries))
    paths = write_table(summaries, rows, out_dir, name="baselines")
    print(f"wrote {paths['csv']} and {paths['json']}")
    return summaries


if __name__ == "__main__":
    refuse_multirun(sys.argv[1:], "baselines.py", "every job would write out_dir's baselines table")
    main()
