# the shipped DPA-FTG (x16) on the candidates' draws from seed 300, under the gripper arm's new workspace floor
name: candidates
seed: 300
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 1}
methods:
  x16: dpaftg
zero_shot_entries: []
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
