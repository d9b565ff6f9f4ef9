# kitti.yaml: KITTI odometry / KITTI raw: 128x416 like SfMLearner, 5-frame snippets (Zhou ATE), constant-motion guess, a 3-level pyramid (a fourth level, 16x52 pixels, has minima biased toward too little forward motion: results/real).
# Each key is named after the paper's symbol where there is one; the comment gives its meaning and unit.
# Unknown keys are rejected by name. Regenerate with: python -m frontend_eval.config
dataset:  # How sequences are read.
  kind: null  # kitti_odometry | kitti_raw | scannet | tum; None = detect from the folder
  height: 128  # working image height, px (None = the kind's default: KITTI 128, ScanNet 240)
  width: 416  # working image width, px (None = the kind's default: KITTI 416, ScanNet 320)
frontend:  # Everything Algorithm 1 needs besides the setting and the predictor.
  keyframe:  # Keyframe insertion (paper §IV-A) and keyframe criteria (§IV-E).
    sigma0_ratio: 0.1  # sigma0 = sigma0_ratio * mu0: prior std of inverse depth as a fraction of the prediction, -
    alpha0_plus_beta0: 10.0  # alpha0 + beta0: Beta prior pseudo-count (its mean alpha0/(alpha0+beta0) = mask), -
    mask_eps: 0.001  # the mask is clipped to [eps, 1 - eps] so that alpha0, beta0 > 0, probability
    max_frames: 10  # N: insert a keyframe once this many frames were tracked against the current one, frames
    min_valid_ratio: 0.5  # insert a keyframe when |V| / (pixels with depth) falls below this, fraction
  tracking:  # Direct image alignment, eq. (5) (paper §IV "Pose Estimation"; defaults after DSO and LSD-SLAM).
    pyramid_levels: 3  # number of pyramid levels (level 0 = full resolution), -
    iterations: [20, 20, 30]  # max iterations per level, coarse -> fine, one per level, -
    huber_delta: 0.03529411764705882  # Huber threshold on the residual, intensity units on [0, 1] (DSO 9/255)
    w_affine: 0.0001  # weight w of the affine regulariser w[(a-1)^2 + b^2], same units as the mean Huber cost
    solver: gn  # 'gn' (Gauss-Newton) or 'lm' (Levenberg-Marquardt), -
    normalisation: depth  # 'depth': eq. (5) over the pixels with depth, those out of view at huber(delta); 'valid': over |V| as printed in the paper, -
    lm_lambda0: 0.01  # initial LM damping at each level (H_ii *= 1 + lambda), -
    min_valid_ratio: 0.1  # fail below this |V| / (#pixels with valid depth) at level 0, fraction
    step_tol: 0.0001  # converged when ||increment|| (8 params: m, rad, -, -) falls below this
    rel_cost_tol: 0.0001  # converged when an accepted step lowers the cost by less than this fraction
    min_z: 0.001  # points closer than this in front of the current camera are excluded, depth units (m)
    max_translation_jump: 0.5  # fail if |t - t_init| exceeds this times the keyframe median depth, -
    max_rotation_jump_deg: 30.0  # fail if the rotation moves further than this from the guess, degrees
    max_cost_increase: 0.5  # fail if the final cost exceeds the guess's cost by this fraction, -
    accumulate_float64: false  # form J^T W J in float64 (else float32 row sums, added up in float64), -
    check_coarse_levels: true  # a finer level starts from the coarser level's result only where its own cost is not lower at the coarser level's start (else from that start), -
    multistart_levels: 1  # coarsest levels on which extra initial guesses are aligned before picking one, -
    cpu_chunk_pixels: 65536  # on the CPU, align at most this many pixels (batch x level) at a time, so the working set stays in cache (0: the whole batch at once), pixels
    min_affine_gain: 0.25  # fail if the affine gain a ends below this (e.g. a black frame), -
    max_affine_gain: 4.0  # fail if the affine gain a ends above this, -
    min_image_std: 0.005  # fail if the current frame's intensity std is below this (no texture), [0,1]
    max_photometric_error: .inf  # fail if the final mean weighted |residual| at level 0 is above this (a pose that does not explain the frame), intensity [0,1]
  constant_motion: true  # initialise each frame's pose by the constant-motion model (off for ScanNet), -
  initial_forward_guesses: [0.02, 0.05, 0.1]  # extra starts for a frame with no motion history: forward moves of these fractions of the median depth ([] = none), -
  rotation_guesses_deg: []  # extra starts for every frame: the guess turned by each of these angles about the current camera's x, y and z axes, both ways (6 per angle, DSO's rotation fan; [] = none), degrees
  retry_rotation_guesses_deg: [3.0, 6.0, 12.0, 16.0]  # a frame whose tracking failed (diverged, implausible gain, too few valid pixels) is tracked once more from the guess, the last pose and the guess turned by these angles about each axis, chosen over the two coarsest levels, with a = 1, b = 0 ([] = no retry), degrees
  depth_search:  # Discrete depth search (paper §IV-C): grid over mu +- 2 sigma maximising 3x3 NCC.
    n_samples: 8  # inverse-depth candidates over mu +- n_sigma * sigma (16 gave the same ATE, 2x slower), count
    n_sigma: 2.0  # half-width of the search range in sigma, -
    ncc_threshold: 0.5  # best NCC below this gives no measurement (REMODE: 0.5), -
    min_patch_std: 0.01  # keyframe 3x3 patches with a smaller intensity std are textureless: no measurement, [0,1]
    patch_depth: per_pixel  # 'per_pixel': every patch pixel takes the same step of its own range (the paper's "whole patch discretised together"); 'centre': the centre's depth (9x slower), -
    min_inv_depth: 0.001  # lower clamp of the search range, 1/m
    tau_lambda_px: 1.0  # tau_lambda: assumed one-pixel matching std along the epipolar line, px
    cpu_chunk_pixels: 65536  # on the CPU, search at most this many pixels (batch x image) at a time (cache), px
  posterior:  # Gaussian x Beta posterior update (paper §IV-D, Vogiatzis & Hernández 2011).
    inv_depth_range: 2.0  # width of the uniform outlier distribution [d_min, d_max] in inverse depth, 1/m
    min_sigma2: 1.0e-12  # floor of the posterior variance, (1/m)^2
    failed_match_penalty: true  # a textured pixel that matches nowhere in mu +- 2 sigma adds 1 to beta (SVO), -
    parts: both  # 'both': mu, sigma and alpha, beta (the paper); 'inlier_ratio': alpha, beta only (a prior more accurate than the search's measurements keeps its depth: results/cnn/real/posterior_update.md); 'inverse_depth': mu, sigma only, -
  semantics:  # Keyframe propagation of class probabilities (paper §IV-E, SemanticFusion).
    min_inlier_prob: 0.5  # only last-keyframe pixels with alpha/(alpha+beta) at least this are propagated, prob.
  invalid_prediction: error  # NaN/inf/<=0 inverse depth or mask outside [0,1]: 'error' or 'mask' (counted), -
