# expect: 5 rates.planner_hz must divide control_hz
name: x
rates:
  control_hz: 60
  planner_hz: 7
robots:
  - name: arm
    type: kuka_fri
    port: 30200
