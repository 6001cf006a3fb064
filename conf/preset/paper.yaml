# The paper's protocol (§III-A/B, Table I): 300 episodes of 1000 s per run, one env, 50-step DDPM
# decisions, 1 update per frame; 3 training seeds. About 10 h per diffusion-TD3 run on this 2-core
# CPU (BENCHMARKS.md; about 3 h with env.n_envs=16 added to train_overrides), 30 runs: days.
# train_jobs=N trains N runs at a time, one process and core each.
# Disk: each checkpoint holds the 300,000-frame replay buffer (about 1.4 GB, 30 runs about 42 GB);
# adding train.checkpoint_buffer=false to train_overrides keeps them small, but an interrupted run
# then resumes with an empty buffer instead of exactly.
name: paper
description: the paper's budget (300 episodes x 1000 s per run, 3 seeds)
seeds: [0, 1, 2]
train_overrides: [experiment=paper, train.progress=false]   # Hydra overrides of conf/config.yaml for every run
agent_overrides: {}                                         # extra overrides per agent name
agents: [diffusion_td3, td3]     # Fig. 4
sea_states: [ideal, es, ves]     # Fig. 4
controller: s_surface            # the controller of the Fig. 3-6 runs
eval:
  seed: 10000                    # evaluation env seeds start here (training seeds are preset.seeds)
  episode_s: null                # null: the trained episode length
fig3:
  sea_state: es
  start_steps: 100               # decisions of the trained policy before the shared state
  steps: 60                      # decisions each candidate is executed for (1 s each)
  stages: [0.0, 0.5, 1.0]        # fractions of the denoising steps (or step indices)
  stage_output: x                # x: the sample after that step | x0: its clean prediction
fig4:
  window: 10                     # smoothing (episodes) of the plotted curves
  final_frac: 0.1                # "end of training" = the last 10 % of episodes
fig5:
  sea_state: es
  controllers: [s_surface, pid, smc]
  seeds: 3                       # evaluation envs
  episodes: 1
fig6:
  sea_state: es
  n_starts: 3                    # shared start states (one full episode per strategy each)
table2:
  sea_states: [es, ves]
  controllers: [s_surface, pid, smc]
  policy: per_controller         # per_controller: diffusion_td3 trained with each controller | shared: the
                                 #   preset.controller policy of each sea, autopilot swapped at evaluation
  seeds: 5                       # evaluation envs per trained policy
  episodes: 2
results_md: RESULTS.md           # written by the results stage
docs_dir: docs/figures           # figures copied here (results/ is git-ignored, also as docs/results/)
