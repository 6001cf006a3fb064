"""The paper's experiments (Ocean Diviner §III-B): one module per figure or table.

- :mod:`~oceandiv.experiments.runs`: the training runs a reproduction needs (compose, train or skip, resume).
- :mod:`~oceandiv.experiments.rollouts`: several envs started from one shared state, trajectory logs.
- :mod:`~oceandiv.experiments.candidates`: policies that execute a chosen diffusion candidate
  (a denoising stage, or a rank of the critic's ordering) instead of the critic's choice.
- :mod:`~oceandiv.experiments.fig3_candidates` (Figs. 3 and 7), :mod:`~oceandiv.experiments.fig4_training`,
  :mod:`~oceandiv.experiments.fig5_controllers`, :mod:`~oceandiv.experiments.fig6_selection`,
  :mod:`~oceandiv.experiments.table2`: each computes its numbers, writes them as CSV, and plots them
  (PNG + PDF) with :mod:`oceandiv.viz.plots`.
- :mod:`~oceandiv.experiments.paper`: the values the paper reports (for comparison, never asserted).
- :mod:`~oceandiv.experiments.pipeline`: ``make reproduce`` (presets quick / medium / paper);
  :mod:`~oceandiv.experiments.results_md`: RESULTS.md from the results CSVs.
"""
