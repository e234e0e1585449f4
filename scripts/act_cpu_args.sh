# The CPU-sized ACT of the demo run, shared by scripts/main_job.sh and benchmarks/robot_chain.sh (sourced):
# d 256, FFN 1024, 2 encoder and 2 VAE-encoder layers, the paper's chunking (H 48, K 8), lr 1e-4, and no
# ImageNet download (pretrained_backbone_weights=null).
# shellcheck disable=SC2034  # used by the scripts that source this file
ACT_ARGS=(--policy.pretrained_backbone_weights=null --policy.dim_model=256 --policy.dim_feedforward=1024
  --policy.n_encoder_layers=2 --policy.n_vae_encoder_layers=2 --policy.chunk_size=48 --policy.n_action_steps=8
  --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4)
