# Twelfth round: the shipped DPA-FTG with its gripper decoded over 6 ticks (motion.grip_min_ticks, now the
# default) and the sheet's own mass restored once free, beside the baselines of the eleventh round (their
# checkpoints and trials unchanged: none of their trials released a bond, and neither change acts before the
# last bond lets go), BC trained again as in the tenth round (a control row every 11, 20 epochs), and the
# three pi_motion / planner ablations made from the shipped DPA-FTG.
# Seeds from 100: 7 trials per training shape; 20 per unseen shape for DPA-FTG and RDP, 10 for the others.
name: methods-2026-12-25b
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
full_method: DPA-FTG
ours: DPA-FTG
rival: RDP
zero_shot_entries: [DPA-FTG, RDP, DP w/ Force, DP-Vanilla, BC, w/o Task Selection, w/o Fast-loop Force, w/o Weight Transfer]
reference_times: {square: 18.4, circle: 15.4, octagon: 15.0, hexagon: 16.0, triangle: 16.0}
