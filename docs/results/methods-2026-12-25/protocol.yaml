# DPA-FTG beside RDP, DP w/ Force and DP-Vanilla trained at their configs' full budgets and the fixed-skill
# ablation, on the same paired draws (seeds from 100): 7 trials per training shape; 20 per unseen shape for
# DPA-FTG and RDP, 10 for the others.
# Baselines trained on the 153 demonstrations of DPA-FTG's VQ-VAE and planner, collected again with the
# same commands (/work/data/train.zarr).
name: methods-2026-12-25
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
ablations:
  w/o Task Selection: docs/results/methods-2026-12-25/checkpoints/fixed_skill
full_method: DPA-FTG
ours: DPA-FTG
rival: RDP
zero_shot_entries: [DPA-FTG, RDP, DP w/ Force, DP-Vanilla, w/o Task Selection]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
