# frontend-eval run: the resolved configuration (a --resume must match it)
options:
  settings:
  - full
  - om_dw
  - pu_dw
  - om_pu
  - none
  methods:
  - frontend
  - orb_short
  protocol: snippets
  snippet_length: null
sources:
- root: /root/.cache/frontend-eval/embedded/v2/street
  kind: kitti_odometry
  label: street
  predictor: simulated
  sequences: []
  config:
    dataset:
      kind: null
      height: 128
      width: 416
    frontend:
      keyframe:
        sigma0_ratio: 0.1
        alpha0_plus_beta0: 10.0
        mask_eps: 0.001
        max_frames: 10
        min_valid_ratio: 0.5
      tracking:
        pyramid_levels: 3
        iterations:
        - 20
        - 20
        - 30
        huber_delta: 0.03529411764705882
        w_affine: 0.0001
        solver: gn
        normalisation: depth
        lm_lambda0: 0.01
        min_valid_ratio: 0.1
        step_tol: 0.0001
        rel_cost_tol: 0.0001
        min_z: 0.001
        max_translation_jump: 0.5
        max_rotation_jump_deg: 30.0
        max_cost_increase: 0.5
        accumulate_float64: false
        check_coarse_levels: true
        multistart_levels: 1
        cpu_chunk_pixels: 65536
        min_affine_gain: 0.25
        max_affine_gain: 4.0
        min_image_std: 0.005
        max_photometric_error: .inf
      constant_motion: true
      initial_forward_guesses:
      - 0.02
      - 0.05
      - 0.1
      rotation_guesses_deg: []
      retry_rotation_guesses_deg:
      - 3.0
      - 6.0
      - 12.0
      - 16.0
      depth_search:
        n_samples: 8
        n_sigma: 2.0
        ncc_threshold: 0.5
        min_patch_std: 0.01
        patch_depth: per_pixel
        min_inv_depth: 0.001
        tau_lambda_px: 1.0
        cpu_chunk_pixels: 65536
      posterior:
        inv_depth_range: 2.0
        min_sigma2: 1.0e-12
        failed_match_penalty: true
        parts: both
      semantics:
        min_inlier_prob: 0.5
      invalid_prediction: error
    predictor:
      simulated:
        seed: 0
        scale_sigma: 0.1
        lowfreq_amplitude: 0.05
        lowfreq_cells: 4
        edge_blur_px: 1.5
        far_depth_m: 80.0
        discontinuity_ratio: 1.15
        discontinuity_min_jump: 0.005
        static_mask_value: 0.95
        dynamic_mask_value: 0.1
        dynamic_miss_rate: 0.1
        dynamic_jitter_px: 1
        boundary_mask_value: 0.4
        boundary_width_px: 2.0
        thin_mask_value: 0.3
        thin_classes:
        - pole
        - traffic sign
        - traffic light
        lane_classes:
        - road
        lane_tophat: 0.12
        mask_blur_px: 1.0
        mask_noise: 0.05
        mask_noise_px: 3.0
        semantic_strength: 4.5
        semantic_confusion: 0.5
        semantic_noise: 1.0
        semantic_noise_px: 4.0
        semantic_blur_px: 1.0
      sensor:
        hole_mask_value: 0.3
        edge_mask_value: 0.5
        edge_width_px: 1.0
        discontinuity_ratio: 1.15
        discontinuity_min_jump: 0.02
        empty_depth_m: 10.0
      network:
        semantic: null
        batch_size: 8
        device: null
        semantic_height: 312
        semantic_width: 1024
        movable_inlier_prob: null
        movable_classes:
        - person
        - rider
        - car
        - truck
        - bus
        - train
        - motorcycle
        - bicycle
      multiview:
        radius: 2
        window: centred
        sigma_measured: 0.03
        sigma_filled: 0.2
        filled_inlier_scale: 0.5
        min_confident: 0.05
        sweep:
          planes: 128
          min_inv_depth: 0.002
          max_inv_depth: 0.5
          window: 7
          min_zncc: 0.6
          min_uniqueness: 0.05
          min_texture: 0.01
          consistency_planes: 2.0
          min_sweep_px: 4.0
          plane_chunk: 16
    evaluation:
      snippet_length: 5
      snippet_stride: null
      batch_size: 16
    training:
      width: 1.0
      window: 3
      window_stride: 1
      batch_size: 4
      learning_rate: 0.0002
      adam_beta1: 0.9
      epochs: 10
      steps_per_epoch: 0
      mask_weight: 0.2
      smooth_weight: 0.001
      ssim_weight: 0.0
      min_reprojection: false
      automask: false
      geometry_consistency: 0.0
      self_discovered_mask: false
      pose_warmup_steps: 0
      translation_scale: 1.0
      rotation_scale: 0.01
      flip: true
      seed: 0
      supervision: photometric
      silog_lambda: 0.85
      unconfident_weight: 0.2
      mask_error_scale: 0.15
      augment: 0.0
      backbone: dispnet
      pretrained_lr_scale: 0.2
      sample_frame: -1
      workers: 0
      amp: true
