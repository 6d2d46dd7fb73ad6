# expect: 4 rates.control_hz valid number
name: x
rates:
  control_hz: fast
robots:
  - name: arm
    type: kuka_fri
    port: 30200
