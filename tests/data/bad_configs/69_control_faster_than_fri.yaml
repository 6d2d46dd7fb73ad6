# expect: 8 rates.control_hz faster than robot 'chisel_arm'
# The real cell: two KUKA LBR iiwa 7 R800 on FRI, an ATI Axia80 on the chisel arm, four RealSense cameras
# (two global D415, a D415 on the chisel wrist, a D405 on the gripper wrist) and the CAN gripper.
# Addresses and serials are the lab's defaults: edit them to your cell (docs/lab-bring-up.md).
name: lab_iiwa_pair
description: RROS-style bimanual iiwa 7 cell for compliant-sheet separation.
rates:
  control_hz: 60
  planner_hz: 5
robots:
  - name: chisel_arm
    type: kuka_fri
    port: 30200
    bind_host: 0.0.0.0
    controller_host: 192.170.10.2
    fri_version: "1"
    send_period_ms: 50
    reply_loop: process          # the reply loop in its own process (docs/drivers/kuka_fri.md)
    reply_priority: 40           # SCHED_FIFO where permitted (CAP_SYS_NICE or an rtprio limit)
    # reply_cpu: 2               # pin it to an isolated core (isolcpus=2,3 on the kernel command line)
    base_pose: {xyz: [0.0, -0.45, 0.0], rpy: [0.0, 0.0, 0.0]}
    tool_frame: chisel_tip
  - name: gripper_arm
    type: kuka_fri
    port: 30201
    bind_host: 0.0.0.0
    controller_host: 192.170.10.3
    fri_version: "1"
    send_period_ms: 5
    reply_loop: process
    reply_priority: 40
    # reply_cpu: 3
    base_pose: {xyz: [0.0, 0.45, 0.0], rpy: [0.0, 0.0, 0.0]}
    tool_frame: gripper_tcp
force_sensors:
  - name: chisel_ft
    type: ati_netft
    robot: chisel_arm
    frame: ft_sensor
    host: 192.168.1.1            # the Axia80's address (factory default 192.168.1.1)
    port: 49152                  # RDT
    bind_host: 0.0.0.0           # the robot PC's interface on the sensor network
    rate_hz: 1000                # set the same RDT rate on the sensor's web page
    # calibration read from http://192.168.1.1/netftapi2.xml at connect; or a saved copy / overrides:
    # calibration_xml: configs/calibration/FT12345_netftapi2.xml
    # counts_per_force: 1000000  # counts per N
    # counts_per_torque: 1000000 # counts per N m
    stale_after: 0.01            # no record for 10 ms = stale (less than one 60 Hz control period)
    bias: software               # tare() in the driver; "device" sends the RDT bias command
    restart_after: 0.5
    connect_timeout: 1.0
cameras:
  - name: global_left
    type: realsense
    serial: "000000000001"
    product: D415
    sync_mode: master
    width: 640
    height: 480
    fps: 30
    frame_timeout: 1.0           # no frame for 1 s -> restart the pipeline (with back-off)
    global_time: true
    mount: world
    pose: {xyz: [0.6, -0.9, 0.7], rpy: [-2.2, 0.0, 0.0]}
  - name: global_right
    type: realsense
    serial: "000000000002"
    product: D415
    sync_mode: slave
    width: 640
    height: 480
    fps: 30
    mount: world
    pose: {xyz: [0.6, 0.9, 0.7], rpy: [2.2, 0.0, 3.14159]}
  - name: chisel_wrist
    type: realsense
    serial: "000000000003"
    product: D415
    sync_mode: slave
    width: 640
    height: 480
    fps: 30
    mount: chisel_arm
  - name: gripper_wrist
    type: realsense
    serial: "000000000004"
    product: D405
    width: 640
    height: 480
    fps: 30
    mount: gripper_arm
grippers:
  - name: gripper
    type: can_gripper
    robot: gripper_arm
    interface: socketcan
    channel: can0
    bitrate: 1000000
    node_id: 0
    max_width: 0.085
    calibration: {open_position: 0.0, closed_position: -8.0}   # turns at max_width and at 0 (measure!)
    heartbeat_timeout: 0.25      # ODrive heartbeat every 100 ms
    current_limit: 10.0          # A
    velocity_limit: 20.0         # turns/s
    input_mode: pos_filter
    force_per_amp: 8.0           # N of jaw force per A of Iq (calibrate with a force gauge)
    grasp_current: 3.0           # |Iq| above this = holding
    grasp_position_error: 0.003  # or: stalled 3 mm wider than commanded while closing
    connect_timeout: 1.0
    idle_on_close: false         # keep holding the part when the program ends
safety:
  backend: osqp
  velocity_fraction: 0.5
  acceleration_limit: 5.0
  position_margin: 0.08
  force_limit: 35.0
  force_abort: 60.0
  workspace:
    chisel_arm: {min: [0.2, -0.6, 0.005], max: [0.95, 0.45, 0.9]}
    gripper_arm: {min: [0.2, -0.45, 0.005], max: [0.95, 0.6, 0.9]}
  min_arm_distance: 0.12
bus:
  mode: peer
  listen: [tcp/127.0.0.1:7447]
  multicast_scouting: false
runtime:
  mode: process
  plan_timeout: 0.6
  realtime_priority: 30  # SCHED_FIFO for the 60 Hz thread where permitted; below the 1 kHz FRI reply loops (docs/runtime.md)
