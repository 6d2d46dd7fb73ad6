# Thirteenth round: the twelfth round's evaluation (methods-2026-12-25b, its trial files taken as they were) with
# w/o VQ Quantization trained and run for the first time (docs/learning.md item 45).
# Seeds from 100: 7 trials per training shape; 20 per unseen shape for DPA-FTG and RDP, 10 for the others.
name: methods-2026-12-25c
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 10, entry_trials: {DPA-FTG: 20, RDP: 20}}
methods:
  DPA-FTG: dpaftg
  RDP: docs/results/methods-2026-12-25/checkpoints/rdp
  DP w/ Force: docs/results/methods-2026-12-25/checkpoints/dp_force
  DP-Vanilla: docs/results/methods-2026-12-25/checkpoints/dp
  BC: docs/results/methods-2026-12-25b/checkpoints/bc
ablations:
  w/o Task Selection: docs/results/methods-2026-12-25/checkpoints/fixed_skill
  w/o Fast-loop Force: docs/results/methods-2026-12-25b/checkpoints/no_force
  w/o Weight Transfer: docs/results/methods-2026-12-25b/checkpoints/no_transfer
  w/o VQ Quantization: docs/results/methods-2026-12-25c/checkpoints/no_vq
full_method: DPA-FTG
ours: DPA-FTG
rival: RDP
zero_shot_entries: [DPA-FTG, RDP, DP w/ Force, DP-Vanilla, BC, w/o Task Selection, w/o Fast-loop Force, w/o Weight Transfer, w/o VQ Quantization]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
