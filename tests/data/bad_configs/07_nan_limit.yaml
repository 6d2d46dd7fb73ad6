# expect: 4 safety.force_limit finite number
name: x
safety:
  force_limit: .nan
robots:
  - name: arm
    type: kuka_fri
    port: 30200
