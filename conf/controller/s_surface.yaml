# S-surface controller (paper eq. 8; Table I gains: yaw (2, 1), depth (1, 1)).
# Every gain is a [yaw, depth] pair; validated by oceandiv.control. dt comes from env.physics_dt_s.
name: s_surface
zeta1: [2.0, 1.0]
zeta2: [1.0, 1.0]
disturbance: integral
du_gain: [0.05, 0.05]
du_band: [0.0873, 1.0]
du_limit: [0.2, 0.2]
du_tau_s: 60.0
