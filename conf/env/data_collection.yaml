# The multi-AUV IoUT data-collection task (paper §III-A; the model and its sources: oceandiv/envs/data_collection.py).
# Validated by oceandiv.envs.data_collection.DataCollectionConfig. SI units.
# Sea state and low-level controller come from the sea_state and controller groups.
name: data_collection
n_envs: 1            # batched envs per process (TorchRL batch_size=[n_envs])
dtype: float32       # float32 | float64
compile_physics: false  # torch.compile the 20 Hz closed-loop step (~3x faster at large batches, 9-16x at batch 1, after 22-40 s of compiling)
n_auv: 2
n_sensors: 60
area_m: 200.0
seabed_depth_m: [40.0, 60.0]
sensor_margin_m: 10.0
start_altitude_m: 10.0
start_separation_m: 20.0
rl_dt_s: 1.0         # high-level decision period (20 physics steps)
physics_dt_s: 0.05   # 20 Hz control / integration step
episode_s: 1000.0
data_rates: [4.0, 6.0, 9.0, 12.0]   # Poisson rates of the SNs (units/s), one drawn per SN
buffer_init_max: 999
buffer_capacity: 5000.0
priority_alpha: 0.05
collect_radius_m: 18.0
packet_mbit: 2.0     # Q: Mbit in a full buffer
min_collect_fill: 0.05  # collections need this buffer fraction and emptier SNs are targeted last (no re-collecting an emptied SN)
depth_step_m: 0.8    # action a0 scale
yaw_step_rad: 0.15   # action a1 scale
rpm_per_unit: 380.0  # rpm = (a2 + 3) * rpm_per_unit
collision_m: 5.0
proximity_m: 10.0
min_altitude_m: 2.0
min_depth_m: 1.0
positioning_noise_m: 0.0   # USBL-style noise (std, m) on the positions the policy sees
terminate_on_collision: false
hold_when_stopped: true    # the autopilot holds its law's integrators while an AUV's rpm command is 0 (hovering); false: as before the hold (runs saved without the key)
reward:
  approach: 0.5
  collect: 10.0
  energy: 0.002
  proximity: 1.0
  border: 1.0
  clearance: 1.0
channel:             # acoustic channel (oceandiv.physics.acoustics.AcousticChannel)
  frequency_khz: 20.0
  bandwidth_hz: 1000.0
  spreading_k: 1.5
  shipping_activity: 0.5
  wind_speed_mps: 0.0
  tx_power_w: 0.09
  snr_convention: db   # db | legacy_linear (the predecessor code's inflated rates)
