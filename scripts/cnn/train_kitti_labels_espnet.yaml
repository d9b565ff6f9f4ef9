# scripts/cnn: as train_kitti_labels.yaml, on the ESPNet-encoder network (training.backbone: espnet-cityscapes).
dataset: {height: 128, width: 416}
evaluation: {snippet_length: 5}
training:
  backbone: espnet-cityscapes  # ESPNet's Cityscapes encoder (shipped), a depth + mask decoder
  pretrained_lr_scale: 0.2  # the encoder learns at 1e-4
  width: 0.5  # unused by this backbone
  batch_size: 4
  learning_rate: 0.0005
  epochs: 12
  steps_per_epoch: 100
  supervision: labels
  mask_weight: 0.2
  augment: 1.0
