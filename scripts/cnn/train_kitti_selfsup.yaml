# Self-supervised fine-tuning of a label-trained depth network on real video (issue 16's recipe: supervised
# pretraining, then view synthesis on unlabelled frames): monodepth2's minimum reprojection, auto-masking and SSIM,
# a fresh PoseNet, a small learning rate. Used by scripts/cnn/real.py with --init from the label-trained network.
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
  translation_scale: 1.0
