# expect: 4 robots[0] does not match any of the expected tags
name: x
robots:
  - name: arm
    type: ur5e_rtde
