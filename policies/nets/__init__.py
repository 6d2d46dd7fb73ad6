"""Networks shared by DPA-FTG and the baselines: observation encoders, the FiLM U-Net, small MLPs."""
