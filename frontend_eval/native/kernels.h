/* The interface of the C kernels (kernels.c), declared once: kernels.c includes this header, so the compiler checks
   every definition against it, and frontend_eval/native/build.py hands the part between the two "cdef" marker
   lines to cffi (ffi.cdef) and compiles the generated wrapper against this same header. That part holds only what
   cffi's parser reads: struct typedefs and prototypes (no preprocessor lines, no C99 restrict).

   Conventions: images are row-major float32 batches (B,H,W), planar stacks (B,k,H,W); poses, cameras and affine
   brightness parameters are float64. A camera is (fx, s, cx, fy, cy) (K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]).
   nthreads is the most threads a call starts (the calling thread included, at most 64); the results never depend
   on it. Every kernel returns 0, or -1 where a buffer could not be allocated (see each one). */

#ifndef FRONTEND_EVAL_KERNELS_H
#define FRONTEND_EVAL_KERNELS_H

#include <stddef.h>
#include <stdint.h>

/* cdef: begin */

/* Direct image alignment (eq. (5) of the paper) at one level: the Huber threshold and the sums. */
typedef struct {
    double min_z;    /* a point is in V only with depth z > min_z in the current camera (m) */
    double delta;    /* Huber threshold delta on the residual (intensity units) */
    int want_normal; /* 1: also the normal equations' sums (else those 45 entries are 0) */
} fe_track_params;

/* One evaluation of the alignment of B pairs at one pyramid level (frontend.photometric: warp_residuals,
   residual_sums, normal_equations, abs_error). X (B,3,H*W) keyframe points, I_kf, Wt (pixel weight W(p)), depth_ok
   (B,H,W), I_stack (B,3,H,W) [I_f, fx dI_f/du, fy dI_f/dv], cam (B,5), T (B,3,4) rows 0..2 of T_f_kf, ab (B,2) a, b;
   active (B,) or NULL (all): an inactive element's row of out is 0. out (B,50): the upper triangle (row-major) of
   sum_V W/max(|r|, delta) j j^T (45 entries), |V|, sum_V W huber(r), sum_V W |r|, |D| (pixels with depth_ok),
   sum_{D\V} W (the weight of the pixels with depth that are not in V). */
int fe_track_level(int B, int H, int W, const float *X, const float *I_kf, const float *Wt, const float *depth_ok,
                   const float *I_stack, const double *cam, const double *T, const double *ab,
                   const fe_track_params *params, const unsigned char *active, int nthreads, double *out);

/* The coarse-to-fine alignment's settings (frontend.params.TrackingParams). */
typedef struct {
    double min_z, delta;  /* as in fe_track_params */
    double w_affine;      /* weight w of the regulariser w[(a-1)^2 + b^2] of eq. (5) */
    double lambda0;       /* Levenberg-Marquardt's first damping lambda */
    double step_tol;      /* a level ends when ||delta|| < step_tol */
    double rel_cost_tol;  /* ... or when the cost's relative decrease is below rel_cost_tol */
    int n_multi;          /* the C starts are aligned on the coarsest n_multi levels (C > 1) */
    int lm;               /* 1: Levenberg-Marquardt, 0: Gauss-Newton */
    int by_depth;         /* 1: the data term over |D| with the pixels outside V at huber(delta); 0: over |V| */
    int check_levels;     /* 1: a level below the coarsest starts from the start's pose where that is cheaper there */
} fe_align_params;

/* One pyramid level of a batch as fe_align reads it (levels finest first). */
typedef struct {
    int H, W;
    const float *X, *I_kf, *Wt, *depth_ok, *I_stack; /* as fe_track_level's, (B, ...) */
    const double *cam;                               /* (B,5) */
    int n_iter;                                      /* the most iterations at this level */
} fe_align_level;

/* The whole coarse-to-fine Gauss-Newton / LM alignment of B pairs (tracking.track with frontend.solver's
   align_pyramid and align_level): levels (L,); T0 (C,B,4,4), ab0 (C,B,2) the starts (finite), active (C,B).
   Out: T_out (B,4,4), ab_out (B,2), stats (B,4) (cost, |V|, sum W|r| / |V| at level 0, the chosen start's cost
   there), iters_out (B,) iterations, sel_out (B,) the chosen start, sums_out (B,50) fe_track_level's sums at
   T_out at level 0 with the normal equations. -1: no thread could allocate its buffer. */
int fe_align(int B, int C, int L, const fe_align_level *levels, const double *T0, const double *ab0,
             const unsigned char *active, const fe_align_params *params, int nthreads, double *T_out,
             double *ab_out, double *stats, int64_t *iters_out, int *sel_out, double *sums_out);

/* One level of the alignment pyramid as fe_pyramid fills it (levels finest first; all (B, ...) float32). Inputs:
   I_f, I_kf (level 0: the caller's images; coarser levels: filled here), mu, Wt, ok (filled here at every level).
   Outputs: X (B,3,H*W), I_stack (B,3,H,W), Wt_out, ok_out (B,H,W). cam (B,5) of the level. */
typedef struct {
    float *I_f, *I_kf, *mu, *Wt, *ok;
    float *X, *I_stack, *Wt_out, *ok_out;
    const double *cam;
} fe_pyramid_level;

/* Every level of the alignment pyramid (frontend.pyramid: build_levels, valid_inverse_depth, median_depth; the
   weight clean-up in tracking.track and the frame's intensity std): mu, Wt (B,H,W) as given; stats (B,3): usable
   pixels at level 0, the lower median of their depth 1/mu (NaN where none), the std of I_f. -1: no scratch buffer. */
