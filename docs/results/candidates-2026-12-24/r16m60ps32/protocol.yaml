name: candidates
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
methods:
  r16m60ps32: /work/runs/r16m60
policy_options:
  r16m60ps32: {plan_samples: 32}
full_method: r16m60ps32
ours: r16m60ps32
rival: r16m60ps32
zero_shot_entries: [r16m60ps32]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
