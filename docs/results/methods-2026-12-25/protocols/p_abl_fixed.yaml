name: methods-2026-12-25
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 10}
methods:
  DPA-FTG: dpaftg
ablations:
  w/o Task Selection: docs/results/methods-2026-12-25/checkpoints/fixed_skill
zero_shot_entries: [DPA-FTG, w/o Task Selection]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
