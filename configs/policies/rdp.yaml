# RDP (Xue et al. 2025): slow latent diffusion over an asymmetric tokenizer's latent chunk, fast 20 Hz
# decoder reading the newest wrist wrench as its tactile signal. Train with:
#   dpaftg train --config configs/policies/rdp.yaml --data DEMOS.zarr --out runs/rdp
policy: rdp
seed: 0
device: cpu
fast_hz: 20.0                   # the fast reactive policy's rate (must divide the cell's control rate)
data:
  horizon: 24                   # action chunk encoded by the tokenizer, in control steps
  history_steps: 12
  history_stride: 1
  image_size: [64, 64]
  cameras: null
  window_stride: 2              # tokenizer training windows
  val_fraction: 0.1
  episodes: successful
tokenizer:
  latent_dim: 8
  downsample: 4                 # 24 control steps -> 6 latent steps
  channels: 64
  decoder_hidden: 128
  noise_force: 0.1              # noise on the decoder's wrench input (normalised units)
  latent_reg: 1.0e-4
  train: {epochs: 40, batch_size: 256, lr: 0.001}
diffusion:
  latent_horizon: 1             # unused (the latent chunk length follows from the tokenizer); leave at 1
  lead_steps: 0                 # unused by the chunk baselines (DPA-FTG trains its planner for its latency)
  unet_channels: [64, 128, 256]
  kernel_size: 3
  step_embed_dim: 64
  image_encoder: shared
  image_feature_dim: 64
  image_encoder_weights: null
  image_groups: 8
  force_feature_dim: 32
  force_channels: 32
  train_steps: 100
  beta_schedule: squaredcos_cap_v2
  sampler: ddim
  ddim_steps: 8
  plan_samples: 1               # unused by the chunk baselines (one draw per plan)
  ddim_eta: 0.0
  clip_sample: 3.0
  train: {epochs: 60, batch_size: 64, lr: 0.0003, weight_decay: 1.0e-6, ema_power: 0.75}  # EMA as Diffusion Policy
