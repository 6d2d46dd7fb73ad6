# expect: 5 safety.workspace.arm min
name: x
safety:
  workspace:
    arm: {min: [0, 0, 0], max: [1, -1, 1]}
robots:
  - name: arm
    type: kuka_fri
    port: 30200
