# expect: 2 name required key missing
robots:
  - name: arm
    type: kuka_fri
    port: 30200
