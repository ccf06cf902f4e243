/* Native kernel of PinholeCamera.unproject without gradients (the "native" backend).
 *
 * Built on first use with the system C compiler by torchcam3d/_native.py and called through
 * ctypes; torchcam3d/cameras/_planar.py holds the PyTorch version of the same computation,
 * which the tests compare this kernel with.  Per pixel, in double precision:
 *
 *   1. normalise: x_d = (u - cx) (1 / fx), y_d = (v - cy) (1 / fy);
 *   2. undistort (Brown-Conrady, OpenCV's 4, 5 and 8-coefficient models; the formulas of
 *      torchcam3d/cameras/_bc.py): one fixed-point step x = (x_d - tangential(x_d)) /
 *      radial(x_d), then Newton's method on distort(x, y) = (x_d, y_d) until the residual is
 *      below tol (1 + max |x_d|, |y_d|) or max_iter steps, then one polishing step; valid when
 *      the last residual is below tol_valid (1 + max |x_d|, |y_d|), the Jacobian determinant
 *      is positive and r^2 < r2max (the monotonic radius); an invalid pixel keeps (x_d, y_d);
 *   3. back-project at depth z and apply the inverse pose: p = R^T (z (x, y, 1) - t).
 *
 * The first Newton steps run branch-free on blocks of pixels (the compiler vectorises
 * them; for float32 input they run in float, and the stopping test and the polishing step
 * in double); the pixels not converged by then continue one by one.
 */
#include <stdint.h>

/* Per camera: fx fy cx cy, k1 k2 p1 p2 k3 k4 k5 k6 (zeros where absent), r2max,
 * R (row-major 3x3, camera from world), t. */
#define CAM_STRIDE 25
#define BLOCK 256

static inline double dabs(double a) { return a < 0 ? -a : a; }
static inline double dmax(double a, double b) { return a > b ? a : b; }

#include "brown_conrady.h"

BROWN_CONRADY(double, d)
BROWN_CONRADY(float, f)

/* The fixed-point start and `steps` Newton steps, branch-free (in float when `narrow`, for
 * float32 input: twice the vector lanes, and float32's resolution is what they reach), then
 * the stopping test on the residual in double and one polishing Newton step in double;
 * done: converged (and polished), ok: the residual and determinant tests passed.
 * `rational`, `steps` and `narrow` are constants in each caller below, so each variant
 * compiles to one vectorised loop. */
static inline __attribute__((always_inline)) void undistort_block_impl(
    const double *c, const int rational, const int steps, const int narrow, int64_t m,
    const double *restrict XD, const double *restrict YD, double *restrict X,
    double *restrict Y, double *restrict ok, double *restrict done, double tol,
    double tol_valid) {
  const double *cd = c + 4;
  float cf[8];
  for (int i = 0; i < 8; ++i) cf[i] = (float)cd[i];
  for (int64_t k = 0; k < m; ++k) {
    double xd = XD[k], yd = YD[k], x, y;
    if (narrow) { /* the start and `steps` Newton steps in float (twice the vector lanes) */
      float xf, yf, xdf = (float)xd, ydf = (float)yd;
      start_f(cf, rational, xdf, ydf, &xf, &yf);
      for (int s = 0; s < steps; ++s)
        step_f(&xf, &yf, residual_f(cf, rational, xf, yf, xdf, ydf));
      x = xf;
      y = yf;
    } else {
      start_d(cd, rational, xd, yd, &x, &y);
      for (int s = 0; s < steps; ++s) step_d(&x, &y, residual_d(cd, rational, x, y, xd, yd));
    }
    eval_d e = residual_d(cd, rational, x, y, xd, yd);
    double scale = 1 + dmax(dabs(xd), dabs(yd));
    double residual = dmax(dabs(e.ex), dabs(e.ey));
    done[k] = residual <= tol * scale ? 1.0 : 0.0;
    ok[k] = ((residual <= tol_valid * scale) & (e.a * e.d - e.b * e.b > 0)) ? 1.0 : 0.0;
    step_d(&x, &y, e); /* the polishing step (or the next step when not converged) */
    X[k] = x;
    Y[k] = y;
  }
}

#define UNDISTORT_VARIANT(R, S, N)                                                            \
  static void undistort_block_##R##_##S(const double *c, int64_t m, const double *XD,        \
                                        const double *YD, double *X, double *Y, double *ok,  \
                                        double *done, double tol, double tol_valid) {        \
    undistort_block_impl(c, R, S, N, m, XD, YD, X, Y, ok, done, tol, tol_valid);             \
  }
UNDISTORT_VARIANT(0, 2, 1)
UNDISTORT_VARIANT(0, 3, 0)
UNDISTORT_VARIANT(1, 2, 1)
UNDISTORT_VARIANT(1, 3, 0)

/* Newton steps before the first stopping test: 2 in float reach float32's tolerance from the
 * fixed-point start for the usual lens distortions (k1 = -0.28 at a 640x480 image's corners
 * included), 3 in double float64's; the rest continue one by one in finish_block. */
static void undistort_block(const double *c, int64_t m, const double *XD, const double *YD,
                            double *X, double *Y, double *ok, double *done, double tol,
                            double tol_valid, int steps) {
  int rational = c[9] != 0 || c[10] != 0 || c[11] != 0;
  if (rational) {
    if (steps == 2) undistort_block_1_2(c, m, XD, YD, X, Y, ok, done, tol, tol_valid);
    else undistort_block_1_3(c, m, XD, YD, X, Y, ok, done, tol, tol_valid);
  } else {
    if (steps == 2) undistort_block_0_2(c, m, XD, YD, X, Y, ok, done, tol, tol_valid);
    else undistort_block_0_3(c, m, XD, YD, X, Y, ok, done, tol, tol_valid);
  }
}

