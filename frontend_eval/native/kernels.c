/* CPU kernels of the front-end's steps, compiled on first use by frontend_eval/native/build.py: the alignment
   pyramid (fe_pyramid), one evaluation of the alignment at a level (fe_track_level) and the whole coarse-to-fine
   Gauss-Newton / LM controller built on it (fe_align), the per-pixel depth search with tau^2 (fe_depth_search;
   fe_tau2 alone), the Gaussian x Beta posterior update (fe_posterior), the keyframe's class labels
   (fe_argmax_classes) and the multiview prior's plane sweep (fe_sweep_grid, fe_sweep_scores). Their interface
   (prototypes and parameter structs) is kernels.h, included here so that the compiler checks every definition
   against the declarations the Python side is compiled with.

   Each function is the equivalent of a chain of eager torch ops (and, for fe_align, of the Python controller) in
   frontend_eval/frontend/, named in each section; the torch code stays the reference (and the path on GPUs), and
   tests/native/test_kernels.py checks the two agree. Each equation is one static function below, used by every
   kernel that needs it.

   Threads: work is cut per batch element where there are enough elements (an element's numbers never depend on
   which thread ran it), else per row or per candidate; per-row float64 partial sums are added in row order and
   split candidates are merged in candidate order, so results do not depend on the thread count. */

#include "kernels.h"

#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* The vectorised loops get an AVX2 clone beside the baseline one, picked when the library loads (function
   multiversioning, dispatched by glibc's ifunc): the default build stays portable to every x86-64 CPU and runs at
   -march=native speed on AVX2 ones. Both clones do the same float operations in the same order (no contraction
   into fused multiply-adds: build.py compiles with -ffp-contract=off), so their numbers are identical. */
#if defined(__x86_64__) && defined(__GLIBC__) && defined(__has_attribute)
#if __has_attribute(target_clones)
#define HOT __attribute__((target_clones("avx2", "default")))
#endif
#endif
#ifndef HOT
#define HOT
#endif

#define LANES 16
/* max/min as select (vectorisable; fmaxf/fminf are libm calls without -ffast-math) */
#define MAXF(a, b) ((a) > (b) ? (a) : (b))
#define MINF(a, b) ((a) < (b) ? (a) : (b))

/* ---------------------------------------------------------------------------------------------------------------
   Direct image alignment at one pyramid level: fe_track_level mirrors frontend_eval.frontend.photometric's
   warp_residuals, residual_sums, normal_equations and abs_error; the terms of eq. (5) of the paper (the cost of
   eq. (1) with the projection of eq. (3), DSO's affine brightness a I_kf + b, Huber by IRLS as in DSO).

   Per pixel p with valid depth: Y = R X + t, (x, y) = Y_xy / max(z, min_z), u = fx x + s y + cx, v = fy y + cy;
   p is in V when z > min_z and 0 <= u <= W-1, 0 <= v <= H-1. I, fx dI/du, fy dI/dv of the current frame are
   sampled bilinearly at (u, v) (pixel-centre convention, taps outside the image count as 0), r = I - (a I_kf + b).
   Per element: |V|, sum_V W huber(r), sum_V W |r|, |D| (the pixels with valid depth), sum_{D\V} W (the weight of
   those that left V), and with want_normal the upper triangle of sum_V W/max(|r|, delta) j j^T,
   j = [dr/dv (3), dr/domega (3), -I_kf, -1, r] (the 9x9 [[H, g], [g^T, .]]). */

enum { NSUMS = 50 }; /* 45 upper-triangle entries, |V|, sum W huber, sum W |r|, |D|, sum_{D\V} W */

typedef struct {
    int B, H, W;
    const float *X, *I_kf, *Wt, *depth_ok, *I_stack;
    const double *cam, *T, *ab;
    double min_z, delta;
    int want_normal;
    const unsigned char *active; /* (B,) 0: skip the element (its sums are 0); NULL: all */
    double *rows; /* (B*H, NSUMS) */
} track_args;

typedef struct {
    const track_args *a;
    int row0, row1;
} track_job;

typedef struct {
    float x, y, z, iz; /* Y = R X + t, and 1 / max(z, min_z) */
} cam_point;

/* Eq. (3) of the paper before K: the keyframe point X in the current camera, Y = R X + t (T the rows 0..2 of the
   4x4 as float), and 1 / max(z, min_z) (photometric.warp_residuals). */
static inline cam_point transform_point(const float T[12], float X0, float X1, float X2, float min_z)
{
    cam_point c;
    c.x = T[0] * X0 + T[1] * X1 + T[2] * X2 + T[3];
    c.y = T[4] * X0 + T[5] * X1 + T[6] * X2 + T[7];
    c.z = T[8] * X0 + T[9] * X1 + T[10] * X2 + T[11];
    c.iz = 1.f / MAXF(c.z, min_z);
    return c;
}

/* Bilinear taps at precomputed corners: out_c[j] = Σ w S_c[p], c = 0..nc-1. Kept scalar: AVX gathers are slower
   than plain loads on current Intel cores (microcode mitigations), and the rest of the row is vectorised. */
__attribute__((noinline, optimize("no-tree-vectorize"))) static void bilinear_taps(
    int n, int nc, size_t stride, const float *S, const int *p00, const int *su, const int *sv, const float *du,
    const float *dv, float *out, size_t out_stride)
{
    for (int j = 0; j < n; ++j) {
        const int a = p00[j], b = a + su[j], c = a + sv[j], d = c + su[j];
        const float fu = du[j], fv = dv[j];
        for (int k = 0; k < nc; ++k) {
            const float *Sk = S + k * stride;
            const float top = Sk[a] + fu * (Sk[b] - Sk[a]), bot = Sk[c] + fu * (Sk[d] - Sk[c]);
            out[k * out_stride + j] = top + fv * (bot - top);
        }
    }
}

/* Per row: stage 1 (vectorised) projects the points, stage 2 (scalar) samples I, fx dI/du, fy dI/dv, stage 3
   (vectorised) forms j (9 rows), the weight and the three sums' terms of every pixel in row buffers, and stage 4
   adds them up in LANES independent float partial sums per entry, then in float64. */
HOT static void track_rows(const track_args *A, int row0, int row1)
{
    const int H = A->H, W = A->W, N = H * W;
    const int Wp = (W + LANES - 1) / LANES * LANES;
    float *buf = (float *)calloc((size_t)20 * Wp, sizeof(float));
    int *ibuf = (int *)calloc((size_t)3 * Wp, sizeof(int));
    if (!buf || !ibuf) {
        free(buf);
        free(ibuf);
        return; /* the caller sees the rows it pre-filled with NaN */
    }
    float *J[9];
    for (int k = 0; k < 9; ++k)
        J[k] = buf + (size_t)k * Wp;
    float *restrict J0 = J[0], *restrict J1 = J[1], *restrict J2 = J[2], *restrict J3 = J[3], *restrict J4 = J[4];
    float *restrict J5 = J[5], *restrict J6 = J[6], *restrict J7 = J[7], *restrict J8 = J[8];
    float *restrict om = buf + (size_t)9 * Wp, *restrict cnt = buf + (size_t)10 * Wp;
    float *restrict los = buf + (size_t)11 * Wp, *restrict abr = buf + (size_t)12 * Wp;
    float *restrict du = buf + (size_t)13 * Wp, *restrict dv = buf + (size_t)14 * Wp;
    float *restrict smp = buf + (size_t)15 * Wp; /* 3 rows: I, gx, gy sampled */
    float *restrict dep = buf + (size_t)18 * Wp, *restrict left = buf + (size_t)19 * Wp; /* in D, W on D \ V */
    int *restrict p00 = ibuf, *restrict su = ibuf + Wp, *restrict sv = ibuf + 2 * (size_t)Wp;
    float acc[NSUMS][LANES];
    const int normal = A->want_normal;
    for (int row = row0; row < row1; ++row) {
        const int b = row / H, i = row % H;
        if (A->active && !A->active[b]) {
            memset(A->rows + (size_t)NSUMS * row, 0, NSUMS * sizeof(double));
            continue;
        }
        const double *T = A->T + 12 * b, *cam = A->cam + 5 * b;
        float Tf[12];
        for (int k = 0; k < 12; ++k)
            Tf[k] = (float)T[k];
        const float fx = (float)cam[0], s = (float)cam[1], cx = (float)cam[2], fy = (float)cam[3], cy = (float)cam[4];
        const float skew = s / fx;
        const float ga = (float)A->ab[2 * b], gb = (float)A->ab[2 * b + 1];
        const float min_z = (float)A->min_z, delta = (float)A->delta;
        const float umax = (float)(W - 1), vmax = (float)(H - 1);
        const float *restrict X0 = A->X + (size_t)3 * N * b + (size_t)i * W;
        const float *restrict X1 = X0 + N, *restrict X2 = X1 + N;
        const float *restrict Ikf = A->I_kf + (size_t)N * b + (size_t)i * W;
        const float *restrict Wt = A->Wt + (size_t)N * b + (size_t)i * W;
        const float *restrict ok = A->depth_ok + (size_t)N * b + (size_t)i * W;
        const float *restrict S0 = A->I_stack + (size_t)3 * N * b;
#pragma GCC ivdep
        for (int j = 0; j < W; ++j) { /* stage 1 */
            const cam_point c = transform_point(Tf, X0[j], X1[j], X2[j], min_z);
            const float z = c.z, xn = c.x * c.iz, yn = c.y * c.iz;
            const float u = fx * xn + s * yn + cx, v = fy * yn + cy;
            const float valid = (float)((ok[j] != 0.f) & (z > min_z) & (u >= 0.f) & (u <= umax) & (v >= 0.f) & (v <= vmax));
            const float uc = MINF(u > 0.f ? u : 0.f, umax), vc = MINF(v > 0.f ? v : 0.f, vmax); /* NaN -> 0 */
            const int u0 = (int)uc, v0 = (int)vc;
            du[j] = uc - (float)u0;
            dv[j] = vc - (float)v0;
            p00[j] = v0 * W + u0;
            su[j] = u0 + 1 < W; /* du = 0 (dv = 0) where the right (lower) tap is cut */
            sv[j] = (v0 + 1 < H) * W;
            cnt[j] = valid;
            dep[j] = (float)(ok[j] != 0.f);
        }
        bilinear_taps(W, normal ? 3 : 1, (size_t)N, S0, p00, su, sv, du, dv, smp, (size_t)Wp); /* stage 2 */
#pragma GCC ivdep
        for (int j = 0; j < W; ++j) { /* stage 3: the sums' terms */
            const float r = (smp[j] - (ga * Ikf[j] + gb)) * cnt[j];
            const float ar = fabsf(r), m = MINF(ar, delta);
            const float wv = Wt[j] * cnt[j];
            los[j] = wv * m * (ar - 0.5f * m);
            abr[j] = wv * ar;
            J8[j] = r;
            om[j] = wv / MAXF(ar, delta);
            left[j] = Wt[j] * (dep[j] - cnt[j]);
        }
        if (normal) {
#pragma GCC ivdep
            for (int j = 0; j < W; ++j) { /* stage 3': the Jacobian */
                const cam_point c = transform_point(Tf, X0[j], X1[j], X2[j], min_z);
                const float x = c.x, y = c.y, z = c.z, iz = c.iz, xn = x * iz, yn = y * iz;
                const float gx = smp[Wp + j], gy = smp[2 * (size_t)Wp + j];
                const float a0 = gx * iz, a1 = (gy + gx * skew) * iz;
                const float a2 = -(a0 * xn + a1 * yn);
                J0[j] = a0;
                J1[j] = a1;
                J2[j] = a2;
                J3[j] = y * a2 - z * a1;
                J4[j] = z * a0 - x * a2;
                J5[j] = x * a1 - y * a0;
                J6[j] = -Ikf[j];
                J7[j] = -1.f;
            }
        }
        memset(acc, 0, sizeof acc);
        for (int j0 = 0; j0 < Wp; j0 += LANES) { /* stage 4; buffers past W stay 0 (calloc), so om = 0 there */
            for (int l = 0; l < LANES; ++l) {
                acc[45][l] += cnt[j0 + l];
                acc[46][l] += los[j0 + l];
                acc[47][l] += abr[j0 + l];
                acc[48][l] += dep[j0 + l];
                acc[49][l] += left[j0 + l];
            }
            if (!normal)
                continue;
            int e = 0;
            for (int p = 0; p < 9; ++p) {
                float wj[LANES];
                for (int l = 0; l < LANES; ++l)
                    wj[l] = om[j0 + l] * J[p][j0 + l];
                for (int q = p; q < 9; ++q, ++e)
                    for (int l = 0; l < LANES; ++l)
                        acc[e][l] += wj[l] * J[q][j0 + l];
            }
        }
        double *out = A->rows + (size_t)NSUMS * row;
        for (int e = 0; e < NSUMS; ++e) {
            double sum = 0.0;
            for (int l = 0; l < LANES; ++l)
                sum += acc[e][l];
            out[e] = sum;
        }
    }
    free(buf);
    free(ibuf);
}

