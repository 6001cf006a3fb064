"""Record one episode of a trained agent (or the greedy baseline) as a rerun .rrd file.

    python recipes/record.py checkpoint=outputs/<run>/checkpoints/last.pt out=runs/episode.rrd
    python recipes/record.py checkpoint=... candidates_at=60 candidate_steps=30   # + candidates per denoising stage
    python recipes/record.py checkpoint=... sea_state=ves controller=pid           # other conditions
    python recipes/record.py sea_state=es out=runs/greedy.rrd                      # greedy baseline

Then: ``rerun runs/episode.rrd``; ``runs/episode.png`` beside it is a still drawn from the recording. Recording during training: ``recipes/train.py record.every=N``.
"""

from __future__ import annotations

import sys
import hydra
from omegaconf import DictConfig, ListConfig

from oceandiv.config import (CONF_DIR, check_recipe_keys, bool_setting, compose_config, float_setting,
                             group_overrides, int_setting, path_setting, refuse_multirun, resolve_device,
                             seed_setting, set_threads)
from oceandiv.envs.baselines import GreedyPolicy
from oceandiv.experiments.candidates import STAGE_OUTPUTS, stage_steps
from oceandiv.training.builders import make_env, make_transformed_env
from oceandiv.training.evaluation import load_trained_agent
from oceandiv.viz.recording import RECORDED_ENV, record_agent_episode
from oceandiv.viz.rrd_figure import plot_recording


@hydra.main(config_path=str(CONF_DIR), config_name="record", version_base="1.3")
def main(cfg: DictConfig) -> None:
    check_recipe_keys(cfg, "record")
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    # checked before the checkpoint is loaded (the stages against its denoising steps, right after)
    seed, candidate_steps = seed_setting(cfg), int_setting(cfg, "candidate_steps", 1)
    out = path_setting(cfg, "out")
    steps = None if cfg.steps is None else int_setting(cfg, "steps", 1)  # 0 would record nothing
    png = bool_setting(cfg, "png")
    candidates_at = None if cfg.candidates_at is None else int_setting(cfg, "candidates_at", 0)
    episode_s = None if cfg.episode_s is None else float_setting(cfg, "episode_s", above=0.0)
    if not isinstance(cfg.stages, (list, ListConfig)):
        raise ValueError(f"stages must be a list of denoising stages (fractions in [0, 1] or step indices), got "
                         f"{cfg.stages!r}")
    stages = list(cfg.stages)
    if cfg.stage_output not in STAGE_OUTPUTS:
        raise ValueError(f"stage_output must be one of {list(STAGE_OUTPUTS)}, got {cfg.stage_output!r}")
    groups = group_overrides(cfg)
    if cfg.checkpoint:
        agent, run_cfg = load_trained_agent(cfg.checkpoint, device=device, overrides=groups)
        if candidates_at is not None and agent.diffusion_actor is None:
            raise ValueError(f"candidates_at needs a diffusion_td3 checkpoint; checkpoint={cfg.checkpoint} is a "
                             f"{agent.name} run")
        if candidates_at is not None:  # before the episode: a bad entry would surface at step candidates_at
            stage_steps(stages, agent.diffusion_actor.n_steps)
    else:
        agent, run_cfg = None, {**compose_config(), **groups}
        if candidates_at is not None:
            raise ValueError("candidates_at needs a diffusion_td3 checkpoint (checkpoint=...)")
    if run_cfg["env"]["name"] != RECORDED_ENV:
        raise ValueError(f"recordings are of the data-collection task (env.name={RECORDED_ENV}); "
                         + (f"the checkpoint's run has env.name={run_cfg['env']['name']}" if cfg.checkpoint
                            else f"got env={run_cfg['env']['name']}"))
    if episode_s is not None:
        run_cfg["env"] = {**run_cfg["env"], "episode_s": episode_s}
    base = make_env(run_cfg, n_envs=1, seed=seed, device=device)
    if agent is None:
        env, policy = base, GreedyPolicy(base.cfg)
    else:
        env, policy = make_transformed_env(base, int(run_cfg["agent"]["history_length"])), agent.eval_policy
        if agent.diffusion_actor is not None:  # the proposals from the env's seed, as eval.record's recordings
            agent.diffusion_actor.manual_seed(seed)
    path = record_agent_episode(env, policy, out, steps=steps, agent=agent, cfg=run_cfg,
                                candidates_at=candidates_at, candidate_steps=candidate_steps,
                                stages=stages, stage_output=cfg.stage_output, device=device)
    who = "greedy baseline" if agent is None else f"agent={agent.name}"
    print(f"recording: {path}  (open with: rerun {path}); {who} sea_state={run_cfg['sea_state']['name']} "
          f"controller={run_cfg['controller']['name']}")
    if png:
        print(f"picture: {plot_recording(path)}")


if __name__ == "__main__":
    refuse_multirun(sys.argv[1:], "record.py", "every job would write the same out recording")
    main()
