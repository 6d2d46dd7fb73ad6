# expect: 5 robots[0].initial_q[1] outside the joint limits
name: x
robots:
  - {name: arm, type: kuka_fri,
     initial_q: [0.0, 2.5, 0.0, 0.0, 0.0, 0.0, 0.0]}