predictor:  # Error levels of the predictors that have any, and the network and multiview predictors' options.
  simulated:  # Error levels of the simulated CNN; every one set to its 'perfect' value gives the ground truth back.
    seed: 0  # base seed; draws depend only on (seed, sequence name, frame index) inverse depth
    scale_sigma: 0.1  # std of the log of the per-keyframe global scale (log-normal), log units
    lowfreq_amplitude: 0.05  # std of the log of the smooth multiplicative error field, log units
    lowfreq_cells: 4  # coarse noise grid cells along the image height (wavelength ~ H/cells), cells
    edge_blur_px: 1.5  # Gaussian sigma of the inverse-depth blur across depth discontinuities, px
    far_depth_m: 80.0  # depth given to sky / no-depth pixels (inverse depth 1/far_depth_m), m
    discontinuity_ratio: 1.15  # inverse-depth max/min over a 3x3 window that marks a discontinuity, ratio
    discontinuity_min_jump: 0.005  # and the least inverse-depth jump across it, 1/m outlier mask (expected inlier probability)
    static_mask_value: 0.95  # inlier probability of ordinary static pixels, probability
    dynamic_mask_value: 0.1  # inlier probability on detected moving objects, probability
    dynamic_miss_rate: 0.1  # chance a moving object (connected part of dynamic_gt) is missed, probability
    dynamic_jitter_px: 1  # random erosion/dilation of each detected object's outline, up to px
    boundary_mask_value: 0.4  # inlier probability on occlusion boundaries (depth discontinuities), prob.
    boundary_width_px: 2.0  # dilation radius of the occlusion boundaries, px
    thin_mask_value: 0.3  # inlier probability on thin structures (thin classes, lane markings), prob.
    thin_classes: [pole, traffic sign, traffic light]  # class names treated as thin
    lane_classes: [road]  # classes on which thin bright texture counts as lane marking
    lane_tophat: 0.12  # white top-hat (7 px disc) of gray above which a road pixel is a marking, 0..1 (0 = off)
    mask_blur_px: 1.0  # Gaussian smoothing of the mask (a CNN's smooth output), px
    mask_noise: 0.05  # std of the additive smooth mask noise, probability units
    mask_noise_px: 3.0  # correlation length of the mask noise, px semantics
    semantic_strength: 4.5  # logit margin of the true class over unrelated classes, nats
    semantic_confusion: 0.5  # share of the margin given to plausibly confusable classes, fraction
    semantic_noise: 1.0  # std of the smooth per-class logit noise, nats
    semantic_noise_px: 4.0  # correlation length of the logit noise, px
    semantic_blur_px: 1.0  # blur of the one-hot labels (soft class boundaries), px
  sensor:  # How sensor depth becomes a prior.
    hole_mask_value: 0.3  # inlier probability of filled holes, probability
    edge_mask_value: 0.5  # inlier probability on depth discontinuities, probability
    edge_width_px: 1.0  # dilation radius of the depth discontinuities, px
    discontinuity_ratio: 1.15  # inverse-depth max/min over a 3x3 window that marks a discontinuity, ratio
    discontinuity_min_jump: 0.02  # and the least inverse-depth jump across it, 1/m
    empty_depth_m: 10.0  # depth given to a frame with no measurement at all, m
  network:  # Options of the network predictor.
    semantic: null  # semantic network: espnet-cityscapes (the shipped ESPNet), espnet:PATH, a semantic checkpoint or a TorchScript module (None: no class probabilities)
    batch_size: 8  # frames per batched forward pass, count
    device: null  # cpu, cuda or cuda:N (None: the command's --device)
    semantic_height: 312  # ESPNet's input height (the colour image is resized to it, bilinear), px, multiple of 8
    semantic_width: 1024  # ESPNet's input width (its logits are resized back, bilinear), px, multiple of 8
    movable_inlier_prob: null  # q: inlier probability of a movable-class pixel, w' = w (1 - P_movable (1 - q)), prob. (None: off, the mask alone; needs a semantic network)
    movable_classes: [person, rider, car, truck, bus, train, motorcycle, bicycle]  # Cityscapes classes whose probabilities sum to P_movable, names
  multiview:  # Options of the multiview predictor; ``sweep``: the plane sweep's, also for pseudo-labels (KITTI defaults).
    radius: 2  # neighbours on each side of the keyframe swept against (10 Hz KITTI: 2), count
    window: centred  # 'centred': radius frames each side; 'past': the 2 radius frames before the keyframe
    sigma_measured: 0.03  # sigma0 / mu0 of a pixel the sweep measured (its median error on KITTI 07: 2-3 %), -
    sigma_filled: 0.2  # sigma0 / mu0 of the others, the inner prediction's (the shipped network on an unseen street: 0.20-0.23), -
    filled_inlier_scale: 0.5  # the inner mask is multiplied by this where the sweep measured nothing, -
    min_confident: 0.05  # a frame with a smaller share of measured pixels falls back to the inner prediction alone, fraction
    sweep:  # The plane sweep's knobs (defaults: a KITTI street at 128x416, poses normalised to one frame step).
      planes: 128  # fronto-parallel planes, uniform in inverse depth over [min_inv_depth, max_inv_depth], count
      min_inv_depth: 0.002  # the farthest plane, in the poses' unit (1/step: 500 steps away)
      max_inv_depth: 0.5  # the nearest plane (2 steps away), 1/step
      window: 7  # ZNCC window side, px
      min_zncc: 0.6  # a confident pixel's mean ZNCC over the neighbours at its plane, -
      min_uniqueness: 0.05  # its margin over the best ZNCC more than 3 planes away (repetitive texture), -
      min_texture: 0.01  # the reference window's intensity standard deviation (images in [0, 1]), -
      consistency_planes: 2.0  # most planes between the two neighbour halves' choices, planes
      min_sweep_px: 4.0  # least distance a pixel moves in some neighbour over the whole plane range, px
      plane_chunk: 16  # planes warped at once (memory: chunk x neighbours x H x W floats), count
