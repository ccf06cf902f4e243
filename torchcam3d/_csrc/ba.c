/* Native kernel of bundle adjustment's projection model with the intrinsics fixed (the
 * "native" backend, float64 CPU).
 *
 * Built on first use with the system C compiler by torchcam3d/_native.py and called through
 * ctypes; torchcam3d/optim/_ba_model.py holds the PyTorch version of the same computation
 * (project_observations), which the tests compare this kernel with and which runs where this
 * file cannot be built or intrinsics are optimised.  Per observation a, of camera c = cam[a]
 * and point p = pt[a]:
 *
 *   P = R_c X_p + t_c, (x, y) = (P_x, P_y) / P_z, (x_d, y_d) = distort(x, y) (Brown-Conrady,
 *   brown_conrady.h), pixels = (f_x x_d + c_x, f_y y_d + c_y);
 *
 * with Jacobians, A = d (x_d, y_d) / d (x, y) and u = f_x / P_z (A_00, A_01, -(A_00 x + A_01 y)),
 * v = f_y / P_z (A_10, A_11, -(A_10 x + A_11 y)): the pose rows (left perturbation (rho,
 * omega)) (u, P x u) and (v, P x v), the point rows u R_c and v R_c.
 *
 * Layouts: cams (N, 24): R row-major (9), t (3), f_x f_y c_x c_y, k1 k2 p1 p2 k3 k4 k5 k6
 * (zeros where absent); points (P, 3); outputs component-major: pixels (2, M), depth (M),
 * r2 (M), Jc (2, 6, M), Jp (2, 3, M).  Returns 0.
 */
#include <stdint.h>

#include "brown_conrady.h"

BROWN_CONRADY(double, d)

#define CAM_STRIDE 24

static inline __attribute__((always_inline)) void project(
    const int rational, const int jac, int64_t s0, int64_t s1, int64_t M,
    const int64_t *camera_index, const int64_t *point_index, const double *cams,
    const double *points, double *pixels, double *depth, double *r2out, double *Jc,
    double *Jp) {
  for (int64_t a = s0; a < s1; a++) {
    const double *c = cams + CAM_STRIDE * camera_index[a], *X = points + 3 * point_index[a];
    const double *R = c, *t = c + 9, *k = c + 16;
    const double PX = t[0] + R[0] * X[0] + R[1] * X[1] + R[2] * X[2];
    const double PY = t[1] + R[3] * X[0] + R[4] * X[1] + R[5] * X[2];
    const double PZ = t[2] + R[6] * X[0] + R[7] * X[1] + R[8] * X[2];
    const double iz = 1.0 / PZ, x = PX * iz, y = PY * iz;
    const eval_d e = residual_d(k, rational, x, y, 0.0, 0.0); /* (x_d, y_d) and A */
    const double fx = c[12], fy = c[13];
    pixels[a] = c[14] + fx * e.ex;
    pixels[M + a] = c[15] + fy * e.ey;
    depth[a] = PZ;
    r2out[a] = x * x + y * y;
    if (!jac) continue;
    const double fxz = fx * iz, fyz = fy * iz;
    const double u0 = fxz * e.a, u1 = fxz * e.b, v0 = fyz * e.b, v1 = fyz * e.d;
    const double u2 = -(u0 * x + u1 * y), v2 = -(v0 * x + v1 * y);
    const double g[2][3] = {{u0, u1, u2}, {v0, v1, v2}};
    for (int r = 0; r < 2; r++) {
      const double g0 = g[r][0], g1 = g[r][1], g2 = g[r][2];
      double *J = Jc + 6 * r * M + a;
      J[0] = g0, J[M] = g1, J[2 * M] = g2;
      J[3 * M] = PY * g2 - PZ * g1, J[4 * M] = PZ * g0 - PX * g2, J[5 * M] = PX * g1 - PY * g0;
      double *K = Jp + 3 * r * M + a;
      K[0] = g0 * R[0] + g1 * R[3] + g2 * R[6];
      K[M] = g0 * R[1] + g1 * R[4] + g2 * R[7];
      K[2 * M] = g0 * R[2] + g1 * R[5] + g2 * R[8];
    }
  }
}

int torchcam3d_ba_project(int64_t s0, int64_t s1, int64_t M, const int64_t *camera_index,
                          const int64_t *point_index, const double *cams, const double *points,
                          int rational, int jac, double *pixels, double *depth, double *r2,
                          double *Jc, double *Jp) {
  if (rational && jac)
    project(1, 1, s0, s1, M, camera_index, point_index, cams, points, pixels, depth, r2, Jc, Jp);
  else if (rational)
    project(1, 0, s0, s1, M, camera_index, point_index, cams, points, pixels, depth, r2, Jc, Jp);
  else if (jac)
    project(0, 1, s0, s1, M, camera_index, point_index, cams, points, pixels, depth, r2, Jc, Jp);
  else
    project(0, 0, s0, s1, M, camera_index, point_index, cams, points, pixels, depth, r2, Jc, Jp);
  return 0;
}
