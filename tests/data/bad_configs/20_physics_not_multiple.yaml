# expect: 4 simulation.physics_hz whole multiple of control_hz
name: x
simulation:
  physics_hz: 1000
  seed: 1
rates: {control_hz: 60, planner_hz: 5}
robots:
  - name: arm
    type: pybullet
