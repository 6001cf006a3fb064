"""Train diffusion-augmented TD3 (or plain TD3) on the IoUT data-collection task.

    python recipes/train.py                                   # diffusion_td3, es sea, S-surface
    python recipes/train.py agent=td3 sea_state=ves controller=pid
    python recipes/train.py experiment=demo                   # the few-minute demo (make demo)
    python recipes/train.py resume=outputs/<run>/checkpoints/last.pt   # continue that run, with its config
    python recipes/train.py resume=outputs/<run>/checkpoints/last.pt train.episodes=600  # ... and extend it
    python recipes/train.py -m agent=diffusion_td3,td3 sea_state=es,ves seed=0,1
    python recipes/train.py record.every=50                   # + a rerun recording every 50 episodes

Writes under the Hydra run dir: CSV logs, checkpoints/last.pt, training_curves.png/.csv, and after
training an evaluation table (CSV + JSON, compared with the greedy baseline) and a rerun recording
of one more deterministic episode on the first evaluation env's task (episode.rrd).
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from oceandiv.config import CONF_DIR, EVAL_SEED_OFFSET, refuse_a_sweep_of_one_resume
from oceandiv.experiments.io import write_csv
from oceandiv.training.checkpoint import run_dir_of
from oceandiv.training.distributed import check_launcher
from oceandiv.training.evaluation import evaluate_agent, format_table, write_table
from oceandiv.training.loop import Trainer, resume_config
from oceandiv.viz.plots import plot_training_curves
from oceandiv.viz.recording import TrainingRecorder, record_trained_episode, recording_summary


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    plain = OmegaConf.to_container(cfg, resolve=True)
    plain.pop("hydra", None)
    if cfg.resume:
        # resume=<run>/checkpoints/last.pt continues that run in its own directory, with its own config;
        # the command line may only change what does not alter the run (train.episodes, logger, ...)
        run_dir = run_dir_of(cfg.resume)
        plain = resume_config(cfg.resume, plain, HydraConfig.get().overrides.task)
    else:
        run_dir = Path(cfg.run_dir)
    trainer = Trainer(plain, run_dir)
    if cfg.resume:
        trainer.load(cfg.resume)
    progress = trainer.run(on_episode=TrainingRecorder.from_config(trainer))  # record.every=N: .rrd every N episodes
    rows = progress.episode_rows
    write_csv(rows, run_dir / "training_curves.csv")  # every row's columns: a resumed run's old rows may lack one
    # the data-collection task's metrics; an env without them (env=tracking) shows its return
    metrics = [m for m in ("sdr_mbps", "ssn", "ec_w") if m in rows[-1]] or ["return"]
    curves = {trainer.agent.name: {m: [[r[m] for r in rows]] for m in metrics}}
    png = plot_training_curves(curves, run_dir / "training_curves.png", metrics=metrics,
                               title=f"{trainer.agent.name}, {plain['sea_state']['name']} sea, "
                                     f"{plain['controller']['name']}")
    print(f"trained {progress.episodes} episodes ({progress.frames} frames, {progress.updates} updates); "
          f"curves: {png}")
    score = rows[-1][metrics[0]]
    ev, seed = trainer.eval_settings, int(plain["seed"]) + EVAL_SEED_OFFSET
    if ev.episodes > 0:
        summaries, ev_rows = evaluate_agent(trainer.agent, plain, ev.episodes, ev.seeds, seed=seed,
                                            device=trainer.device)
        print(format_table(summaries))
        paths = write_table(summaries, ev_rows, run_dir, name="evaluation")
        print(f"evaluation: {paths['csv']}")
        score = summaries[trainer.agent.name][metrics[0]]["mean"]
    if ev.record:
        rrd = record_trained_episode(trainer.agent, plain, run_dir / "episode.rrd", seed=seed, device=trainer.device)
        print(recording_summary(rrd, plain, "eval.record"))
    return float(score)


if __name__ == "__main__":
    check_launcher(sys.argv[1:])
    refuse_a_sweep_of_one_resume(sys.argv[1:])
    main()
