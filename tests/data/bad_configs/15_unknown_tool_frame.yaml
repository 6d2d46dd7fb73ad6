# expect: 6 robots[0].tool_frame no frame 'wrench_tip'
name: x
robots:
  - name: arm
    type: kuka_fri
    tool_frame: wrench_tip
