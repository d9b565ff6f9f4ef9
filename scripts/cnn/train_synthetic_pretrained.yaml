# scripts/cnn: config of the pretrained synthetic experiment (scripts/cnn/run.sh, section 1b): the same for the
# pretraining on static streets and for the training on traffic started from it (--init); windows of frames t-2, t, t+2.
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
  window_stride: 2
