# BC: one network at the control rate, [image features, F_t, q_t, qdot_t] -> [joint velocities, gripper
# widths], with DPA-FTG's image encoder (spatial-softmax keypoints). Train with:
#   dpaftg train --config configs/policies/bc.yaml --data DEMOS.zarr --out runs/bc
policy: bc
seed: 0
device: cpu
data:
  image_size: [64, 64]
  cameras: null
  window_stride: 1              # control rows between training samples
  val_fraction: 0.1
  episodes: successful
image_feature_dim: 64
image_encoder_weights: null
image_groups: 8
image_encoder: shared
hidden: 256
layers: 3
noise_force: 0.1                # input noise in training (normalised units)
noise_q: 0.05
noise_qd: 1.0                   # qdot's own spread (see docs/learning.md: the copycat)
train: {epochs: 30, batch_size: 256, lr: 0.001}
