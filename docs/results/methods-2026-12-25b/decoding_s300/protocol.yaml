# the shipped DPA-FTG as it is (x16) and with its gripper width the narrowest of the newest 6 predicted (m6),
# twelfth round, draws from seed 300, with the sheet's own mass restored once free
name: candidates
seed: 300
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
# run when the default was 1 (x16 had no option then): x16 needs grip_min_ticks 1 now to run again as it did
policy_options: {x16: {grip_min_ticks: 1}, m6: {grip_min_ticks: 6}}
methods:
  x16: dpaftg
  m6: dpaftg
zero_shot_entries: []
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
