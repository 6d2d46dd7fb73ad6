# expect: 6 name duplicate key
name: x
robots:
  - name: arm
    type: kuka_fri
name: y
