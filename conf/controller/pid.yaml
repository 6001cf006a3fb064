# PID with anti-windup (integral clamp), per channel (yaw, depth).
# Every gain is a [yaw, depth] pair; validated by oceandiv.control. dt comes from env.physics_dt_s.
name: pid
kp: [1.0, 0.5]
ki: [0.02, 0.02]
kd: [0.5, 0.5]
integral_limit: [0.1, 0.1]
