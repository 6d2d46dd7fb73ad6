name: s16_barrier15
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
methods:
  s16: /work/runs/s16
full_method: s16
ours: s16
rival: s16
zero_shot_entries: [s16]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
cell: docs/results/candidates-2026-12-24/g16_barrier15/cell.yaml
