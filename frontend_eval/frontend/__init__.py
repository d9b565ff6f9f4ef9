"""The front-end of Algorithm 1: tracking (pose estimation), depth search, depth filter, semantics, keyframes."""
