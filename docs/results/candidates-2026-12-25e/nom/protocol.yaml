# Candidates of the fifteenth round (docs/learning.md item 50): paired with the shipped DPA-FTG's trials of
# docs/results/methods-2026-12-25b (the same seeds: 100 + 1000 x shape + trial).
name: nom
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 10}
methods:
  nom: runs/nom
full_method: nom
ours: nom
zero_shot_entries: [nom]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
