# The simulated chisel arm with a clamp on the table that the chisel must never touch.
name: clamp_cell
rates: {control_hz: 60, planner_hz: 5}
simulation: {physics_hz: 1020}
robots:
  - name: chisel_arm
    type: pybullet
    base_pose: {xyz: [0.0, -0.45, 0.0], rpy: [0.0, 0.0, 0.0]}
    tool_frame: chisel_tip
    initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]
force_sensors:
  - {name: chisel_ft, type: pybullet, robot: chisel_arm, frame: ft_sensor, rate_hz: 1020}
safety:
  velocity_fraction: 0.8
  acceleration_limit: 10.0
  workspace:
    chisel_arm: {min: [0.2, -0.6, 0.005], max: [0.95, 0.45, 0.9]}
  limits:
    - type: keep_out_box          # registered by the clamp_keepout package (pyproject.toml)
      robot: chisel_arm
      min: [0.60, -0.36, 0.0]     # the clamp, world frame (m)
      max: [0.70, -0.26, 0.15]
      clearance: 0.02             # the chisel tip stays 2 cm outside it
