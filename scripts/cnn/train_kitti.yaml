# scripts/cnn: training + evaluation config of the KITTI-sample experiment (51 real frames) (scripts/cnn/run.sh).
dataset: {height: 128, width: 416}
evaluation: {snippet_length: 5}
training:
  width: 0.25
  batch_size: 4
  learning_rate: 0.001
  epochs: 8
  steps_per_epoch: 50
  mask_weight: 0.05
  translation_scale: 1.0