/* The pixels not converged after the first steps: Newton one by one up to max_iter steps. */
static void finish_block(const double *c, int64_t m, const double *XD, const double *YD,
                         double *X, double *Y, double *ok, const double *done, int max_iter,
                         double tol, double tol_valid, int steps) {
  int rational = c[9] != 0 || c[10] != 0 || c[11] != 0;
  for (int64_t k = 0; k < m; ++k) {
    if (done[k] != 0) continue;
    double xd = XD[k], yd = YD[k], x = X[k], y = Y[k];
    double scale = 1 + dmax(dabs(xd), dabs(yd));
    int good = 0;
    for (int it = steps + 2; it <= max_iter; ++it) {
      eval_d e = residual_d(c + 4, rational, x, y, xd, yd);
      double residual = dmax(dabs(e.ex), dabs(e.ey));
      int converged = residual <= tol * scale;
      if (converged || it == max_iter) {
        good = (residual <= tol_valid * scale) & (e.a * e.d - e.b * e.b > 0);
        if (converged) step_d(&x, &y, e);
        break;
      }
      step_d(&x, &y, e);
    }
    X[k] = x;
    Y[k] = y;
    ok[k] = good;
  }
}

/* Validity by radius, the invalid pixels' fallback, back-projection and the inverse pose
 * (in place in X, Y, Z); returns 1 when an input is not finite. */
static int world_block(const double *c, int64_t m, const double *restrict XD,
                       const double *restrict YD, double *restrict X, double *restrict Y,
                       double *restrict Z, double *restrict ok) {
  const double r2max = c[12], *R = c + 13, *t = c + 22;
  int nonfinite = 0;
  for (int64_t k = 0; k < m; ++k) {
    double x = X[k], y = Y[k], z = Z[k];
    double good = ((ok[k] != 0) & (x * x + y * y < r2max)) ? 1.0 : 0.0;
    x = good != 0 ? x : XD[k];
    y = good != 0 ? y : YD[k];
    double dx = x * z - t[0], dy = y * z - t[1], dz = z - t[2];
    X[k] = dx * R[0] + dy * R[3] + dz * R[6];
    Y[k] = dx * R[1] + dy * R[4] + dz * R[7];
    Z[k] = dx * R[2] + dy * R[5] + dz * R[8];
    ok[k] = good;
    nonfinite |= ((XD[k] - XD[k]) + (YD[k] - YD[k]) + (z - z)) != 0; /* NaN: not finite */
  }
  return nonfinite;
}

/* cams: (n, CAM_STRIDE); pixels (n or 1, P, 2) and depth (n or 1, P) with camera strides
 * pix_stride / depth_stride (0: shared); out (n, P, 3); valid (n, P).  Pixels j0 <= j < j1
 * of every camera.  Returns 1 when a pixel or depth is not finite (the outputs are then
 * unspecified), else 0. */
#define UNPROJECT(T, STEPS)                                                                   \
  int torchcam3d_unproject_##T(const double *cams, int64_t n, int64_t j0, int64_t j1,         \
                               int64_t P, const T *pix, int64_t pix_stride, const T *depth,  \
                               int64_t depth_stride, T *out, uint8_t *valid, int distorted,  \
                               int max_iter, double tol, double tol_valid) {                 \
    double XD[BLOCK], YD[BLOCK], X[BLOCK], Y[BLOCK], Z[BLOCK], ok[BLOCK], done[BLOCK];       \
    int nonfinite = 0;                                                                        \
    for (int64_t i = 0; i < n; ++i) {                                                         \
      const double *c = cams + i * CAM_STRIDE;                                                \
      const T *pp = pix + i * pix_stride, *dp = depth + i * depth_stride;                     \
      const double ifx = 1 / c[0], ify = 1 / c[1];                                            \
      for (int64_t s = j0; s < j1; s += BLOCK) {                                              \
        int64_t m = j1 - s < BLOCK ? j1 - s : BLOCK;                                          \
        const T *q = pp + 2 * s, *zq = dp + s;                                                \
        for (int64_t k = 0; k < m; ++k) {                                                     \
          XD[k] = X[k] = ((double)q[2 * k] - c[2]) * ifx;                                     \
          YD[k] = Y[k] = ((double)q[2 * k + 1] - c[3]) * ify;                                 \
          Z[k] = zq[k];                                                                       \
          ok[k] = 1;                                                                          \
        }                                                                                     \
        if (distorted) {                                                                      \
          undistort_block(c, m, XD, YD, X, Y, ok, done, tol, tol_valid, STEPS);               \
          finish_block(c, m, XD, YD, X, Y, ok, done, max_iter, tol, tol_valid, STEPS);        \
        }                                                                                     \
        nonfinite |= world_block(c, m, XD, YD, X, Y, Z, ok);                                  \
        T *o = out + (i * P + s) * 3;                                                         \
        uint8_t *vo = valid + i * P + s;                                                      \
        for (int64_t k = 0; k < m; ++k) {                                                     \
          o[3 * k] = (T)X[k];                                                                 \
          o[3 * k + 1] = (T)Y[k];                                                             \
          o[3 * k + 2] = (T)Z[k];                                                             \
          vo[k] = (uint8_t)(ok[k] != 0);                                                      \
        }                                                                                     \
      }                                                                                       \
    }                                                                                         \
    return nonfinite;                                                                         \
  }

UNPROJECT(float, 2)
UNPROJECT(double, 3)