- root: /root/.cache/frontend-eval/embedded/v2/room
  kind: scannet
  label: room
  predictor: simulated
  sequences: []
  config:
    dataset:
      kind: null
      height: 240
      width: 320
    frontend:
      keyframe:
        sigma0_ratio: 0.1
        alpha0_plus_beta0: 10.0
        mask_eps: 0.001
        max_frames: 10
        min_valid_ratio: 0.5
      tracking:
        pyramid_levels: 4
        iterations:
        - 20
        - 20
        - 15
        - 10
        huber_delta: 0.03529411764705882
        w_affine: 0.001
        solver: gn
        normalisation: depth
        lm_lambda0: 0.01
        min_valid_ratio: 0.1
        step_tol: 0.0001
        rel_cost_tol: 0.0001
        min_z: 0.001
        max_translation_jump: 0.5
        max_rotation_jump_deg: 30.0
        max_cost_increase: 0.5
        accumulate_float64: false
        check_coarse_levels: true
        multistart_levels: 1
        cpu_chunk_pixels: 65536
        min_affine_gain: 0.25
        max_affine_gain: 4.0
        min_image_std: 0.005
        max_photometric_error: 0.05
      constant_motion: false
      initial_forward_guesses:
      - 0.02
      - 0.05
      - 0.1
      rotation_guesses_deg:
      - 4.0
      - 8.0
      retry_rotation_guesses_deg:
      - 3.0
      - 6.0
      - 12.0
      - 16.0
      depth_search:
        n_samples: 8
        n_sigma: 2.0
        ncc_threshold: 0.5
        min_patch_std: 0.01
        patch_depth: per_pixel
        min_inv_depth: 0.001
        tau_lambda_px: 1.0
        cpu_chunk_pixels: 65536
      posterior:
        inv_depth_range: 4.0
        min_sigma2: 1.0e-12
        failed_match_penalty: true
        parts: both
      semantics:
        min_inlier_prob: 0.5
      invalid_prediction: error
    predictor:
      simulated:
        seed: 0
        scale_sigma: 0.1
        lowfreq_amplitude: 0.05
        lowfreq_cells: 4
        edge_blur_px: 1.5
        far_depth_m: 80.0
        discontinuity_ratio: 1.15
        discontinuity_min_jump: 0.005
        static_mask_value: 0.95
        dynamic_mask_value: 0.1
        dynamic_miss_rate: 0.1
        dynamic_jitter_px: 1
        boundary_mask_value: 0.4
        boundary_width_px: 2.0
        thin_mask_value: 0.3
        thin_classes:
        - pole
        - traffic sign
        - traffic light
        lane_classes:
        - road
        lane_tophat: 0.12
        mask_blur_px: 1.0
        mask_noise: 0.05
        mask_noise_px: 3.0
        semantic_strength: 4.5
        semantic_confusion: 0.5
        semantic_noise: 1.0
        semantic_noise_px: 4.0
        semantic_blur_px: 1.0
      sensor:
        hole_mask_value: 0.3
        edge_mask_value: 0.5
        edge_width_px: 1.0
        discontinuity_ratio: 1.15
        discontinuity_min_jump: 0.02
        empty_depth_m: 10.0
      network:
        semantic: null
        batch_size: 8
        device: null
        semantic_height: 312
        semantic_width: 1024
        movable_inlier_prob: null
        movable_classes:
        - person
        - rider
        - car
        - truck
        - bus
        - train
        - motorcycle
        - bicycle
      multiview:
        radius: 2
        window: centred
        sigma_measured: 0.03
        sigma_filled: 0.2
        filled_inlier_scale: 0.5
        min_confident: 0.05
        sweep:
          planes: 128
          min_inv_depth: 0.002
          max_inv_depth: 0.5
          window: 7
          min_zncc: 0.6
          min_uniqueness: 0.05
          min_texture: 0.01
          consistency_planes: 2.0
          min_sweep_px: 4.0
          plane_chunk: 16
    evaluation:
      snippet_length: 30
      snippet_stride: null
      batch_size: 8
    training:
      width: 1.0
      window: 3
      window_stride: 1
      batch_size: 4
      learning_rate: 0.0002
      adam_beta1: 0.9
      epochs: 10
      steps_per_epoch: 0
      mask_weight: 0.2
      smooth_weight: 0.001
      ssim_weight: 0.0
      min_reprojection: false
      automask: false
      geometry_consistency: 0.0
      self_discovered_mask: false
      pose_warmup_steps: 0
      translation_scale: 1.0
      rotation_scale: 0.01
      flip: true
      seed: 0
      supervision: photometric
      silog_lambda: 0.85
      unconfident_weight: 0.2
      mask_error_scale: 0.15
      augment: 0.0
      backbone: dispnet
      pretrained_lr_scale: 0.2
      sample_frame: -1
      workers: 0
      amp: true