int fe_pyramid(int B, int H, int W, int L, const fe_pyramid_level *levels, const float *mu, const float *Wt,
               int nthreads, double *stats);

/* tau^2 of one pixel of epipolar error, eq. (8) of the paper (LSD-SLAM's tau^2 = (delta_d / delta_lambda)^2
   tau_lambda^2). */
typedef struct {
    double tau_lambda2;  /* tau_lambda^2, the assumed matching variance (px^2) */
    double min_parallax; /* delta_lambda below this (px): no parallax, tau^2 = tau2_max */
    double tau2_max;     /* the cap of tau^2 ((1/m)^2) */
} fe_tau2_params;

/* tau^2 (depth_filter.tau2_one_pixel): lo, hi (B,H,W) the search range (1/m), P (B,3,H,W) and kt (B,3) the ray
   q(rho) = P + rho kt in pixels (times depth) -> out (B,H,W). Returns 0. */
int fe_tau2(int B, int H, int W, const float *lo, const float *hi, const float *P, const float *kt,
            const fe_tau2_params *params, float *out);

/* The discrete depth search's settings (depth_search.discrete_depth_search). */
typedef struct {
    int n_samples;          /* candidates per pixel over [lo, hi] */
    int zero_mean;          /* 1: REMODE's zero-mean NCC; 0: eq. (6) of the paper as printed */
    int require_full_range; /* 1: a measurement needs every candidate valid */
    double min_inv_depth;   /* lo = max(mu - n_sigma sigma, min_inv_depth) (1/m) */
    double n_sigma;
    double ncc_threshold;   /* a measurement needs best NCC >= this */
    double min_patch_var;   /* textured: the keyframe patch's variance >= this (min_patch_std^2) */
    double var_floor;       /* floor of the patches' variances in the NCC */
    double full_support;    /* a candidate whose patch support is below this sinks below any NCC */
    fe_tau2_params tau2;
} fe_depth_search_params;

/* The per-pixel depth search with tau^2 (depth_search.discrete_depth_search, patch_depth "per_pixel", with
   depth_filter.tau2_one_pixel): I_kf, I_f, mu, sigma (B,H,W); ab (B,2) a, b; Mg, Mp (B,3,3) row-major, ktg, ktp
   (B,3): the rays Mg (u, v, 1) + rho ktg in I_f's grid_sample coordinates and Mp (u, v, 1) + rho ktp in pixels.
   Out (B,H,W): measurement, best_ncc, tau2 float32, has, failed uint8. -1: no buffer could be allocated. */
int fe_depth_search(int B, int H, int W, const float *I_kf, const float *I_f, const float *mu, const float *sigma,
                    const double *ab, const double *Mg, const double *ktg, const double *Mp, const double *ktp,
                    const fe_depth_search_params *params, int nthreads, float *measurement, unsigned char *has,
                    float *best_ncc, float *tau2, unsigned char *failed);

/* The posterior update's settings (depth_filter.update_posterior). */
typedef struct {
    double z_range;    /* width of the uniform outlier range (1/m), > 0 */
    double min_sigma2; /* floor of sigma'^2 */
    double min_ab;     /* floor of a', b' and of their sum's moment match */
    int penalty;       /* 1: SVO's b += 1 where there is no measurement (and failed, when given) */
} fe_posterior_params;

/* The Vogiatzis-Hernandez Gaussian x Beta posterior update (depth_filter.update_posterior with vogiatzis_update;
   eq. (4) and (7) of the paper), all arrays of n pixels; failed may be NULL. Returns 0. */
int fe_posterior(size_t n, const float *mu, const float *s2, const float *a, const float *b, const float *x,
                 const float *tau2, const unsigned char *has, const unsigned char *failed,
                 const fe_posterior_params *params, int nthreads, float *mu_o, float *s2_o, float *a_o,
                 float *b_o);

/* Class labels of a (C,N) score map (frontend.semantic_fusion.class_labels): the first class of highest score per
   pixel, uint8; best (N,) is scratch. Returns 0. */
int fe_argmax_classes(int C, size_t N, const float *p, float *best, unsigned char *out);

/* The plane sweep's sampling grids of one neighbour (mvs.plane_sweep.warp_to_reference): Ap (3,N) = A (u, v, 1)
   of each of the N = H*W reference pixels, b (3) = K t, planes (D) inverse depths: the source pixel q = Ap + rho b
   -> grid (D,N,2) in grid_sample's [-1, 1] coordinates (align_corners), (2, 2) where the point is behind the camera
   or off the image, inside (D,N) 1 on the image, else 0. Returns 0. */
int fe_sweep_grid(int D, int H, int W, const float *Ap, const float *b, const float *planes, int nthreads,
                  float *grid, float *inside);

/* The plane sweep's scores of one neighbour (mvs.plane_sweep.sweep's loop body: zncc of box_mean window means and
   the whole-window-inside test): ref, ref_mean, ref_var (H,W) the reference and its window mean and variance;
   warped, inside (D,H,W) the neighbour sampled at each plane and where that sample was on it; count (H,W) each
   window's pixels on the image; window the side (odd), eps the ZNCC's. Adds the ZNCC to sums (D,H,W) where the
   whole window was inside, and 1 to counts (D,H,W) there. -1: no scratch buffer could be allocated. */
int fe_sweep_scores(int D, int H, int W, int window, const float *ref, const float *ref_mean, const float *ref_var,
                    const float *warped, const float *inside, const float *count, float eps, int nthreads,
                    float *sums, float *counts);

/* cdef: end */

#endif
