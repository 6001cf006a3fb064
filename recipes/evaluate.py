"""Evaluate a trained checkpoint: N episodes x seeds, deterministic, beside the greedy baseline.

    python recipes/evaluate.py checkpoint=outputs/<run>/checkpoints/last.pt
    python recipes/evaluate.py checkpoint=... seeds=5 episodes=2 sea_state=ves   # other sea state

Prints the metrics table (mean +- std) and writes evaluation.csv / evaluation_episodes.csv /
evaluation.json (and episode.rrd) to ``out_dir``.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from oceandiv.config import (CONF_DIR, EVAL_SEED_OFFSET, bool_setting, check_recipe_keys, float_setting,
                             group_overrides, int_setting, path_setting, refuse_multirun, resolve_device, run_seed,
                             seed_setting, set_threads)
from oceandiv.training.checkpoint import run_dir_of
from oceandiv.training.evaluation import eval_dir_name, evaluate_agent, format_table, load_trained_agent, write_table
from oceandiv.viz.recording import record_trained_episode, recording_summary


@hydra.main(config_path=str(CONF_DIR), config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    check_recipe_keys(cfg, "evaluate")
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    # checked before the checkpoint is loaded
    episodes, seeds = int_setting(cfg, "episodes", 1), int_setting(cfg, "seeds", 1)
    seed = None if cfg.seed is None else seed_setting(cfg)
    episode_s = None if cfg.episode_s is None else float_setting(cfg, "episode_s", above=0.0)
    baseline, record = bool_setting(cfg, "baseline"), bool_setting(cfg, "record")
    overrides = group_overrides(cfg)
    out = (path_setting(cfg, "out_dir") if cfg.out_dir is not None else
           run_dir_of(cfg.checkpoint, "out_dir") / eval_dir_name(cfg.checkpoint, overrides, seed, episode_s))
    agent, train_cfg = load_trained_agent(cfg.checkpoint, device=device, overrides=overrides)
    if seed is None:  # the envs train.py evaluated the run on: its evaluation.csv again
        seed = run_seed(train_cfg) + EVAL_SEED_OFFSET
    if episode_s is not None:
        train_cfg["env"] = {**train_cfg["env"], "episode_s": episode_s}
    summaries, rows = evaluate_agent(agent, train_cfg, episodes, seeds, seed=seed,
                                     baseline=baseline, device=device)
    print(f"checkpoint {cfg.checkpoint}: agent={agent.name} sea_state={train_cfg['sea_state']['name']} "
          f"controller={train_cfg['controller']['name']} seed={seed} seeds={seeds} episodes={episodes}")
    print(format_table(summaries))
    paths = write_table(summaries, rows, out, name="evaluation")
    print(f"wrote {paths['csv']} and {paths['json']}")
    if record:
        rrd = record_trained_episode(agent, train_cfg, out / "episode.rrd", seed=seed, device=device)
        print(recording_summary(rrd, train_cfg, "record"))
    return summaries


if __name__ == "__main__":
    refuse_multirun(sys.argv[1:], "evaluate.py", "every job would write out_dir's evaluation files")
    main()