evaluation:  # The snippet protocol.
  snippet_length: 5  # frames per snippet (KITTI odometry: 5, SfMLearner; ScanNet: 30), frames
  snippet_stride: null  # frames between snippet starts (None: 1 for L <= 5, else L, non-overlapping)
  batch_size: 16  # snippets run through the front-end in one batched call, count
training:  # How `frontend-eval train` trains (the networks run at the dataset's working resolution).
  width: 1.0  # DispNet / PoseNet channel multiplier (1.0 = SfMLearner's DispNetS; 0.125-0.25 trains on a CPU)
  window: 3  # frames per training window: the centre one is the target, the others its sources (odd), frames
  window_stride: 1  # frames between the frames of a window (1 = consecutive), frames
  batch_size: 4  # windows (depth) or labelled frames (semantic) per optimiser step, count
  learning_rate: 0.0002  # Adam step size (SfMLearner: 2e-4)
  adam_beta1: 0.9  # Adam beta1 (SfMLearner: 0.9)
  epochs: 10  # passes over the windows (the CLI's --epochs overrides), count
  steps_per_epoch: 0  # optimiser steps per epoch (0 = one pass over all windows / labelled frames), count
  mask_weight: 0.2  # cross-entropy of the mask toward all-ones, per scale; W < 1 only where sum_j e_j > this (SfMLearner's KITTI 0.2)
  smooth_weight: 0.001  # edge-aware smoothness of mean-normalised inverse depth at scale 0, halved per scale
  ssim_weight: 0.0  # share of (1-SSIM)/2 in the photometric error, the rest L1 (0 = SfMLearner, 0.85 = monodepth2)
  min_reprojection: false  # photometric: per pixel the smallest error over the sources instead of their sum (monodepth2's minimum reprojection: a pixel occluded in one source is not blamed for it)
  automask: false  # photometric, with min_reprojection: leave out the pixels no warp explains better than no motion (monodepth2's auto-masking: a car moving with the camera, a still camera)
  geometry_consistency: 0.0  # photometric: weight of SC-SfMLearner's depth-consistency loss between the target's depth and each source's own prediction (Bian et al. 2019: 0.5; keeps the scale of the depth the same from frame to frame; 0 = off)
  self_discovered_mask: false  # photometric: weight each source's photometric error by 1 - its depth inconsistency (SC-SfMLearner's self-discovered mask: moving objects, occlusions)
  pose_warmup_steps: 0  # photometric: the first this many optimiser steps train the PoseNet only, the depth network held fixed (a fresh PoseNet on a depth network started with --init: its first random poses would otherwise pull the depth along), steps
  translation_scale: 1.0  # PoseNet output -> translation multiplier (SfMLearner 0.01, too slow to learn; see PoseNet)
  rotation_scale: 0.01  # PoseNet output -> axis-angle multiplier (SfMLearner 0.01), rad
  flip: true  # augment by mirroring windows left-right with probability 0.5 (cx mirrored too)
  seed: 0  # seeds the initial weights and the window order of every epoch
  supervision: photometric  # photometric (view synthesis, Zhang & Leonard §III-B) or labels (per-frame inverse-depth labels: `train --labels`)
  silog_lambda: 0.85  # labels: scale-invariant share of the log error (Eigen et al. 2014; 0 = log L2, 1 = fully scale-invariant)
  unconfident_weight: 0.2  # labels: weight of label pixels with confidence <= 0.5 (interpolated fill)
  mask_error_scale: 0.15  # labels: the mask learns W* = exp(-|log-depth error| / this), log units (~16 %)
  augment: 0.0  # photometric augmentation strength (gain, gamma, noise, blur; 0 = off, 1 = full ranges)
  backbone: dispnet  # the depth network: dispnet (from scratch at ``width``) or espnet-cityscapes (ESPNet's Cityscapes encoder + a depth/mask decoder; ``width`` is then unused)
  pretrained_lr_scale: 0.2  # espnet-cityscapes: the pretrained encoder's learning rate, x learning_rate (0 = frozen encoder)
  sample_frame: -1  # frame drawn in the per-epoch sample PNG (-1 = the middle frame of the first sequence)
  workers: 0  # DataLoader worker processes building the batches (0 = in the training process); results do not depend on it, count
  amp: true  # mixed precision on CUDA: bfloat16 autocast where the GPU has it (float32's exponent range, so no loss scaling), else float16 + GradScaler; losses in float32. Ignored on the CPU (float32, runs bit for bit reproducible)
execution:  # What each task of ``run --executor ray`` asks for (not part of a run's identity: see resolved_config).
  cpus_per_task: 1  # CPUs a Ray task asks for, and its torch threads, count
  gpus_per_task: 1.0  # GPUs a Ray task asks for with --device cuda (a fraction shares one), count
  max_retries: 3  # times Ray runs a unit again whose worker process died, count
  connect_timeout_s: 30.0  # give up reaching a cluster's --address after this long, s
