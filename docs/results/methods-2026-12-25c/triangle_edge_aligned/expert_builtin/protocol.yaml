# The scripted expert on the built-in triangle and the hexagon, the main table's zero-shot draws (seeds 3100-3119,
# 4100-4119), as the reference beside the edge-aligned triangle (../).
name: triangle-builtin-expert
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 1}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 20}
methods:
  Expert: expert
full_method: Expert
ours: Expert
zero_shot_entries: [Expert]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0, triangle_edge_aligned: 16.0}
