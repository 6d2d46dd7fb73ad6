name: candidates
seed: 500
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
methods:
  p16: /work/runs/p16
full_method: p16
ours: p16
rival: p16
zero_shot_entries: [p16]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
