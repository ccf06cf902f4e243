/* The Brown-Conrady distortion of the native kernels (OpenCV's 4, 5 and 8-coefficient
 * models; the formulas of torchcam3d/cameras/_bc.py), included by unproject.c and ba.c.
 * torchcam3d/_native.py hashes this header with each source that includes it. */
#ifndef TORCHCAM3D_BROWN_CONRADY_H
#define TORCHCAM3D_BROWN_CONRADY_H

/* The Brown-Conrady residual distort(x, y) - (xd, yd) with its symmetric Jacobian
 * (a, b; b, d), a Newton step with it, and the fixed-point start, in precision T: double, and
 * float for the first steps of float32 input (twice the vector lanes).  c: the coefficients
 * k1 k2 p1 p2 k3 k4 k5 k6 in T; rational: the k4..k6 denominator, a constant in each caller
 * so that each variant compiles without it when absent. */
#define BROWN_CONRADY(T, S)                                                                   \
  typedef struct { T ex, ey, a, b, d; } eval_##S;                                             \
                                                                                              \
  static inline __attribute__((always_inline)) eval_##S residual_##S(                         \
      const T *c, const int rational, T x, T y, T xd, T yd) {                                 \
    const T k1 = c[0], k2 = c[1], p1 = c[2], p2 = c[3], k3 = c[4];                            \
    const T k4 = c[5], k5 = c[6], k6 = c[7];                                                  \
    T xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;                                       \
    T radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));                                           \
    T slope2 = 2 * k1 + r2 * (4 * k2 + r2 * 6 * k3); /* 2 d radial / d r2 */                  \
    if (rational) {                                                                           \
      T inv_den = 1 / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)));                                  \
      radial *= inv_den;                                                                      \
      slope2 = (slope2 - radial * (2 * k4 + r2 * (4 * k5 + r2 * 6 * k6))) * inv_den;          \
    }                                                                                         \
    eval_##S e;                                                                               \
    e.ex = x * (radial + 2 * p1 * y + 2 * p2 * x) + p2 * r2 - xd;                             \
    e.ey = y * (radial + 2 * p2 * x + 2 * p1 * y) + p1 * r2 - yd;                             \
    e.a = radial + xx * slope2 + 2 * p1 * y + 6 * p2 * x;                                     \
    e.b = xy * slope2 + 2 * p1 * x + 2 * p2 * y;                                              \
    e.d = radial + yy * slope2 + 6 * p1 * y + 2 * p2 * x;                                     \
    return e;                                                                                 \
  }                                                                                           \
                                                                                              \
  static inline __attribute__((always_inline)) void step_##S(T *x, T *y, eval_##S e) {        \
    T inv_det = 1 / (e.a * e.d - e.b * e.b);                                                  \
    *x -= (e.d * e.ex - e.b * e.ey) * inv_det;                                                \
    *y -= (e.a * e.ey - e.b * e.ex) * inv_det;                                                \
  }                                                                                           \
                                                                                              \
  /* x = (x_d - tangential(x_d)) / radial(x_d) */                                             \
  static inline __attribute__((always_inline)) void start_##S(                                \
      const T *c, const int rational, T xd, T yd, T *x, T *y) {                               \
    T r2 = xd * xd + yd * yd;                                                                 \
    T inv_radial = 1 / (1 + r2 * (c[0] + r2 * (c[1] + r2 * c[4])));                           \
    if (rational) inv_radial *= 1 + r2 * (c[5] + r2 * (c[6] + r2 * c[7]));                    \
    *x = (xd - (2 * c[2] * xd * yd + c[3] * (r2 + 2 * xd * xd))) * inv_radial;                \
    *y = (yd - (c[2] * (r2 + 2 * yd * yd) + 2 * c[3] * xd * yd)) * inv_radial;                \
  }

#endif
