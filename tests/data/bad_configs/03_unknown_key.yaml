# expect: 3 colour unknown key
name: x
colour: blue
robots:
  - name: arm
    type: kuka_fri
    port: 30200
