# Ideal sea: still water, no current, no waves (the paper's 'ideal' condition).
# Units: m, s, rad, m/s, 1/s. Validated by oceandiv.physics.ocean.SeaState.
name: ideal
hs_m: 0.0
tp_s: 0.0
gamma: 3.3
wave_direction_rad: 0.0
spreading_s: 1.0
n_components: 32
omega_min_factor: 0.5
omega_max_factor: 3.0
current_mean_mps: 0.0
current_std_mps: 0.0
current_max_mps: 0.0
current_mu: 0.01
current_direction_rad: 0.0
current_direction_std_rad: 0.0
current_vertical_max_mps: 0.0