static void *track_thread(void *p)
{
    const track_job *job = (const track_job *)p;
    track_rows(job->a, job->row0, job->row1);
    return NULL;
}

/* Run fn on each of n_jobs (<= 64) jobs of job_size bytes at jobs, one thread each, the calling thread taking the
   first; a job whose thread could not be started runs on the calling thread, in job order, while the others join. */
static void run_jobs(void *(*fn)(void *), void *jobs, size_t job_size, int n_jobs)
{
    pthread_t tid[64];
    int started[64] = {0};
    for (int t = 1; t < n_jobs; ++t)
        started[t] = pthread_create(&tid[t], NULL, fn, (char *)jobs + t * job_size) == 0;
    fn(jobs);
    for (int t = 1; t < n_jobs; ++t) {
        if (started[t])
            pthread_join(tid[t], NULL);
        else
            fn((char *)jobs + t * job_size); /* could not start a thread: do its job here */
    }
}

/* Run body(args, row0, row1) over rows [0, n_rows) on nthreads threads (the calling thread takes the first range). */
static void parallel_rows(void *(*thread_fn)(void *), void *jobs, size_t job_size, int n_rows, int nthreads,
                          void (*set_range)(void *job, int row0, int row1))
{
    if (nthreads < 1)
        nthreads = 1;
    if (nthreads > n_rows)
        nthreads = n_rows > 0 ? n_rows : 1;
    if (nthreads > 64)
        nthreads = 64;
    for (int t = 0; t < nthreads; ++t)
        set_range((char *)jobs + t * job_size, (int)((long)n_rows * t / nthreads),
                  (int)((long)n_rows * (t + 1) / nthreads));
    run_jobs(thread_fn, jobs, job_size, nthreads);
}

/* Run worker(arg) on min(nthreads, n_items, 64) threads, the calling thread one of them: the workers share arg and
   claim its items one at a time themselves. A thread that cannot be started leaves its share to the others. */
static void run_workers(void *(*worker)(void *), void *arg, int nthreads, int n_items)
{
    if (nthreads > n_items)
        nthreads = n_items;
    if (nthreads > 64)
        nthreads = 64;
    if (nthreads < 1)
        nthreads = 1;
    pthread_t tid[64];
    int started[64] = {0};
    for (int t = 1; t < nthreads; ++t)
        started[t] = pthread_create(&tid[t], NULL, worker, arg) == 0;
    worker(arg);
    for (int t = 1; t < nthreads; ++t)
        if (started[t])
            pthread_join(tid[t], NULL);
}

static void track_set_range(void *job, int row0, int row1)
{
    ((track_job *)job)->row0 = row0;
    ((track_job *)job)->row1 = row1;
}

/* An image's NSUMS sums from its H rows' partial sums, added in row order (so fe_track_level and fe_align's
   evaluations give the same sums). */
static void sum_rows(const double *rows, int H, double out[NSUMS])
{
    memset(out, 0, NSUMS * sizeof(double));
    for (int i = 0; i < H; ++i)
        for (int e = 0; e < NSUMS; ++e)
            out[e] += rows[(size_t)NSUMS * i + e];
}

