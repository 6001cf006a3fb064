# One stage of the reproduction (recipes/figures.py): conf/reproduce.yaml plus the stage to run.
defaults:
  - reproduce
  - _self_

figure: ???   # fig3 | fig4 | fig5 | fig6 | table2 | results
