# DPA-FTG (the paper's method) -- the default model. Train with:
#   dpaftg train --config configs/policies/dpaftg.yaml --data DEMOS.zarr --out runs/dpaftg
# Cell-dependent sizes (robots, dofs, force sensors, grippers, cameras) come from the dataset, not from here.
policy: dpaftg
seed: 0
device: cpu                     # or cuda / cuda:1; several GPUs: torchrun --nproc-per-node N -m dpaftg_ctrl train ...
data:
  horizon: 12                   # H: one planner period (60 Hz / 5 Hz)
  history_steps: 24             # T_h: samples of the planner's joint and force history ...
  history_stride: 10            # ... every 10 control steps: the last 4 s
  image_size: [64, 64]          # what the planner sees (the cameras record 96x96)
  cameras: null                 # null: every camera of the dataset
  window_stride: 2
  val_fraction: 0.1
  episodes: successful          # drop demonstrations whose metrics say they failed
  disturbed_for: [planner, motion]  # the stages that learn from DART-style demonstrations (not the VQ-VAE)
vqvae:
  codebook_size: 16             # K
  latent_dim: 16                # D_z
  encoder_channels: 64
  hidden_dim: 128               # GRU of the decoder = GRU of pi_motion
  head_hidden: 128
  force_weight: 0.5             # lambda
  commitment: 0.25              # beta
  codebook_update: ema
  ema_decay: 0.95
  kmeans_init: true
  kmeans_iters: 20
  dead_code_threshold: 1.0
  restart_every: 50
  train: {epochs: 30, batch_size: 256, lr: 0.002}
planner:
  latent_horizon: 1             # one latent per plan (see docs/learning.md)
  lead_steps: 6                 # the plan targets the skill window due when it arrives: 0.1 s latency at 60 Hz
  unet_channels: [64, 128]
  kernel_size: 3
  step_embed_dim: 64
  image_encoder: shared         # one ResNet-18-GN over the batch of cameras; per_camera: one each
  image_feature_dim: 64
  image_encoder_weights: null   # a local safetensors file: frozen ResNet-18 weights; null: trained
  image_groups: 8
  joint_history: true           # the history CNN reads q_{t-T_h:t} beside F_{t-T_h:t} (the paper's o_slow)
  force_feature_dim: 32
  force_channels: 32
  train_steps: 20               # diffusion steps; DDPM samples all of them at 5 Hz (~30 ms on this CPU)
  beta_schedule: squaredcos_cap_v2
  sampler: ddpm
  ddim_steps: 8
  plan_samples: 8               # latents drawn per plan; the code most of them snap to is published
  ddim_eta: 0.0
  clip_sample: 3.0
  train: {epochs: 60, batch_size: 128, lr: 0.001, weight_decay: 1.0e-6}
motion:
  noise_force: 0.1
  noise_q: 0.05
  noise_qd: 1.0                 # as large as qdot's own spread: else pi_motion copies qdot_t (a_t ~ qdot_t, R^2 0.86-0.99)
  hidden_reset: plan
  sequence_windows: 2
  grip_min_ticks: 6             # run time: the narrowest gripper width of the newest 6 predicted (docs/learning.md item 39)
  train: {epochs: 60, batch_size: 256, lr: 0.0005}  # 20 -> 60: r16 0 -> 19 of 42 (docs/learning.md item 28)
ablation:
  fixed_skill: null             # an int or most_used: no task selection
  no_force: false               # no F_t in pi_motion
  no_vq: false                  # continuous latent to the controller
  no_transfer: false            # pi_motion from scratch
