# Self-supervised fine-tuning as train_kitti_selfsup.yaml, with SC-SfMLearner's terms (Bian et al. 2019): the depth
# consistency between a frame's depth and its neighbours' own predictions (weight 0.5) and its self-discovered
# mask, and a pose warm-up: the first 200 steps train only the fresh PoseNet, the label-trained depth network held
# fixed. Used by scripts/cnn/real.py with --init from the label-trained network.
dataset: {height: 128, width: 416}
evaluation: {snippet_length: 5}
training:
  width: 0.5
  batch_size: 4
  learning_rate: 0.0001
  epochs: 6
  steps_per_epoch: 100
  supervision: photometric
  mask_weight: 0.2
  ssim_weight: 0.85
  min_reprojection: true
  automask: true
  geometry_consistency: 0.5
  self_discovered_mask: true
  pose_warmup_steps: 200
  translation_scale: 1.0
