# expect: 8 robots[1].name duplicate device name
name: x
robots:
  - name: arm
    type: kuka_fri
    port: 30200
  - type: kuka_fri
    name: arm
    port: 30201
