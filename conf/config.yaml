# oceandiv top-level config (recipes/train.py, oceandiv.config.compose_config; recipes/record.py without a checkpoint). Pick groups on the command line:
#   python recipes/train.py sea_state=ves controller=pid agent=td3
#   python recipes/train.py -m agent=diffusion_td3,td3 sea_state=es,ves seed=0,1
defaults:
  - _self_            # first, so that the groups and experiment presets below override these values
  - sea_state: es
  - controller: s_surface
  - env: data_collection
  - agent: diffusion_td3
  - logger: csv
  - collector: local   # local (in-process) | process (worker processes) | ray (Ray workers; needs the distributed extra)
  - experiment: null

threads: 1          # torch intra-op threads (0: torch default); 1 is fastest for these small ops
seed: 0
device: auto        # auto | cpu | cuda
resume: null        # path to a checkpoint (<run_dir>/checkpoints/last.pt) to continue that run
run_dir: ${hydra:runtime.output_dir}

train:
  episodes: 300           # the paper's protocol: 300 episodes of 1000 s
  steps_per_batch: 10     # env steps per collector batch (frames = env.n_envs x this)
  warmup_frames: 1000     # frames collected before learning starts (replay seeding, Algorithm 1)
  updates_per_step: 1.0   # gradient updates per collected frame
  buffer_size: 300000
  checkpoint_every: 10    # episodes
  checkpoint_buffer: true
  progress: true

eval:
  episodes: 1             # evaluation episodes per seed after training (0: skip)
  seeds: 2
  record: true            # after evaluation, record one more deterministic episode (the first evaluation env's task) to a rerun .rrd

record:                   # rerun recordings during training (oceandiv.viz.recording.TrainingRecorder)
  every: 0                # every N training episodes, one deterministic episode -> <run_dir>/recordings/episode_<NNNNN>.rrd (zero-padded); 0: off (no hook at all)
  steps: null             # steps per recording (null: a full episode)
  seed: 20000             # seed of the recording env

hydra:
  run:
    # a resume=... writes its Hydra files to <run>/resumes/<time> (oceandiv.config._hydra_run_dir)
    dir: ${oceandiv_run_dir:${resume},outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${agent.name}_${sea_state.name}_${controller.name}_s${seed},${now:%Y-%m-%d_%H-%M-%S}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${agent.name}_${sea_state.name}_${controller.name}_s${seed}
