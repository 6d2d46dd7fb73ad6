# Candidates of the fourteenth round (docs/learning.md items 47-49): paired with the shipped DPA-FTG's trials of
# docs/results/methods-2026-12-25b (the same seeds: 100 + 1000 x shape + trial).
name: exeft
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 10}
methods:
  exeft: runs/exeft
full_method: exeft
ours: exeft
zero_shot_entries: [exeft]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
