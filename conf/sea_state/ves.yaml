# Very extreme sea (VES): WMO sea state 8 'very high' (Hs 9-14 m, WMO-No. 306 code table 3700).
# The paper gives no numbers for VES; these are ours (model and sources: oceandiv/physics/ocean.py).
# Units: m, s, rad, m/s, 1/s. Validated by oceandiv.physics.ocean.SeaState.
name: ves
hs_m: 11.5
tp_s: 15.0
gamma: 3.3
wave_direction_rad: 0.0
spreading_s: 1.0
n_components: 32
omega_min_factor: 0.5
omega_max_factor: 3.0
current_mean_mps: 0.6
current_std_mps: 0.2
current_max_mps: 1.2
current_mu: 0.01
current_direction_rad: 0.7853981633974483
current_direction_std_rad: 0.3
current_vertical_max_mps: 0.06
