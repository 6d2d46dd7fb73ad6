# The paper's evaluation protocol (Sec. "Performance Comparison" .. "Failure Mode Analysis") in simulation:
#   dpaftg eval --cell configs/cells/sim_pair.yaml --protocol configs/eval/paper.yaml --out runs/eval
# Entries: name -> checkpoint directory (from `dpaftg train`) or a registered policy name ("expert").
name: paper
seed: 100                       # trial seed = seed + 1000 * shape index + trial (the same draws for every entry)
max_duration: 40.0              # simulated seconds; a trial still running then is "incomplete" (quality 0)
planner_latency: 0.1            # s from observation to visible plan, the same for every method (deterministic);
                                # null: the cell's runtime.planner_latency, else each plan's measured wall time
# The paper ran 5 trials per shape; issue 11 asks for more, so that the Wilson 95 % intervals can separate the
# methods: >= 7 per training shape (21 per entry), >= 20 per unseen shape for DPA-FTG and RDP, >= 10 for the rest.
in_distribution: {shapes: [square, circle, octagon], trials_per_shape: 7}     # 21 trials per entry
zero_shot:                                                                    # 40 (DPA-FTG, RDP) or 20 trials
  shapes: [hexagon, triangle]
  trials_per_shape: 10
  entry_trials: {DPA-FTG: 20, RDP: 20}
methods:                        # Table 2 (and, run zero-shot, Tables 4 and 5)
  DPA-FTG: runs/dpaftg
  RDP: runs/rdp
  DP w/ Force: runs/dp_force
  DP-Vanilla: runs/dp
  BC: runs/bc
ablations:                      # Table 3, below the full method
  w/o Task Selection: runs/dpaftg_fixed_skill
  w/o Fast-Loop Force: runs/dpaftg_no_force
  w/o VQ Quantization: runs/dpaftg_no_vq
  w/o Weight Transfer: runs/dpaftg_no_transfer
full_method: DPA-FTG
ours: DPA-FTG                   # per-trial table (Table 1): ours vs rival
rival: RDP
zero_shot_entries:              # every method and ablation on the unseen shapes (results.json has both for all)
  [DPA-FTG, RDP, DP w/ Force, DP-Vanilla, BC, w/o Task Selection, w/o Fast-Loop Force, w/o VQ Quantization,
   w/o Weight Transfer]
policy_options: {}              # entry -> options of its load_policy, e.g. {DPA-FTG: {ddim_steps: 8}}
reference_times: {}             # T_human per shape in seconds; a shape without one takes the reference policy's
reference_policy: expert        # the scripted expert stands in for the human demonstrator (run if no entry is it)
quality: {excellent_force: 30.0, unsafe_force: 40.0, max_brief_slips: 1}
quick: {in_distribution: [square], zero_shot: [hexagon], trials_per_shape: 1, max_duration: 8.0}