/* kernels.h. -1 when the row buffer cannot be allocated. */
int fe_track_level(int B, int H, int W, const float *X, const float *I_kf, const float *Wt, const float *depth_ok,
                   const float *I_stack, const double *cam, const double *T, const double *ab,
                   const fe_track_params *params, const unsigned char *active, int nthreads, double *out)
{
    double *rows = (double *)malloc(sizeof(double) * NSUMS * (size_t)B * H);
    if (!rows)
        return -1;
    track_args args = {B, H, W, X, I_kf, Wt, depth_ok, I_stack, cam, T, ab, params->min_z, params->delta,
                       params->want_normal, active, rows};
    for (size_t k = 0; k < (size_t)NSUMS * B * H; ++k)
        rows[k] = NAN; /* rows a thread could not compute (no memory) stay NaN */
    track_job jobs[64];
    for (int t = 0; t < 64; ++t)
        jobs[t].a = &args;
    parallel_rows(track_thread, jobs, sizeof(track_job), B * H, nthreads, track_set_range);
    for (int b = 0; b < B; ++b)
        sum_rows(rows + (size_t)NSUMS * H * b, H, out + NSUMS * (size_t)b);
    free(rows);
    return 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   tau^2 of one pixel of epipolar error: eq. (8) of the paper, tau^2 = (delta_d / delta_lambda)^2 tau_lambda^2
   (LSD-SLAM's back-propagation of one pixel of matching error, Engel et al. 2013); fe_tau2 mirrors
   frontend_eval.frontend.depth_filter.tau2_one_pixel, and fe_depth_search computes it for its measurements. */

/* One pixel: its ray q(rho) = P + rho kt in pixels (times depth) projects at lo and hi to q_xy / q_z (q_z = 0: / 1),
   delta_lambda is their distance and delta_d = hi - lo; where delta_lambda >= min_parallax, both q_z > 0 and
   delta_lambda is finite, min((delta_d / delta_lambda)^2 tau_lambda^2, tau2_max), else tau2_max. */
static inline float tau2_of(float P0, float P1, float P2, float k0, float k1, float k2, float lo, float hi,
                            float tau_l2, float min_parallax, float tau2_max)
{
    const float zl = P2 + k2 * lo, zh = P2 + k2 * hi;
    const float dl = zl != 0.f ? zl : 1.f, dh = zh != 0.f ? zh : 1.f;
    const float dx = (P0 + k0 * hi) / dh - (P0 + k0 * lo) / dl;
    const float dy = (P1 + k1 * hi) / dh - (P1 + k1 * lo) / dl;
    const float ax = fabsf(dx), ay = fabsf(dy), m = ax > ay ? ax : ay;
    const float ms = m > 0.f ? m : 1.f, rx = ax / ms, ry = ay / ms;
    const float d_lambda = m * sqrtf(rx * rx + ry * ry); /* hypot without overflow */
    const int ok = (d_lambda >= min_parallax) & (zl > 0.f) & (zh > 0.f) & (d_lambda - d_lambda == 0.f);
    const float q = (hi - lo) / (ok ? d_lambda : 1.f);
    const float t = q * q * tau_l2;
    return ok ? (t < tau2_max ? t : tau2_max) : tau2_max;
}

HOT static void tau2_planes(int B, size_t N, const float *lo, const float *hi, const float *P, const float *kt,
                            float tl2, float mp, float tmax, float *out)
{
    for (int b = 0; b < B; ++b) {
        const float *restrict l = lo + N * b, *restrict h = hi + N * b;
        const float *restrict P0 = P + 3 * N * b, *restrict P1 = P0 + N, *restrict P2 = P1 + N;
        const float k0 = kt[3 * b], k1 = kt[3 * b + 1], k2 = kt[3 * b + 2];
        float *restrict o = out + N * b;
#pragma GCC ivdep
        for (size_t p = 0; p < N; ++p)
            o[p] = tau2_of(P0[p], P1[p], P2[p], k0, k1, k2, l[p], h[p], tl2, mp, tmax);
    }
}

/* kernels.h. */
int fe_tau2(int B, int H, int W, const float *lo, const float *hi, const float *P, const float *kt,
            const fe_tau2_params *params, float *out)
{
    tau2_planes(B, (size_t)H * W, lo, hi, P, kt, (float)params->tau_lambda2, (float)params->min_parallax,
                (float)params->tau2_max, out);
    return 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   Discrete depth search, patch_depth = "per_pixel": fe_depth_search mirrors
   frontend_eval.frontend.depth_search.discrete_depth_search (_prepare, _box3, _candidate_loop, _ncc; the search
   range depth_filter.search_range) and depth_filter.tau2_one_pixel, all of it per element: the keyframe patch
   statistics and texture test, the search range, the candidate loop, the winner and its tests, and tau^2
   (tau2_of above). The score is the paper's NCC, eq. (6), over the 3x3 patch, or with zero_mean the
   mean-subtracted NCC of REMODE (Pizzoli et al. 2014) and SVO.

   Keyframe side, on the interior pixels: A = a I_kf + b; 3x3 box sums (as depth_search._box3: the three columns
   added left to right, then the three rows top to bottom) of A, A^2, I_kf, I_kf^2; textured where the patch's
   variance of I_kf is at least min_patch_std^2; s_a9 = s_a / 9 and inv_sd_a = 1 / sqrt(max(s_aa - s_a s_a9,
   var_floor)) (zero_mean), else s_a9 = 0 and inv_sd_a = 1 / sqrt(max(s_aa, tiny)).
   Search range lo = max(mu - n_sigma sigma, min_inv_depth), hi = max(mu + n_sigma sigma, lo), span = hi - lo.

   Candidate k of pixel p puts it at inverse depth rho = lo + span k/(n-1); its ray in the current camera's
   grid_sample coordinates is q = P + rho kt (P = Mg (u, v, 1)), g = clamp(q_xy / max(q_z, tiny), -2, 2), pixel
   (g + 1)/2 (size - 1). I_f and a ones image are sampled bilinearly there with zero padding (w and the support s).
   Over the 3x3 patch of every interior pixel: s_b = sum w, s_1 = sum s, s_bb = sum w^2, s_ab = sum w A;
   NCC = (s_ab - s_a9 s_b) / sqrt(max(s_bb - s_b^2/9, var_floor)) * inv_sd_a (zero_mean), else
   s_ab / sqrt(max(s_bb, tiny)) * inv_sd_a; plus min(s_1 - full_support, 0) 1e12 (candidates whose patch leaves
   I_f sink below any NCC). The best score (first maximum) wins; any candidate counts as valid when its score is
   above -1 - 1e-3.

   Out per pixel (the one-pixel border has no measurement): measurement (the winner's rho where has, else mu), has
   (valid, textured, best >= ncc_threshold, and with require_full_range every candidate valid), best NCC (NaN where
   none valid), tau^2 (of the ray Mp (u, v, 1) + rho ktp in pixels, at lo and hi) and failed_match (valid,
   textured, best below the threshold).

   Threads: with at least as many elements as threads each element runs in one thread; else (a single stream) the
   candidates of each element are split over the threads, each keeping its own best, merged in candidate order
   (the first maximum wins, as in one pass): the numbers do not depend on the thread count. */

typedef struct {
    int B, H, W, n;
    const float *I_kf, *I_f, *mu, *sigma;
    const double *ab, *Mg, *ktg, *Mp, *ktp; /* (B,2), (B,9), (B,3), (B,9), (B,3) */
    int zero_mean, require_full_range;
    float min_inv_depth, n_sigma, ncc_threshold, min_var, var_floor, full_support, tau_l2, min_parallax, tau2_max;
    float *measurement, *best_ncc, *tau2;
    unsigned char *has, *failed;
    int next;     /* next element to claim (element threads) */
    int nthreads; /* threads for the candidate split (a single stream) */
} dsearch_args;

typedef struct { /* one element's inputs of the candidate loop */
    const float *A, *s_a9, *inv_sd_a, *I_f, *lo, *span, *P;
    float k0, k1, k2;
} cand_in;

enum { PREP_FLOATS = 10 }; /* per pixel: A, lo, span, hi, P (3), s_a9, inv_sd_a, textured */
enum { CAND_FLOATS = 6 }; /* per pixel: ix, iy, w, support, w^2, w A */

/* A row-major 3x3 float64 matrix as float. */
static void mat3_float(const double *M, float m[9])
{
    for (int k = 0; k < 9; ++k)
        m[k] = (float)M[k];
}

/* A pixel's ray origin P = M (u, v, 1) (depth_search._ray_maps: the rays q(rho) = M (u, v, 1) + rho kt). */
static inline void ray_origin(const float M[9], float u, float v, float P[3])
{
    P[0] = M[0] * u + M[1] * v + M[2];
    P[1] = M[3] * u + M[4] * v + M[5];
    P[2] = M[6] * u + M[7] * v + M[8];
}

/* The sum of a plane over the 3x3 patch at columns j..j+2 of its rows r0, r1, r2, row by row, left to right. */
static inline float sum3x3(const float *r0, const float *r1, const float *r2, int j)
{
    return r0[j] + r0[j + 1] + r0[j + 2] + r1[j] + r1[j + 1] + r1[j + 2] + r2[j] + r2[j + 1] + r2[j + 2];
}

__attribute__((noinline, optimize("no-tree-vectorize"))) static void sample_with_support(
    int n, const float *I, int H, int W, const float *ix, const float *iy, float *w, float *sup)
{
    for (int j = 0; j < n; ++j) {
        const float x = ix[j], y = iy[j];
        const int inside = (x > -1.f) & (x < (float)W) & (y > -1.f) & (y < (float)H); /* some tap inside (not NaN) */
        const float xs = inside ? x : -0.5f, ys = inside ? y : -0.5f;
        const int x0 = (int)(xs + 1.f) - 1, y0 = (int)(ys + 1.f) - 1, x1 = x0 + 1, y1 = y0 + 1; /* floor */
        const float fx1 = (float)x1 - xs, fx0 = xs - (float)x0, fy1 = (float)y1 - ys, fy0 = ys - (float)y0;
        const float mx0 = (float)(x0 >= 0), mx1 = (float)(x1 < W), my0 = (float)(y0 >= 0), my1 = (float)(y1 < H);
        const int cx0 = x0 < 0 ? 0 : x0, cx1 = x1 >= W ? W - 1 : x1, cy0 = y0 < 0 ? 0 : y0, cy1 = y1 >= H ? H - 1 : y1;
        const float nw = fx1 * fy1 * (mx0 * my0), ne = fx0 * fy1 * (mx1 * my0);
        const float sw = fx1 * fy0 * (mx0 * my1), se = fx0 * fy0 * (mx1 * my1);
        const float v = nw * I[cy0 * W + cx0] + ne * I[cy0 * W + cx1] + sw * I[cy1 * W + cx0] + se * I[cy1 * W + cx1];
        const float m = (float)inside;
        w[j] = v * m;
        sup[j] = (nw + ne + sw + se) * m;
    }
}

/* The keyframe side and the rays of element b into prep (PREP_FLOATS planes of N) and its cand_in. */
HOT static void dsearch_prepare(const dsearch_args *D, int b, float *prep, float *sq, cand_in *in)
{
    const int H = D->H, W = D->W, h = H - 2, wi = W - 2;
    const size_t N = (size_t)H * W;
    const float *Ikf = D->I_kf + N * b, *mu = D->mu + N * b, *sg = D->sigma + N * b;
    float *A = prep, *lo = prep + N, *span = prep + 2 * N, *hip = prep + 3 * N;
    float *P0 = prep + 4 * N, *P1 = prep + 5 * N, *P2 = prep + 6 * N;
    float *sa9 = prep + 7 * N, *isd = sa9 + (size_t)h * wi, *tex = isd + (size_t)h * wi;
    const int w2 = W - 2; /* horizontal 3-sums of A, A^2, I_kf, I_kf^2 per row (depth_search._box3's order) */
    float *hA = sq, *hAA = sq + (size_t)H * w2, *hI = sq + 2 * (size_t)H * w2, *hII = sq + 3 * (size_t)H * w2;
    const float ga = (float)D->ab[2 * b], gb = (float)D->ab[2 * b + 1];
    float Mg[9];
    mat3_float(D->Mg + 9 * b, Mg);
    const float nsig = D->n_sigma, mind = D->min_inv_depth;
    for (int i = 0; i < H; ++i) {
        const size_t r = (size_t)i * W;
        const float v = (float)i;
#pragma GCC ivdep
        for (int j = 0; j < W; ++j) {
            const size_t p = r + j;
            const float u = (float)j;
            A[p] = ga * Ikf[p] + gb;
            const float l0 = mu[p] - nsig * sg[p], l = l0 < mind ? mind : l0; /* clamp_min keeps NaN */
            const float h0 = mu[p] + nsig * sg[p], hi = h0 < l ? l : h0;
            lo[p] = l;
            span[p] = hi - l;
            hip[p] = hi;
            float P[3];
            ray_origin(Mg, u, v, P);
            P0[p] = P[0];
            P1[p] = P[1];
            P2[p] = P[2];
        }
        const float *a_ = A + r, *k_ = Ikf + r;
        float *o0 = hA + (size_t)i * w2, *o1 = hAA + (size_t)i * w2, *o2 = hI + (size_t)i * w2, *o3 = hII + (size_t)i * w2;
#pragma GCC ivdep
        for (int j = 0; j < w2; ++j) {
            o0[j] = (a_[j] + a_[j + 1]) + a_[j + 2];
            o1[j] = (a_[j] * a_[j] + a_[j + 1] * a_[j + 1]) + a_[j + 2] * a_[j + 2];
            o2[j] = (k_[j] + k_[j + 1]) + k_[j + 2];
            o3[j] = (k_[j] * k_[j] + k_[j + 1] * k_[j + 1]) + k_[j + 2] * k_[j + 2];
        }
    }
    const float tiny = 1.17549435e-38f, vfl = D->var_floor, minv = D->min_var, zm = D->zero_mean ? 1.f : 0.f;
    const float floor_a = D->zero_mean ? vfl : tiny;
    for (int i = 0; i < h; ++i) {
        const size_t q0 = (size_t)i * w2, q1 = q0 + w2, q2 = q1 + w2, o = (size_t)i * wi;
#pragma GCC ivdep
        for (int j = 0; j < wi; ++j) {
            const float s_a = (hA[q0 + j] + hA[q1 + j]) + hA[q2 + j];
            const float s_aa = (hAA[q0 + j] + hAA[q1 + j]) + hAA[q2 + j];
            const float m = ((hI[q0 + j] + hI[q1 + j]) + hI[q2 + j]) / 9.f;
            const float e2 = ((hII[q0 + j] + hII[q1 + j]) + hII[q2 + j]) / 9.f;
            const float var0 = e2 - m * m, var = var0 < 0.f ? 0.f : var0;
            tex[o + j] = (float)(var >= minv);
            const float s9 = zm * (s_a / 9.f);
            const float va = s_aa - s_a * s9; /* s_aa where not zero_mean */
            sa9[o + j] = s9;
            isd[o + j] = 1.f / sqrtf(va < floor_a ? floor_a : va);
        }
    }
    const double *kt = D->ktg + 3 * b;
    cand_in c = {A, sa9, isd, D->I_f + N * b, lo, span, P0, (float)kt[0], (float)kt[1], (float)kt[2]};
    *in = c;
}

/* Candidates [k0, k1) of one element: best (first maximum), its k, and the lowest score per interior pixel. */
HOT static void dsearch_candidates(const dsearch_args *D, const cand_in *in, int k0c, int k1c, float *best,
                                   float *worst, int *best_k, float *buf)
{
    const int H = D->H, W = D->W, N = H * W, h = H - 2, wi = W - 2, n = D->n;
    float *restrict ix = buf, *restrict iy = buf + N, *restrict wv = buf + 2 * (size_t)N;
    float *restrict sp = buf + 3 * (size_t)N, *restrict w2 = buf + 4 * (size_t)N, *restrict wa = buf + 5 * (size_t)N;
    const float tiny = 1.17549435e-38f, sxw = 0.5f * (float)(W - 1), syh = 0.5f * (float)(H - 1);
    const float zm = D->zero_mean ? 1.f : 0.f, vfloor = D->zero_mean ? D->var_floor : tiny, full = D->full_support;
    const float *restrict P0 = in->P, *restrict P1 = P0 + N, *restrict P2 = P1 + N;
    const float *restrict lo = in->lo, *restrict span = in->span, *restrict A = in->A, *restrict I = in->I_f;
    const float k0 = in->k0, k1 = in->k1, k2 = in->k2;
    for (int p = 0; p < h * wi; ++p) {
        best[p] = -INFINITY;
        worst[p] = INFINITY;
        best_k[p] = 0;
    }
    for (int k = k0c; k < k1c; ++k) {
        const float frac = (float)k / (float)(n - 1);
#pragma GCC ivdep
        for (int p = 0; p < N; ++p) {
            const float rho = lo[p] + span[p] * frac;
            const float qx = P0[p] + rho * k0, qy = P1[p] + rho * k1, qz = P2[p] + rho * k2;
            const float iden = 1.f / (qz > tiny ? qz : tiny);
            float gx = qx * iden, gy = qy * iden;
            gx = gx < -2.f ? -2.f : (gx > 2.f ? 2.f : gx);
            gy = gy < -2.f ? -2.f : (gy > 2.f ? 2.f : gy);
            ix[p] = (gx + 1.f) * sxw;
            iy[p] = (gy + 1.f) * syh;
        }
        sample_with_support(N, I, H, W, ix, iy, wv, sp);
#pragma GCC ivdep
        for (int p = 0; p < N; ++p) {
            w2[p] = wv[p] * wv[p];
            wa[p] = wv[p] * A[p];
        }
        for (int i = 0; i < h; ++i) {
            const float *restrict r0 = wv + (size_t)i * W, *restrict r1 = r0 + W, *restrict r2 = r1 + W;
            const float *restrict s0 = sp + (size_t)i * W, *restrict s1 = s0 + W, *restrict s2 = s1 + W;
            const float *restrict q0 = w2 + (size_t)i * W, *restrict q1 = q0 + W, *restrict q2 = q1 + W;
            const float *restrict a0 = wa + (size_t)i * W, *restrict a1 = a0 + W, *restrict a2 = a1 + W;
            const float *restrict m9 = in->s_a9 + (size_t)i * wi, *restrict sd = in->inv_sd_a + (size_t)i * wi;
            float *restrict bo = best + (size_t)i * wi, *restrict wo = worst + (size_t)i * wi;
            int *restrict ko = best_k + (size_t)i * wi;
#pragma GCC ivdep
            for (int j = 0; j < wi; ++j) {
                const float sb = sum3x3(r0, r1, r2, j), s1s = sum3x3(s0, s1, s2, j);
                const float sbb = sum3x3(q0, q1, q2, j), sab = sum3x3(a0, a1, a2, j);
                const float cov = sab - zm * m9[j] * sb;
                const float vraw = sbb - zm * sb * sb * (1.f / 9.f);
                const float vb = vraw > vfloor ? vraw : vfloor;
                const float pen = s1s - full;
                const float score = cov / sqrtf(vb) * sd[j] + (pen < 0.f ? pen : 0.f) * 1e12f;
                const int upd = score > bo[j];
                bo[j] = upd ? score : bo[j];
                ko[j] = upd ? k : ko[j];
                wo[j] = score < wo[j] ? score : wo[j];
            }
        }
    }
}

/* The winner's tests, the outputs and tau^2 of element b. */
HOT static void dsearch_finish(const dsearch_args *D, int b, const float *prep, const float *best,
                               const float *worst, const int *best_k)
{
    const int H = D->H, W = D->W, h = H - 2, wi = W - 2, n = D->n;
    const size_t N = (size_t)H * W;
    const float *lo = prep + N, *span = prep + 2 * N, *hip = prep + 3 * N, *tex = prep + 7 * N + 2 * (size_t)h * wi;
    const float *mu = D->mu + N * b;
    float *meas = D->measurement + N * b, *ncc = D->best_ncc + N * b, *t2 = D->tau2 + N * b;
    unsigned char *has = D->has + N * b, *fail = D->failed + N * b;
    const float thr = D->ncc_threshold, lim = -1.f - 1e-3f;
    for (size_t p = 0; p < N; ++p) {
        meas[p] = mu[p];
        ncc[p] = NAN;
        has[p] = 0;
        fail[p] = 0;
    }
    for (int i = 1; i < H - 1; ++i)
        for (int j = 1; j < W - 1; ++j) {
            const size_t q = (size_t)(i - 1) * wi + (j - 1), p = (size_t)i * W + j;
            const float bs = best[q];
            const int valid = bs > lim; /* false for NaN (a thread without memory) */
            const int textured = tex[q] != 0.f;
            const int all_valid = !D->require_full_range || worst[q] > lim;
            const int ok = valid && textured && bs >= thr && all_valid;
            const float rho = lo[p] + ((float)best_k[q] / (float)(n - 1)) * span[p];
            meas[p] = ok ? rho : mu[p];
            ncc[p] = valid ? bs : NAN;
            has[p] = (unsigned char)ok;
            fail[p] = (unsigned char)(valid && textured && bs < thr);
        }
    float Mp[9];
    mat3_float(D->Mp + 9 * b, Mp);
    const double *kt = D->ktp + 3 * b;
    const float k0 = (float)kt[0], k1 = (float)kt[1], k2 = (float)kt[2];
    const float tl2 = D->tau_l2, mp = D->min_parallax, tmax = D->tau2_max;
    for (int i = 0; i < H; ++i) {
        const float v = (float)i;
#pragma GCC ivdep
        for (int j = 0; j < W; ++j) {
            const size_t p = (size_t)i * W + j;
            float P[3];
            ray_origin(Mp, (float)j, v, P);
            t2[p] = tau2_of(P[0], P[1], P[2], k0, k1, k2, lo[p], hip[p], tl2, mp, tmax);
        }
    }
}

typedef struct {
    const dsearch_args *D;
    const cand_in *in;
    int k0, k1;
    float *best, *worst, *buf;
    int *best_k;
} cand_job;

static void *cand_thread(void *v)
{
    const cand_job *j = (const cand_job *)v;
    if (j->buf)
        dsearch_candidates(j->D, j->in, j->k0, j->k1, j->best, j->worst, j->best_k, j->buf);
    return NULL;
}

static void *dsearch_thread(void *v) /* whole elements, claimed one at a time */
{
    dsearch_args *D = (dsearch_args *)v;
    const size_t N = (size_t)D->H * D->W, n_in = (size_t)(D->H - 2) * (D->W - 2);
    float *prep = (float *)malloc(sizeof(float) * PREP_FLOATS * N);
    float *buf = (float *)malloc(sizeof(float) * CAND_FLOATS * N);
    float *bw = (float *)malloc(sizeof(float) * 2 * n_in);
    int *bk = (int *)malloc(sizeof(int) * n_in);
    if (prep && buf && bw && bk) {
        for (;;) {
            const int b = __atomic_fetch_add(&D->next, 1, __ATOMIC_RELAXED);
            if (b >= D->B)
                break;
            cand_in in;
            dsearch_prepare(D, b, prep, buf, &in);
            dsearch_candidates(D, &in, 0, D->n, bw, bw + n_in, bk, buf);
            dsearch_finish(D, b, prep, bw, bw + n_in, bk);
        }
    }
    free(prep);
    free(buf);
    free(bw);
    free(bk);
    return NULL;
}

/* One element at a time, its candidates split over nthreads threads and merged in candidate order. */
static int dsearch_split(dsearch_args *D)
{
    const int T = D->nthreads;
    const size_t N = (size_t)D->H * D->W, n_in = (size_t)(D->H - 2) * (D->W - 2);
    float *prep = (float *)malloc(sizeof(float) * PREP_FLOATS * N);
    float *bufs = (float *)malloc(sizeof(float) * CAND_FLOATS * N * T);
    float *bw = (float *)malloc(sizeof(float) * 2 * n_in * T);
    int *bk = (int *)malloc(sizeof(int) * n_in * T);
    int rc = 0;
    if (!prep || !bufs || !bw || !bk) {
        rc = -1;
        goto done;
    }
    for (int b = 0; b < D->B; ++b) {
        cand_in in;
        dsearch_prepare(D, b, prep, bufs, &in);
        cand_job jobs[64];
        for (int t = 0; t < T; ++t) {
            cand_job j = {D, &in, D->n * t / T, D->n * (t + 1) / T, bw + 2 * n_in * t, bw + 2 * n_in * t + n_in,
                          bufs + CAND_FLOATS * N * t, bk + n_in * t};
            jobs[t] = j;
        }
        run_jobs(cand_thread, jobs, sizeof(cand_job), T);
        float *best = jobs[0].best, *worst = jobs[0].worst;
        int *best_k = jobs[0].best_k;
        for (int t = 1; t < T; ++t) /* later candidates replace only a strictly better score */
            for (size_t p = 0; p < n_in; ++p) {
                if (jobs[t].best[p] > best[p]) {
                    best[p] = jobs[t].best[p];
                    best_k[p] = jobs[t].best_k[p];
                }
                if (jobs[t].worst[p] < worst[p])
                    worst[p] = jobs[t].worst[p];
            }
        dsearch_finish(D, b, prep, best, worst, best_k);
    }
done:
    free(prep);
    free(bufs);
    free(bw);
    free(bk);
    return rc;
}

/* kernels.h. The outputs are pre-filled here: an element no thread could get memory for keeps mu, NaN, tau2_max,
   no measurement. -1 when no buffer could be allocated. */
int fe_depth_search(int B, int H, int W, const float *I_kf, const float *I_f, const float *mu, const float *sigma,
                    const double *ab, const double *Mg, const double *ktg, const double *Mp, const double *ktp,
                    const fe_depth_search_params *params, int nthreads, float *measurement, unsigned char *has,
                    float *best_ncc, float *tau2, unsigned char *failed)
{
    const fe_depth_search_params *P = params;
    const int n_samples = P->n_samples;
    const size_t n_all = (size_t)B * H * W;
    for (size_t p = 0; p < n_all; ++p) {
        measurement[p] = mu[p];
        best_ncc[p] = NAN;
        tau2[p] = (float)P->tau2.tau2_max;
        has[p] = 0;
        failed[p] = 0;
    }
    if (nthreads < 1)
        nthreads = 1;
    if (nthreads > 64)
        nthreads = 64;
    dsearch_args D = {B, H, W, n_samples, I_kf, I_f, mu, sigma, ab, Mg, ktg, Mp, ktp, P->zero_mean,
                      P->require_full_range, (float)P->min_inv_depth, (float)P->n_sigma, (float)P->ncc_threshold,
                      (float)P->min_patch_var, (float)P->var_floor, (float)P->full_support,
                      (float)P->tau2.tau_lambda2, (float)P->tau2.min_parallax, (float)P->tau2.tau2_max,
                      measurement, best_ncc, tau2, has, failed, 0, 1};
    if (B < nthreads && n_samples >= 2 * nthreads) {
        D.nthreads = nthreads;
        return dsearch_split(&D);
    }
    run_workers(dsearch_thread, &D, nthreads, B);
    return D.next < B ? -1 : 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   Pyramid levels of the alignment (frontend_eval.frontend.pyramid: build_levels, masked_downsample), used by
   fe_pyramid below.

   level_data: per pixel of one level, ok = ok_in and X = K^-1 (u, v, 1) / mu (the back-projection inside eq. (3)
   of the paper) finite; X (3 planes, 0 where not ok), W_out = ok ? W : 0, ok_out = ok as 0/1, and
   I_stack = [I, fx dI/du, fy dI/dv] with central differences (I[u+1] - I[u-1]) / 2, 0 on the border.
   level_down: the 2x2 child level: I_f, I_kf by block means; mu and W by means over the children with ok;
   ok_child = any child ok (odd last row / column dropped). */

HOT static int level_data(int B, int H, int W, const float *I_f, const float *mu, const float *ok_in,
                          const float *Wt, const double *cam, float *X, float *I_stack, float *W_out, float *ok_out)
{
    const size_t N = (size_t)H * W;
    for (int b = 0; b < B; ++b) {
        const double *c = cam + 5 * b;
        const float fx = (float)c[0], s = (float)c[1], cx = (float)c[2], fy = (float)c[3], cy = (float)c[4];
        const float *I = I_f + N * b, *m = mu + N * b, *o = ok_in + N * b, *w = Wt + N * b;
        float *X0 = X + 3 * N * b, *X1 = X0 + N, *X2 = X1 + N;
        float *S0 = I_stack + 3 * N * b, *S1 = S0 + N, *S2 = S1 + N, *wo = W_out + N * b, *oo = ok_out + N * b;
        for (int i = 0; i < H; ++i) {
            const float ry = ((float)i - cy) / fy;
            const size_t r = (size_t)i * W;
#pragma GCC ivdep
            for (int j = 0; j < W; ++j) { /* branch-free, so that it vectorises; (x - x == 0) is isfinite(x) */
                const size_t p = r + j;
                const float rx = ((float)j - cx - s * ry) / fx;
                const int od = o[p] != 0.f;
                const float id = 1.f / (od ? m[p] : 1.f);
                const float x = rx * id, y = ry * id, z = id;
                const int ok = od & (x - x == 0.f) & (y - y == 0.f) & (z - z == 0.f);
                X0[p] = ok ? x : 0.f;
                X1[p] = ok ? y : 0.f;
                X2[p] = ok ? z : 0.f;
                wo[p] = ok ? w[p] : 0.f;
                oo[p] = (float)ok;
            }
            memcpy(S0 + r, I + r, sizeof(float) * (size_t)W);
            S1[r] = 0.f;
            S1[r + W - 1] = 0.f;
#pragma GCC ivdep
            for (int j = 1; j < W - 1; ++j)
                S1[r + j] = fx * (0.5f * (I[r + j + 1] - I[r + j - 1]));
            if (i > 0 && i < H - 1) {
#pragma GCC ivdep
                for (int j = 0; j < W; ++j)
                    S2[r + j] = fy * (0.5f * (I[r + j + W] - I[r + j - W]));
            } else {
                memset(S2 + r, 0, sizeof(float) * (size_t)W);
            }
        }
    }
    return 0;
}

HOT static int level_down(int B, int H, int W, const float *I_f, const float *I_kf, const float *mu,
                          const float *Wt, const float *ok, float *I_f2, float *I_kf2, float *mu2, float *W2,
                          float *ok2)
{
    const int h = H / 2, w = W / 2;
    const size_t N = (size_t)H * W, n = (size_t)h * w;
    for (int b = 0; b < B; ++b) {
        for (int i = 0; i < h; ++i) {
            for (int j = 0; j < w; ++j) {
                const size_t p00 = N * b + (size_t)(2 * i) * W + 2 * j, p10 = p00 + W, p01 = p00 + 1, p11 = p10 + 1;
                const size_t q = n * b + (size_t)i * w + j;
                I_f2[q] = 0.25f * (I_f[p00] + I_f[p10] + I_f[p01] + I_f[p11]);
                I_kf2[q] = 0.25f * (I_kf[p00] + I_kf[p10] + I_kf[p01] + I_kf[p11]);
                const float o00 = ok[p00] != 0.f, o10 = ok[p10] != 0.f, o01 = ok[p01] != 0.f, o11 = ok[p11] != 0.f;
                const float cnt = 0.25f * (o00 + o10 + o01 + o11);
                const float sm = 0.25f * ((o00 != 0.f ? mu[p00] : 0.f) + (o10 != 0.f ? mu[p10] : 0.f) +
                                          (o01 != 0.f ? mu[p01] : 0.f) + (o11 != 0.f ? mu[p11] : 0.f));
                const float sw = 0.25f * ((o00 != 0.f ? Wt[p00] : 0.f) + (o10 != 0.f ? Wt[p10] : 0.f) +
                                          (o01 != 0.f ? Wt[p01] : 0.f) + (o11 != 0.f ? Wt[p11] : 0.f));
                mu2[q] = cnt > 0.f ? sm / cnt : 0.f;
                W2[q] = cnt > 0.f ? sw / cnt : 0.f;
                ok2[q] = cnt > 0.f ? 1.f : 0.f;
            }
        }
    }
    return 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   The whole coarse-to-fine alignment of every element: fe_align mirrors frontend_eval.frontend.solver's
   align_pyramid and align_level (as tracking.track calls them), the Gauss-Newton / Levenberg-Marquardt controller
   minimising eq. (5) of the paper (LM with DSO's lambda schedule), with photometric.normal_equations,
   solver.damped_step and geometry.se3_exp, so that an iteration costs no host round trip. Each element is
   independent: its iterations, steps and convergence are its own, so the elements are shared out over the threads
   (claimed one at a time), and an element's numbers do not depend on which thread ran it or how many there were. Per
   evaluation the element's rows are summed in row order exactly as fe_track_level does, so each evaluation gives the
   same sums as fe_track_level on that element. */

typedef struct {
    int B, C, L;
    const fe_align_level *levels; /* (L,), level 0 = finest */
    const double *T0, *ab0;       /* (C, B, 4, 4), (C, B, 2): the starts (already finite) */
    const unsigned char *active;  /* (C, B) */
    fe_align_params prm;
    double *T_out, *ab_out, *stats; /* (B, 16), (B, 2), (B, 4): cost, |V|, sum W|r| / |V|, cost of the start */
    int64_t *iters_out;
    int *sel_out;
    double *sums_out; /* (B, NSUMS): the sums at the returned pose at level 0, normal equations included */
    int next; /* next element to claim */
    int failed; /* a buffer could not be allocated */
} align_args;

/* One evaluation of element b at level l: the NSUMS sums of fe_track_level for that element. */
static void eval_element(const align_args *A, int l, int b, const double *T, const double *ab, int want_normal,
                         double *rows, double *out)
{
    const fe_align_level *lv = A->levels + l;
    const int H = lv->H, W = lv->W;
    const size_t N = (size_t)H * W;
    double T12[12];
    for (int k = 0; k < 12; ++k)
        T12[k] = T[k]; /* rows 0..2 of the 4x4 */
    track_args args = {1, H, W, lv->X + 3 * N * b, lv->I_kf + N * b, lv->Wt + N * b, lv->depth_ok + N * b,
                       lv->I_stack + 3 * N * b, lv->cam + 5 * (size_t)b, T12, ab, A->prm.min_z, A->prm.delta,
                       want_normal, NULL, rows};
    for (size_t k = 0; k < (size_t)NSUMS * H; ++k)
        rows[k] = NAN;
    track_rows(&args, 0, H);
    sum_rows(rows, H, out);
}

/* The data term's normaliser: |D| (by_depth) or |V| (photometric.normaliser). */
static inline double normaliser_of(const double *S, int by_depth)
{
    return by_depth ? S[48] : S[45];
}

/* Eq. (5) from the sums: sum_V W huber / |V| + w[(a-1)^2 + b^2] (by_depth 0), or with the pixels that left V
   charged huber(delta) = delta^2 / 2, (sum_V W huber + delta^2/2 sum_{D\V} W) / |D| + w[...] (by_depth 1); inf where
   |V| = 0 (photometric.photometric_objective). */
static double cost_of(const double *S, const double *ab, const fe_align_params *P)
{
    if (!(S[45] > 0.0))
        return INFINITY;
    const double data = P->by_depth ? S[46] + 0.5 * P->delta * P->delta * S[49] : S[46];
    return data / normaliser_of(S, P->by_depth) + P->w_affine * ((ab[0] - 1.0) * (ab[0] - 1.0) + ab[1] * ab[1]);
}

/* H = delta A_8x8 / n + 2w E_ab, g = delta A_:8,8 / n + 2w (a-1, b), n = |V| or |D| (the system of
   photometric.normal_equations). */
static void system_of(const double *S, const double *ab, const fe_align_params *P, double Hm[64], double g[8])
{
    const double delta = P->delta, w_affine = P->w_affine;
    double A[9][9];
    int e = 0;
    for (int p = 0; p < 9; ++p)
        for (int q = p; q < 9; ++q, ++e)
            A[p][q] = A[q][p] = S[e];
    const double n = normaliser_of(S, P->by_depth);
    const double s = delta / (n > 1.0 ? n : 1.0);
    for (int p = 0; p < 8; ++p) {
        for (int q = 0; q < 8; ++q)
            Hm[8 * p + q] = A[p][q] * s;
        g[p] = A[p][8] * s;
    }
    const double w2 = 2.0 * w_affine;
    Hm[8 * 6 + 6] += w2;
    Hm[8 * 7 + 7] += w2;
    g[6] += w2 * (ab[0] - 1.0);
    g[7] += w2 * ab[1];
}

/* x = -(H + diag(lam d + eps))^-1 g by LU with partial pivoting (as LAPACK's gesv); 0 where singular or not
   finite (solver.damped_step). */
static void damped_step(const double Hm[64], const double g[8], double lam, double x[8])
{
    double M[8][8], r[8];
    double dmax = 0.0;
    for (int p = 0; p < 8; ++p) {
        const double d = fabs(Hm[9 * p]);
        dmax = d > dmax ? d : dmax;
    }
    const double eps = 1e-12 * (dmax > 1e-30 ? dmax : 1e-30);
    for (int p = 0; p < 8; ++p) {
        for (int q = 0; q < 8; ++q)
            M[p][q] = Hm[8 * p + q];
        M[p][p] += Hm[9 * p] * lam + eps;
        r[p] = g[p];
    }
    for (int k = 0; k < 8; ++k) {
        int piv = k;
        double best = fabs(M[k][k]);
        for (int i = k + 1; i < 8; ++i)
            if (fabs(M[i][k]) > best) {
                best = fabs(M[i][k]);
                piv = i;
            }
        if (M[piv][k] == 0.0) {
            memset(x, 0, 8 * sizeof(double));
            return;
        }
        if (piv != k) {
            for (int q = 0; q < 8; ++q) {
                const double t = M[k][q];
                M[k][q] = M[piv][q];
                M[piv][q] = t;
            }
            const double t = r[k];
            r[k] = r[piv];
            r[piv] = t;
        }
        for (int i = k + 1; i < 8; ++i) {
            const double f = M[i][k] / M[k][k];
            for (int q = k + 1; q < 8; ++q)
                M[i][q] -= f * M[k][q];
            r[i] -= f * r[k];
        }
    }
    int finite = 1;
    for (int k = 7; k >= 0; --k) {
        double s = r[k];
        for (int q = k + 1; q < 8; ++q)
            s -= M[k][q] * x[q];
        x[k] = s / M[k][k];
    }
    for (int k = 0; k < 8; ++k) {
        x[k] = -x[k];
        finite &= isfinite(x[k]) != 0;
    }
    if (!finite)
        memset(x, 0, 8 * sizeof(double));
}

/* SE(3) exponential of (v, omega) (geometry.se3_exp): -> T (4x4 row-major). */
static void se3_exp(const double xi[6], double T[16])
{
    const double *v = xi, *w = xi + 3;
    const double t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = sqrt(t2);
    const double A = t > 0.0 ? sin(t) / t : 1.0;
    const double h = 0.5 * t, sh = h > 0.0 ? sin(h) / h : 1.0;
    const double Bc = 0.5 * sh * sh;
    const double Cc = t2 < 1e-4 ? 1.0 / 6 - t2 / 120 * (1 - t2 / 42) : (t - sin(t)) / (t2 * t);
    const double Wm[3][3] = {{0.0, -w[2], w[1]}, {w[2], 0.0, -w[0]}, {-w[1], w[0], 0.0}};
    double W2[3][3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            W2[i][j] = Wm[i][0] * Wm[0][j] + Wm[i][1] * Wm[1][j] + Wm[i][2] * Wm[2][j];
    for (int i = 0; i < 3; ++i) {
        double tv = v[i];
        for (int j = 0; j < 3; ++j) {
            T[4 * i + j] = A * Wm[i][j] + Bc * W2[i][j] + (i == j ? 1.0 : 0.0);
            tv += (Bc * Wm[i][j] + Cc * W2[i][j]) * v[j];
        }
        T[4 * i + 3] = tv;
    }
    T[12] = T[13] = T[14] = 0.0;
    T[15] = 1.0;
}

static void mat4_mul(const double *X, const double *Y, double *Z)
{
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j)
            Z[4 * i + j] = X[4 * i] * Y[j] + X[4 * i + 1] * Y[4 + j] + X[4 * i + 2] * Y[8 + j] + X[4 * i + 3] * Y[12 + j];
}

/* solver.align_level for one element at level l: T (16), ab (2), S (NSUMS, the sums at T, ab) updated in place; returns
   the cost at the returned state and adds the iterations used to *iters. With T_start (and check_levels), the level
   first goes back to the pyramid's start pose where that is cheaper here (solver._checked_start: the start's pose
   with the a, b so far), which costs one evaluation more. */
static double align_element_level(const align_args *A, int l, int b, int active, double *T, double *ab, double *S,
                                  double *rows, int64_t *iters, const double *T_start)
{
    const fe_align_params *P = &A->prm;
    eval_element(A, l, b, T, ab, 1, rows, S);
    double cost = cost_of(S, ab, P);
    if (T_start && P->check_levels) {
        double S_start[NSUMS];
        eval_element(A, l, b, T_start, ab, 0, rows, S_start);
        if (cost_of(S_start, ab, P) < cost) {
            memcpy(T, T_start, 16 * sizeof(double));
            eval_element(A, l, b, T, ab, 1, rows, S);
            cost = cost_of(S, ab, P);
        }
    }
    const int n_iter = A->levels[l].n_iter;
    if (!(active && S[45] > 0.0) || n_iter == 0)
        return cost;
    double lam = P->lm ? P->lambda0 : 0.0;
    double Hm[64], g[8], delta[8], dT[16], T_new[16], ab_new[2], S_new[NSUMS];
    system_of(S, ab, P, Hm, g);
    for (int it = 0; it < n_iter; ++it) {
        damped_step(Hm, g, lam, delta);
        se3_exp(delta, dT);
        mat4_mul(dT, T, T_new);
        ab_new[0] = ab[0] + delta[6];
        ab_new[1] = ab[1] + delta[7];
        eval_element(A, l, b, T_new, ab_new, 1, rows, S_new);
        const double cost_n = cost_of(S_new, ab_new, P);
        const int accept = cost_n <= cost && S_new[45] > 0.0 && isfinite(cost_n);
        const double rel_dec = (cost - cost_n) / (cost > 1e-30 ? cost : 1e-30);
        *iters += 1;
        double nrm = 0.0;
        for (int k = 0; k < 8; ++k)
            nrm += delta[k] * delta[k];
        const int step_small = sqrt(nrm) < P->step_tol;
        if (accept) {
            memcpy(T, T_new, sizeof T_new);
            ab[0] = ab_new[0];
            ab[1] = ab_new[1];
            cost = cost_n;
            memcpy(S, S_new, sizeof S_new);
        }
        int done;
        if (P->lm) {
            lam = accept ? lam * 0.5 : lam * 4.0;
            done = step_small || (accept && rel_dec < P->rel_cost_tol) || lam > 1e8;
        } else {
            done = step_small || !accept || rel_dec < P->rel_cost_tol;
        }
        if (done)
            break;
        if (accept)
            system_of(S, ab, P, Hm, g);
    }
    return cost;
}

/* track()'s alignment of element b: the C starts on the coarsest n_multi levels, the start of lowest cost there
   (np.argmin: the first minimum, a NaN wins) on the finer levels, each level below the coarsest checked against
   the start (align_element_level's T_start); then the cost of the chosen start at level 0. */
static void align_element(align_args *A, int b, double *rows)
{
    const int B = A->B, C = A->C, L = A->L;
    const int n_multi = C > 1 ? A->prm.n_multi : 0;
    double T[16], ab[2], S[NSUMS];
    int64_t iters = 0;
    int sel = 0;
    if (n_multi > 0) {
        double best = 0.0;
        int have = 0;
        for (int c = 0; c < C; ++c) {
            double Tc[16], abc[2], cost = INFINITY;
            memcpy(Tc, A->T0 + 16 * ((size_t)c * B + b), sizeof Tc);
            memcpy(abc, A->ab0 + 2 * ((size_t)c * B + b), sizeof abc);
            const int act = A->active[(size_t)c * B + b];
            const double *start = A->T0 + 16 * ((size_t)c * B + b);
            for (int k = 0; k < n_multi && k < L; ++k)
                cost = align_element_level(A, L - 1 - k, b, act, Tc, abc, S, rows, &iters, k > 0 ? start : NULL);
            if (!act)
                cost = INFINITY;
            const int better = !have || (!isnan(best) && (isnan(cost) || cost < best));
            if (better) {
                best = cost;
                sel = c;
                have = 1;
                memcpy(T, Tc, sizeof T);
                memcpy(ab, abc, sizeof ab);
            }
        }
    } else {
        memcpy(T, A->T0 + 16 * (size_t)b, sizeof T);
        memcpy(ab, A->ab0 + 2 * (size_t)b, sizeof ab);
    }
    const int act = A->active[(size_t)sel * B + b];
    double cost = INFINITY;
    int ran0 = 0;
    const double *start = A->T0 + 16 * ((size_t)sel * B + b);
    for (int l = L - 1 - n_multi; l >= 0; --l) {
        cost = align_element_level(A, l, b, act, T, ab, S, rows, &iters, l < L - 1 ? start : NULL);
        ran0 = l == 0;
    }
    /* the final cost as track() reports it: at the float32 pose and a, b (the kernel rounds T and ab to float, so
       S, the sums of the last accepted step at level 0, is already at that pose) */
    const double abf[2] = {(double)(float)ab[0], (double)(float)ab[1]};
    if (!ran0) /* level 0 was a multistart level: S holds the last start's sums, not the chosen one's */
        eval_element(A, 0, b, T, ab, 1, rows, S);
    (void)cost;
    double *st = A->stats + 4 * (size_t)b;
    st[0] = cost_of(S, abf, &A->prm);
    st[1] = S[45];
    st[2] = S[47] / (S[45] > 1.0 ? S[45] : 1.0);
    const double *T0 = A->T0 + 16 * ((size_t)sel * B + b), *ab0 = A->ab0 + 2 * ((size_t)sel * B + b);
    double S0[NSUMS];
    eval_element(A, 0, b, T0, ab0, 0, rows, S0);
    st[3] = cost_of(S0, ab0, &A->prm);
    memcpy(A->T_out + 16 * (size_t)b, T, sizeof T);
    memcpy(A->ab_out + 2 * (size_t)b, ab, sizeof ab);
    A->iters_out[b] = iters;
    A->sel_out[b] = sel;
    memcpy(A->sums_out + (size_t)NSUMS * b, S, sizeof S);
}

static void *align_thread(void *p)
{
    align_args *A = (align_args *)p;
    int Hmax = 1;
    for (int l = 0; l < A->L; ++l)
        Hmax = A->levels[l].H > Hmax ? A->levels[l].H : Hmax;
    double *rows = (double *)malloc(sizeof(double) * NSUMS * (size_t)Hmax);
    if (!rows) {
        __atomic_store_n(&A->failed, 1, __ATOMIC_RELAXED);
        return NULL;
    }
    for (;;) {
        const int b = __atomic_fetch_add(&A->next, 1, __ATOMIC_RELAXED);
        if (b >= A->B)
            break;
        align_element(A, b, rows);
    }
    free(rows);
    return NULL;
}

/* kernels.h. -1 when no thread could allocate its row buffer (one that cannot leaves its elements to the
   others). */
int fe_align(int B, int C, int L, const fe_align_level *levels, const double *T0, const double *ab0,
             const unsigned char *active, const fe_align_params *params, int nthreads, double *T_out,
             double *ab_out, double *stats, int64_t *iters_out, int *sel_out, double *sums_out)
{
    align_args A = {B, C, L, levels, T0, ab0, active, *params, T_out, ab_out, stats, iters_out, sel_out, sums_out,
                    0, 0};
    for (size_t k = 0; k < (size_t)NSUMS * B; ++k)
        sums_out[k] = NAN;
    for (size_t k = 0; k < (size_t)16 * B; ++k)
        T_out[k] = NAN;
    for (size_t k = 0; k < (size_t)2 * B; ++k)
        ab_out[k] = NAN;
    for (size_t k = 0; k < (size_t)4 * B; ++k)
        stats[k] = NAN;
    run_workers(align_thread, &A, nthreads, B);
    return A.next < B ? -1 : 0; /* no thread had a buffer */
}

/* ---------------------------------------------------------------------------------------------------------------
   All pyramid levels of the alignment in one call: fe_pyramid mirrors frontend_eval.frontend.pyramid's
   build_levels, valid_inverse_depth and median_depth, the weight clean-up in tracking.track and the frame's
   intensity std there; elements shared out over the threads.
   Level 0: ok = mu finite and > 0, mu_0 = ok ? mu : 0, W_0 = W finite ? max(W, 0) : 0; then level_data per
   level and level_down between levels. ptrs (L, 9) per level: I_f, I_kf, mu, W, ok (the level's inputs; at
   level 0 I_f, I_kf are the caller's images and mu, W, ok are filled here), X, I_stack, W_out, ok_out.
   stats (B, 3): pixels with ok_out at level 0, the lower median of their depth 1/mu (NaN where none), and the
   std (n - 1) of I_f. */

/* The k-th smallest (0-based) of n positive floats by a radix select on their bit patterns (which sort like the
   values for positive floats): three histogram passes of 12, 12 and 8 bits, no data-dependent branches. */
static float kth_smallest_positive(const float *a, int n, int k, unsigned *hist)
{
    uint32_t prefix = 0, mask = 0;
    const int shifts[3] = {20, 8, 0}, widths[3] = {12, 12, 8};
    for (int pass = 0; pass < 3; ++pass) {
        const int sh = shifts[pass], nb = 1 << widths[pass];
        memset(hist, 0, sizeof(unsigned) * (size_t)nb);
        for (int i = 0; i < n; ++i) {
            uint32_t u;
            memcpy(&u, a + i, 4);
            if ((u & mask) == prefix)
                ++hist[(u >> sh) & (uint32_t)(nb - 1)];
        }
        int bin = 0;
        while (bin < nb - 1 && (unsigned)k >= hist[bin])
            k -= (int)hist[bin++];
        prefix |= (uint32_t)bin << sh;
        mask |= (uint32_t)(nb - 1) << sh;
    }
    float v;
    memcpy(&v, &prefix, 4);
    return v;
}

typedef struct {
    int B, H, W, L;
    const fe_pyramid_level *levels;
    const float *mu, *Wt;
    double *stats;
    int next;
} pyramid_args;

static void pyramid_element(const pyramid_args *A, int b, float *scratch, unsigned *hist)
{
    int H = A->H, W = A->W;
    const size_t N0 = (size_t)H * W;
    const fe_pyramid_level *lv0 = A->levels;
    {
        const float *m = A->mu + N0 * b, *w = A->Wt + N0 * b;
        float *mu0 = lv0->mu + N0 * b, *w0 = lv0->Wt + N0 * b, *ok0 = lv0->ok + N0 * b;
#pragma GCC ivdep
        for (size_t k = 0; k < N0; ++k) {
            const int ok = (m[k] - m[k] == 0.f) & (m[k] > 0.f);
            mu0[k] = ok ? m[k] : 0.f;
            ok0[k] = (float)ok;
            w0[k] = (w[k] - w[k] == 0.f) & (w[k] > 0.f) ? w[k] : 0.f;
        }
    }
    for (int l = 0; l < A->L; ++l) {
        const fe_pyramid_level *lv = A->levels + l;
        const size_t N = (size_t)H * W;
        const float *If = lv->I_f + N * b, *Ikf = lv->I_kf + N * b;
        const float *mu = lv->mu + N * b, *w = lv->Wt + N * b, *ok = lv->ok + N * b;
        level_data(1, H, W, If, mu, ok, w, lv->cam + 5 * (size_t)b, lv->X + 3 * N * b, lv->I_stack + 3 * N * b,
                   lv->Wt_out + N * b, lv->ok_out + N * b);
        if (l + 1 < A->L) {
            const fe_pyramid_level *lc = lv + 1;
            const size_t n = (size_t)(H / 2) * (W / 2);
            level_down(1, H, W, If, Ikf, mu, w, ok, lc->I_f + n * b, lc->I_kf + n * b, lc->mu + n * b,
                       lc->Wt + n * b, lc->ok + n * b);
        }
        H /= 2;
        W /= 2;
    }
    const float *ok_out = lv0->ok_out + N0 * b, *mu0 = lv0->mu + N0 * b, *If = lv0->I_f + N0 * b;
    int n = 0;
    for (size_t k = 0; k < N0; ++k)
        if (ok_out[k] != 0.f)
            scratch[n++] = 1.f / mu0[k];
    double *st = A->stats + 3 * (size_t)b;
    st[0] = n;
    st[1] = n > 0 ? kth_smallest_positive(scratch, n, (n - 1) / 2, hist) : NAN;
    double sum[8] = {0}, sq[8] = {0}; /* independent partial sums (vectorised), then in order */
    size_t k = 0;
    for (; k + 8 <= N0; k += 8)
        for (int l = 0; l < 8; ++l) {
            sum[l] += If[k + l];
            sq[l] += (double)If[k + l] * If[k + l];
        }
    for (; k < N0; ++k) {
        sum[0] += If[k];
        sq[0] += (double)If[k] * If[k];
    }
    double s1 = 0.0, s2 = 0.0;
    for (int l = 0; l < 8; ++l) {
        s1 += sum[l];
        s2 += sq[l];
    }
    const double var = (s2 - s1 * s1 / (double)N0) / (double)(N0 - 1);
    st[2] = N0 > 1 ? sqrt(var > 0.0 ? var : 0.0) : NAN;
}

static void *pyramid_thread(void *v)
{
    pyramid_args *A = (pyramid_args *)v;
    float *scratch = (float *)malloc(sizeof(float) * (size_t)A->H * A->W);
    unsigned *hist = (unsigned *)malloc(sizeof(unsigned) * 4096);
    if (!scratch || !hist) {
        free(scratch);
        free(hist);
        return NULL;
    }
    for (;;) {
        const int b = __atomic_fetch_add(&A->next, 1, __ATOMIC_RELAXED);
        if (b >= A->B)
            break;
        pyramid_element(A, b, scratch, hist);
    }
    free(scratch);
    free(hist);
    return NULL;
}

/* kernels.h. -1 when no thread could allocate its scratch buffer. */
int fe_pyramid(int B, int H, int W, int L, const fe_pyramid_level *levels, const float *mu, const float *Wt,
               int nthreads, double *stats)
{
    pyramid_args A = {B, H, W, L, levels, mu, Wt, stats, 0};
    run_workers(pyramid_thread, &A, nthreads, B);
    return A.next < B ? -1 : 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   Posterior update: fe_posterior mirrors frontend_eval.frontend.depth_filter.update_posterior with
   vogiatzis_update (scalar z_range), one pass per pixel: the Gaussian x Beta approximation of the posterior of
   eq. (4)'s inlier / outlier model, eq. (7) of the paper (Vogiatzis & Hernandez 2011, as SVO updates it).
   has = has_in & x, tau2 finite & tau2 > 0; where has, the Gaussian x Beta update of the module docstring there,
   else the state unchanged; then with penalty, beta += 1 where (failed ? failed : 1) and not has.
   C1, C2 are the same sigmoids of d = log C1 - log C2 = log(a / b) + log N(x; mu, sigma2 + tau2) + log z_range
   (log(a + b) cancels), evaluated from one exp of -|d|. Clamps keep NaN (as torch.clamp_min does). */

#define CLAMP_MIN(v, lo) ((v) < (lo) ? (lo) : (v))

typedef struct {
    size_t n;
    const float *mu, *s2, *a, *b, *x, *tau2;
    const unsigned char *has, *failed;
    float log_zr, min_s2, min_ab;
    int penalty;
    float *mu_o, *s2_o, *a_o, *b_o;
    size_t p0, p1;
} posterior_job;

HOT static void posterior_range(const posterior_job *J)
{
    const float half_log_2pi = 0.91893853320467274178f, tiny = 1.17549435e-38f;
    for (size_t p = J->p0; p < J->p1; ++p) {
        const float mu = J->mu[p], s2 = J->s2[p], a = J->a[p], b = J->b[p], x = J->x[p], t2 = J->tau2[p];
        const int has = J->has[p] && isfinite(x) && isfinite(t2) && t2 > 0.f;
        float mu_n = mu, s2_n = s2, a_n = a, b_n = b;
        if (has) {
            const float s2g = 1.f / (1.f / s2 + 1.f / t2);
            const float m = s2g * (mu / s2 + x / t2);
            const float A = a + b, var_pred = s2 + t2, dx = x - mu;
            const float d = logf(a / b) - half_log_2pi - 0.5f * logf(var_pred) - 0.5f * dx * dx / var_pred + J->log_zr;
            const float e = expf(-fabsf(d)); /* in (0, 1] */
            const float big = 1.f / (1.f + e), small = e / (1.f + e);
            const float c1 = d >= 0.f ? big : small, c2 = d >= 0.f ? small : big;
            const float f = (c1 * (a + 1.f) + c2 * a) / (A + 1.f);
            const float denom = (A + 1.f) * (A + 1.f) * (A + 2.f);
            const float v = c1 * (a + 1.f) * b / denom + c2 * a * (b + 1.f) / denom + c1 * c2 / ((A + 1.f) * (A + 1.f));
            mu_n = c1 * m + c2 * mu;
            const float s2v = c1 * (s2g + (m - mu_n) * (m - mu_n)) + c2 * (s2 + (mu - mu_n) * (mu - mu_n));
            s2_n = CLAMP_MIN(s2v, J->min_s2);
            const float nn = f * (1.f - f) / CLAMP_MIN(v, tiny) - 1.f;
            const float n = CLAMP_MIN(nn, J->min_ab);
            a_n = CLAMP_MIN(f * n, J->min_ab);
            b_n = CLAMP_MIN((1.f - f) * n, J->min_ab);
        }
        if (J->penalty && !has && (!J->failed || J->failed[p]))
            b_n += 1.f;
        J->mu_o[p] = mu_n;
        J->s2_o[p] = s2_n;
        J->a_o[p] = a_n;
        J->b_o[p] = b_n;
    }
}

static void *posterior_thread(void *v)
{
    posterior_range((const posterior_job *)v);
    return NULL;
}

/* kernels.h. failed NULL: every pixel without a measurement is penalised. */
int fe_posterior(size_t n, const float *mu, const float *s2, const float *a, const float *b, const float *x,
                 const float *tau2, const unsigned char *has, const unsigned char *failed,
                 const fe_posterior_params *params, int nthreads, float *mu_o, float *s2_o, float *a_o,
                 float *b_o)
{
    if (nthreads < 1)
        nthreads = 1;
    if (nthreads > 64)
        nthreads = 64;
    posterior_job jobs[64];
    for (int t = 0; t < nthreads; ++t) {
        posterior_job j = {n, mu, s2, a, b, x, tau2, has, failed, logf((float)params->z_range),
                           (float)params->min_sigma2, (float)params->min_ab, params->penalty, mu_o, s2_o, a_o, b_o,
                           n * t / nthreads, n * (t + 1) / nthreads};
        jobs[t] = j;
    }
    run_jobs(posterior_thread, jobs, sizeof(posterior_job), nthreads);
    return 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   Class labels of a (C, N) score map: fe_argmax_classes mirrors frontend_eval.frontend.semantic_fusion.class_labels
   (torch's max(0).indices): the first class of highest score per pixel, as uint8, the labels of the keyframe's
   fused class probabilities (eq. (9) of the paper). A NaN score never wins (torch would pick it; class scores
   are finite). */

HOT static void argmax_planes(int C, size_t N, const float *p, float *best, unsigned char *out)
{
    memcpy(best, p, sizeof(float) * N);
    memset(out, 0, N);
    for (int c = 1; c < C; ++c) {
        const float *pc = p + (size_t)c * N;
        const unsigned char cc = (unsigned char)c;
#pragma GCC ivdep
        for (size_t k = 0; k < N; ++k) {
            const int upd = pc[k] > best[k];
            best[k] = upd ? pc[k] : best[k];
            out[k] = upd ? cc : out[k];
        }
    }
}

/* kernels.h. */
int fe_argmax_classes(int C, size_t N, const float *p, float *best, unsigned char *out)
{
    argmax_planes(C, N, p, best, out);
    return 0;
}

/* ---------------------------------------------------------------------------------------------------------------
   The plane sweep (frontend_eval.mvs.plane_sweep): fe_sweep_grid mirrors warp_to_reference's grid (the sampling
   itself stays torch's grid_sample), fe_sweep_scores the loop body of sweep (zncc over box_mean window means, the
   whole-window-inside test, the sums and counts). The float32 operations are torch's, one for one and in its order
   (a Python scalar taken as float32, as torch takes it). The window sums are float64 sums of the float32 values
   rounded once to float32, as OpenCV's box filter does for float32 images (it sums in float64): where the float64
   sums are exact, as they are for intensities in [0, 1], they are the box filter's to the bit. */

typedef struct {
    int D, H, W;
    const float *Ap, *b, *planes;
    float *grid, *inside;
    int next;
} sweep_grid_args;

HOT static void sweep_grid_plane(const sweep_grid_args *A, int d)
{
    const size_t N = (size_t)A->H * A->W;
    const float rho = A->planes[d], b0 = rho * A->b[0], b1 = rho * A->b[1], b2 = rho * A->b[2];
    const float sx = (float)(2.0 / (A->W - 1)), sy = (float)(2.0 / (A->H - 1)), min_z = (float)1e-9;
    const float *A0 = A->Ap, *A1 = A->Ap + N, *A2 = A->Ap + 2 * N;
    float *g = A->grid + 2 * N * (size_t)d, *in = A->inside + N * (size_t)d;
#pragma GCC ivdep
    for (size_t p = 0; p < N; ++p) {
        const float q0 = A0[p] + b0, q1 = A1[p] + b1, z = A2[p] + b2;
        const int front = z > min_z;
        const float den = front ? z : 1.0f;
        const float gx = (q0 / den) * sx - 1.0f, gy = (q1 / den) * sy - 1.0f;
        const int ok = front & (fabsf(gx) <= 1.0f) & (fabsf(gy) <= 1.0f);
        g[2 * p] = ok ? gx : 2.0f;
        g[2 * p + 1] = ok ? gy : 2.0f;
        in[p] = ok ? 1.0f : 0.0f;
    }
}

static void *sweep_grid_thread(void *v)
{
    sweep_grid_args *A = (sweep_grid_args *)v;
    for (;;) {
        const int d = __atomic_fetch_add(&A->next, 1, __ATOMIC_RELAXED);
        if (d >= A->D)
            break;
        sweep_grid_plane(A, d);
    }
    return NULL;
}

/* kernels.h. */
int fe_sweep_grid(int D, int H, int W, const float *Ap, const float *b, const float *planes, int nthreads,
                  float *grid, float *inside)
{
    sweep_grid_args A = {D, H, W, Ap, b, planes, grid, inside, 0};
    run_workers(sweep_grid_thread, &A, nthreads, D);
    return 0;
}

typedef struct {
    int D, H, W, r;
    const float *ref, *ref_mean, *ref_var, *warped, *inside, *count;
    float eps;
    float *sums, *counts;
    int next, failed;
} sweep_scores_args;

#define SWEEP_CH 4 /* the window sums: the sample, its square, its product with the reference, inside */

/* v where ok, else +0 (torch.where(ok, v, 0)), as a bit mask: a select the vectoriser takes under -ftrapping-math. */
static inline float keep_if(float v, int ok)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    bits &= (uint32_t)0 - (uint32_t)(ok != 0);
    memcpy(&v, &bits, sizeof v);
    return v;
}

/* The horizontal window sums of one plane's four channels, row by row: hs (4,H,W) float64; pad (W + 2r) float64
   scratch, a row with r zeros on each side (the window's part off the image adds nothing). */
HOT static void sweep_row_sums(const sweep_scores_args *A, const float *w, const float *in, double *hs, double *pad)
{
    const int H = A->H, W = A->W, r = A->r;
    const size_t N = (size_t)H * W;
    memset(pad, 0, sizeof(double) * (W + 2 * r));
    double *row = pad + r;
    for (int y = 0; y < H; ++y) {
        const float *wr = w + (size_t)y * W, *rr = A->ref + (size_t)y * W, *ir = in + (size_t)y * W;
        for (int c = 0; c < SWEEP_CH; ++c) {
            if (c == 0) {
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    row[x] = (double)wr[x];
            } else if (c == 1) {
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    row[x] = (double)(wr[x] * wr[x]);
            } else if (c == 2) {
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    row[x] = (double)(wr[x] * rr[x]);
            } else {
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    row[x] = (double)ir[x];
            }
            double *h = hs + c * N + (size_t)y * W;
#pragma GCC ivdep
            for (int x = 0; x < W; ++x)
                h[x] = pad[x];
            for (int k = 1; k <= 2 * r; ++k) {
                const double *src = pad + k;
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    h[x] += src[x];
            }
        }
    }
}

/* One plane: the vertical window sums of hs (a running float64 column sum), then torch's float32 chain; col
   (4 W + 2 W + 2r) float64 scratch. */
HOT static void sweep_scores_plane(const sweep_scores_args *A, int d, double *hs, double *col)
{
    const int H = A->H, W = A->W, r = A->r;
    const size_t N = (size_t)H * W;
    const float *w = A->warped + N * (size_t)d, *in = A->inside + N * (size_t)d;
    float *sums = A->sums + N * (size_t)d, *counts = A->counts + N * (size_t)d;
    const float eps = A->eps, full = 0.999f;
    sweep_row_sums(A, w, in, hs, col + SWEEP_CH * W);
    memset(col, 0, sizeof(double) * SWEEP_CH * W);
    for (int y = 0; y < r && y < H; ++y)
        for (int c = 0; c < SWEEP_CH; ++c) {
            const double *h = hs + c * N + (size_t)y * W;
            double *cc = col + (size_t)c * W;
#pragma GCC ivdep
            for (int x = 0; x < W; ++x)
                cc[x] += h[x];
        }
    for (int y = 0; y < H; ++y) {
        for (int c = 0; c < SWEEP_CH; ++c) { /* rows y-r .. y+r */
            double *cc = col + (size_t)c * W;
            if (y + r < H) {
                const double *h = hs + c * N + (size_t)(y + r) * W;
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    cc[x] += h[x];
            }
            if (y - r - 1 >= 0) {
                const double *h = hs + c * N + (size_t)(y - r - 1) * W;
#pragma GCC ivdep
                for (int x = 0; x < W; ++x)
                    cc[x] -= h[x];
            }
        }
        float *f0 = (float *)(col + SWEEP_CH * W); /* the window sums as float32 (the padded row is free now) */
#pragma GCC ivdep
        for (int x = 0; x < SWEEP_CH * W; ++x)
            f0[x] = (float)col[x];
        const size_t o = (size_t)y * W;
        const float *f1 = f0 + W, *f2 = f0 + 2 * W, *f3 = f0 + 3 * W;
        const float *cnt = A->count + o, *rm = A->ref_mean + o, *rv = A->ref_var + o;
        float *su = sums + o, *co = counts + o;
#pragma GCC ivdep
        for (int x = 0; x < W; ++x) {
            const float n = cnt[x];
            const float m = f0[x] / n, m2 = f1[x] / n, m3 = f2[x] / n, support = f3[x] / n;
            const float var = MAXF(m2 - m * m, 0.0f);
            const float cov = m3 - m * rm[x];
            const float score = cov / sqrtf(rv[x] * var + eps);
            const int ok = support > full;
            su[x] = su[x] + keep_if(score, ok);
            co[x] = co[x] + keep_if(1.0f, ok);
        }
    }
}

static void *sweep_scores_thread(void *v)
{
    sweep_scores_args *A = (sweep_scores_args *)v;
    const size_t N = (size_t)A->H * A->W;
    double *hs = (double *)malloc(sizeof(double) * SWEEP_CH * N);
    /* the column sums, then a padded row, which later holds the column sums as float32 (4 W floats: 2 W doubles) */
    double *col = (double *)malloc(sizeof(double) * (SWEEP_CH * A->W + 2 * A->W + 2 * A->r));
    if (!hs || !col) {
        __atomic_store_n(&A->failed, 1, __ATOMIC_RELAXED);
    } else {
        for (;;) {
            const int d = __atomic_fetch_add(&A->next, 1, __ATOMIC_RELAXED);
            if (d >= A->D)
                break;
            sweep_scores_plane(A, d, hs, col);
        }
    }
    free(hs);
    free(col);
    return NULL;
}

/* kernels.h. The planes no thread could get memory for are left as they were, and -1 says so. */
int fe_sweep_scores(int D, int H, int W, int window, const float *ref, const float *ref_mean, const float *ref_var,
                    const float *warped, const float *inside, const float *count, float eps, int nthreads,
                    float *sums, float *counts)
{
    sweep_scores_args A = {D, H, W, window / 2, ref, ref_mean, ref_var, warped, inside, count, eps, sums, counts,
                           0, 0};
    run_workers(sweep_scores_thread, &A, nthreads, D);
    return A.failed && A.next < D ? -1 : 0;
}
