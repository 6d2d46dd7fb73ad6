"""The paper's baselines under the two-rate policy protocol: DP-Vanilla and DP with force (action-chunk
diffusion), RDP (latent-chunk diffusion + 20 Hz force-conditioned decoder), BC (one network at 60 Hz)."""
