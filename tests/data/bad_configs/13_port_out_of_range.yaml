# expect: 6 robots[0].port less than or equal to 65535
name: x
robots:
  - name: arm
    type: kuka_fri
    port: 70000
