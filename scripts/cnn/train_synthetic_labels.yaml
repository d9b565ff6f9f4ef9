# scripts/cnn: depth pretraining on synthetic streets from their exact depth (training.supervision: labels), the
# first stage of the "synthetic, then mvs07" variant in results/cnn/real.
dataset: {height: 128, width: 416}
evaluation: {snippet_length: 5}
training:
  width: 0.5
  batch_size: 4
  learning_rate: 0.0005
  epochs: 6
  steps_per_epoch: 100
  supervision: labels
  mask_weight: 0.2
  augment: 1.0
