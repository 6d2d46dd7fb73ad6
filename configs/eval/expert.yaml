# The scripted expert alone under the paper's protocol: a check of the simulated task and of `dpaftg eval`.
#   dpaftg eval --protocol configs/eval/expert.yaml --out runs/eval_expert [--quick]
name: expert
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 10}
methods:
  Expert: expert
reference_policy: expert
quick: {in_distribution: [square], zero_shot: [hexagon], trials_per_shape: 1, max_duration: 8.0}
