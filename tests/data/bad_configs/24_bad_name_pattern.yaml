# expect: 4 robots[0].name should match pattern
name: x
robots:
  - name: 9arm
    type: kuka_fri
