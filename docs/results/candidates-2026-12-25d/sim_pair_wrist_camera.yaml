# configs/cells/sim_pair.yaml with the chisel wrist camera of docs/learning.md item 48 (not adopted)
# The simulated bimanual cell: two iiwa 7 in a PyBullet world, chisel + F/T sensor on one, gripper on the
# other, four cameras, the magnet-bond workpiece between them. Validate with: dpaftg check-config THIS_FILE
name: sim_pair
description: Simulated DPA-FTG cell (PyBullet) mirroring the lab's iiwa pair.
rates:
  control_hz: 60
  planner_hz: 5
simulation:
  physics_hz: 1020  # 17 substeps per 60 Hz tick: >= 1 kHz physics and F/T samples (docs/simulation.md)
  solver_iterations: 20  # the bonds are applied forces, no solver rows: 60 only made contacts dearer
  gui: false
  seed: 0
  workpiece: square
robots:
  - name: chisel_arm
    type: pybullet
    base_pose: {xyz: [0.0, -0.45, 0.0], rpy: [0.0, 0.0, 0.0]}
    tool_frame: chisel_tip
    initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]
  - name: gripper_arm
    type: pybullet
    base_pose: {xyz: [0.0, 0.45, 0.0], rpy: [0.0, 0.0, 0.0]}
    tool_frame: gripper_tcp
    initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]
force_sensors:
  - name: chisel_ft
    type: pybullet
    robot: chisel_arm
    frame: ft_sensor
    rate_hz: 1020  # one sample per physics step
    noise_std: 0.05
cameras:
  # The global pair looks at the workpiece from the front corners, low enough that a released edge's lift
  # shows and clear of both arms (the planner must see which edges have let go); the chisel's wrist camera
  # looks at the blade and the edge under it. Poses: eye and look-at point turned into URDF rpy, camera z
  # forward, y down.
  - name: global_left
    type: pybullet
    mount: world
    pose: {xyz: [1.0, -0.35, 0.35], rpy: [-1.9596, 0.0, 0.9601]}
    fov_deg: 25
  - name: global_right
    type: pybullet
    mount: world
    pose: {xyz: [1.0, 0.35, 0.4], rpy: [-2.0277, -0.0, 2.1815]}
    fov_deg: 25
  - name: chisel_wrist
    type: pybullet
    mount: chisel_arm
    pose: {xyz: [0.037, 0.0, 0.022], rpy: [0.475, 0.0, 1.5739]}
    fov_deg: 40
  - name: gripper_wrist
    type: pybullet
    mount: gripper_arm
    pose: {xyz: [0.0, 0.07, 0.05], rpy: [0.0, 0.0, 0.0]}
grippers:
  - name: gripper
    type: pybullet
    robot: gripper_arm
    max_width: 0.085
safety:
  backend: osqp
  velocity_fraction: 0.8
  acceleration_limit: 10.0
  position_margin: 0.05
  force_limit: 35.0
  force_abort: 60.0
  workspace:
    chisel_arm: {min: [0.2, -0.6, 0.005], max: [0.95, 0.45, 0.9]}
    # The gripper arm has no force sensor: its floor is what keeps it off the workpiece. Substrate top 0.1 m,
    # the resting sheet's top 0.1035, the finger tips 10 mm below the TCP: at 0.114 they stay above the
    # sheet, and the expert's lowest grasp (0.1158) never meets the barrier. At 0.005 learned policies drove
    # the gripper into the workpiece until its arm lagged its command (tracking aborts).
    gripper_arm: {min: [0.2, -0.45, 0.114], max: [0.95, 0.6, 0.9]}
  min_arm_distance: 0.10
bus:
  mode: peer
  listen: [tcp/127.0.0.1:0]
  multicast_scouting: false
runtime:
  mode: lockstep
  plan_timeout: 0.6
  realtime_priority: 30  # SCHED_FIFO for the 60 Hz thread where permitted; below the 1 kHz FRI reply loops (docs/runtime.md)
