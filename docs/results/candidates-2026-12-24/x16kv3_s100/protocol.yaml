name: candidates
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
policy_options: {x16: {keep_votes: 3}}
methods:
  x16: /work/runs/x16
full_method: x16
ours: x16
rival: x16
zero_shot_entries: [x16]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
