# scripts/cnn: the kitti-small recipe without photometric augmentation (an ablation in results/cnn/real).
dataset: {height: 128, width: 416}
evaluation: {snippet_length: 5}
training:
  width: 0.5
  batch_size: 4
  learning_rate: 0.0005
  epochs: 12
  steps_per_epoch: 100
  supervision: labels
  mask_weight: 0.2
  augment: 0.0
