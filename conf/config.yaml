# oceandiv top-level config. Pick groups on the command line, e.g.
#   python recipes/train.py sea_state=ves controller=pid agent=td3
defaults:
  - sea_state: es
  - controller: s_surface
  - env: data_collection
  - _self_

seed: 0
device: auto   # auto | cpu | cuda
