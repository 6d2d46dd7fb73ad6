# expect: 3 safety force_limit
name: x
safety: {force_limit: 80, force_abort: 60}
robots:
  - name: arm
    type: kuka_fri
    port: 30200
