# Extreme sea (ES): WMO sea state 7 'high' (Hs 6-9 m, WMO-No. 306 code table 3700).
# The paper gives no numbers for ES; these are ours (model and sources: oceandiv/physics/ocean.py).
# Units: m, s, rad, m/s, 1/s. Validated by oceandiv.physics.ocean.SeaState.
name: es
hs_m: 7.5
tp_s: 12.0
gamma: 3.3
wave_direction_rad: 0.0
spreading_s: 1.0
n_components: 32
omega_min_factor: 0.5
omega_max_factor: 3.0
current_mean_mps: 0.3
current_std_mps: 0.1
current_max_mps: 0.6
current_mu: 0.01
current_direction_rad: 0.7853981633974483
current_direction_std_rad: 0.2
current_vertical_max_mps: 0.03
