# Single-AUV yaw/depth reference tracking (oceandiv.envs.tracking): a small task for agent checks.
# Validated by oceandiv.envs.tracking.TrackingConfig. SI units.
name: tracking
n_envs: 4
dtype: float32
episode_steps: 60
segment_s: 30.0        # the desired heading/depth jump every segment_s
rl_dt_s: 1.0
physics_dt_s: 0.05
rpm: 1140.0
yaw_step_rad: 0.3
depth_step_m: 2.0
depth_range_m: [10.0, 40.0]
depth_scale_m: 20.0
water_depth_m: 60.0
