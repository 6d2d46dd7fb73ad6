# Every method and ablation on the same paired draws (seeds from 100): 7 trials per training shape, 2 per
# unseen shape. Baselines trained 20 epochs on /work/data6/train.zarr (the 153 demonstrations DPA-FTG's VQ-VAE
# and planner learned from); ablations made from the shipped DPA-FTG by retraining their own part only.
name: methods-2026-12-24
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}
zero_shot: {shapes: [hexagon, triangle], trials_per_shape: 2}
methods:
  DPA-FTG: dpaftg
  RDP: /work/runs/bl/rdp
  DP w/ Force: /work/runs/bl/dp_force
  DP-Vanilla: /work/runs/bl/dp
  BC: /work/runs/bl/bc
ablations:
  w/o Task Selection: /work/runs/abl/fixed_skill
  w/o Fast-Loop Force: /work/runs/abl/no_force
  w/o Weight Transfer: /work/runs/abl/no_transfer
full_method: DPA-FTG
ours: DPA-FTG
rival: RDP
zero_shot_entries: [DPA-FTG, RDP, DP w/ Force, DP-Vanilla, BC, w/o Task Selection, w/o Fast-Loop Force, w/o Weight Transfer]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
