# Sliding-mode controller s = e_dot + lam e with a switching term (chattering is measured).
# Every gain is a [yaw, depth] pair; validated by oceandiv.control. dt comes from env.physics_dt_s.
name: smc
lam: [2.0, 1.0]
k_eq: [0.5, 0.5]
k_sw: [0.1, 0.1]
lam_i: [0.0, 0.0]
integral_limit: [0.05, 0.05]
switching: sign
phi: [0.05, 0.05]
