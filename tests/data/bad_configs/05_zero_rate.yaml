# expect: 5 rates.planner_hz greater than or equal
name: x
rates:
  control_hz: 60
  planner_hz: 0
robots:
  - name: arm
    type: kuka_fri
    port: 30200
