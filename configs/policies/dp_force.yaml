# DP with force: Diffusion Policy on DPA-FTG's slow context (images + force history + joints).
# Plans a chunk of data.horizon control steps of [joint velocities, gripper widths], executed open-loop
# until the next plan. Train with:
#   dpaftg train --config configs/policies/dp_force.yaml --data DEMOS.zarr --out runs/dp_force
# Cell-dependent sizes (robots, dofs, force sensors, grippers, cameras) come from the dataset, not from here.
policy: dp_force
seed: 0
device: cpu
data:
  horizon: 24                   # chunk length in control steps (0.4 s at 60 Hz; one plan period is 12)
  history_steps: 12             # T_h of the joint (and force) history
  history_stride: 1
  image_size: [64, 64]
  cameras: null                 # null: every camera of the dataset
  window_stride: 2              # unused by DP (one sample per planner step)
  val_fraction: 0.1
  episodes: successful
diffusion:                      # the slow-context encoder, the FiLM 1D U-Net and the noise schedule
  latent_horizon: 1             # unused (the chunk length is data.horizon); leave at 1
  lead_steps: 0                 # unused by the chunk baselines (DPA-FTG trains its planner for its latency)
  unet_channels: [64, 128, 256]
  kernel_size: 3
  step_embed_dim: 64
  image_encoder: shared
  image_feature_dim: 64
  image_encoder_weights: null   # a local safetensors file: frozen ResNet-18-GN weights; null: trained
  image_groups: 8
  force_feature_dim: 32         # used by dp_force only
  force_channels: 32
  train_steps: 100
  beta_schedule: squaredcos_cap_v2
  sampler: ddim
  ddim_steps: 8
  plan_samples: 1               # unused by the chunk baselines (one draw per plan)
  ddim_eta: 0.0
  clip_sample: 3.0
  train: {epochs: 60, batch_size: 64, lr: 0.0003, weight_decay: 1.0e-6, ema_power: 0.75}  # EMA as Diffusion Policy
