# expect: 5 rates.planner_hz must be > 0
name: x
rates:
  control_hz: 60
  planner_hz: 0
robots:
  - name: arm
    type: kuka_fri
    port: 30200
