# expect: 4 rates.control_hz greater than or equal
name: x
rates:
  control_hz: -60
robots:
  - name: arm
    type: kuka_fri
    port: 30200
