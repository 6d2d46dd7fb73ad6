# expect: 4 rates.control_hz must be > 0
name: x
rates:
  control_hz: -60
robots:
  - name: arm
    type: kuka_fri
    port: 30200
