"""Multi-view stereo: plane-sweep depth pseudo-labels for training on unlabelled video."""
