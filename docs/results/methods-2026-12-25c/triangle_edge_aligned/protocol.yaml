# The built-in triangle against the same triangle with its chisel-facing edge on the training shapes' line
# (configs/workpieces/triangle_edge_aligned.yaml), the shipped DPA-FTG and the expert, paired draws.
name: triangle-edge-aligned
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, configs/workpieces/triangle_edge_aligned.yaml], trials_per_shape: 20}
methods:
  DPA-FTG: dpaftg
full_method: DPA-FTG
ours: DPA-FTG
zero_shot_entries: [DPA-FTG]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}  # the file's T_ref: the expert's mean on its draws (19.41 s), measured in the run
