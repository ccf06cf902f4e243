/* Native kernels of the robust estimators (the "native" backend, float64 CPU input).
 *
 * Built on first use with the system C compiler by torchcam3d/_native.py and called through
 * ctypes.  Each function is the C twin of one PyTorch function, which the tests compare it
 * with and which runs where this file cannot be built:
 *
 *   torchcam3d_scatter      geometry/_common.py     scatter_spectra's scatter matrix
 *   torchcam3d_h_prepare    geometry/homography.py  find_homography's normalisation
 *   torchcam3d_h_errors     geometry/homography.py  _transfer_error_batch
 *   torchcam3d_h_minimal    geometry/homography.py  _minimal_4point + the solver's checks
 *   torchcam3d_h_gram       geometry/homography.py  the Gram matrix of _gauss_newton_h
 *   torchcam3d_dlt_gram     geometry/homography.py  the feature Gram of _dlt_normal_matrix
 *   torchcam3d_pnp_errors   geometry/pnp.py         _reprojection_errors_cols
 *   torchcam3d_pnp_gram     geometry/pnp.py         the Gram matrix of _gauss_newton_pose
 *   torchcam3d_p3p          geometry/p3p.py         _p3p
 *
 * The estimators' loops (RANSAC, the local optimisation, Levenberg-Marquardt) stay in
 * Python: these kernels replace the tens of small tensor operations of each model
 * evaluation, which cost far more than their arithmetic on a few thousand points.
 *
 * Conventions: points as columns (hom1 (3, n) = x; y; 1, p2t (2, n), Xh (4, n), xt (2, n)),
 * matrices row-major, masks one byte per point (NULL: every point), index lists int64.
 * Every function returns 0.
 */
#include <math.h>
#include <stdint.h>

static inline double dabs(double a) { return a < 0 ? -a : a; }

/* The error kernels write the squared errors out (k, m) of k models on m points (mode 0),
 * or one RANSAC score per model, out (k), as geometry/_common.py's _score_all computes it
 * (higher is better): mode 1, MSAC, -sum min(e, thr2) with NaN as thr2; mode 2, the inlier
 * count, ties broken by the inliers' total error, count (1 + thr2 n) - sum_{e <= thr2} e.
 * The errors of a model are computed in blocks of SB points (a loop without a gather where
 * the points are all taken, so that the compiler vectorises it). */
#define SB 256

#define ERROR_KERNEL(NAME, NPAR, ERROR)                                                        \
  int NAME(int64_t k, const double *models, const double *restrict A, const double *restrict B, \
           int64_t n, const int64_t *sel, int64_t m, double *restrict out, int mode,           \
           double thr2) {                                                                     \
    for (int64_t a = 0; a < k; a++) {                                                         \
      double c[NPAR], blk[SB];                                                                \
      for (int j = 0; j < NPAR; j++) c[j] = models[NPAR * a + j];                             \
      double sum = 0;                                                                         \
      int64_t count = 0;                                                                      \
      for (int64_t s0 = 0; s0 < m; s0 += SB) {                                                \
        const int64_t len = m - s0 < SB ? m - s0 : SB;                                        \
        double *restrict o = mode ? blk : out + a * m + s0;                                   \
        if (sel) {                                                                            \
          for (int64_t j = 0; j < len; j++) o[j] = ERROR(c, A, B, n, sel[s0 + j]);            \
        } else {                                                                              \
          for (int64_t j = 0; j < len; j++) o[j] = ERROR(c, A, B, n, s0 + j);                 \
        }                                                                                     \
        if (mode == 1) {                                                                      \
          for (int64_t j = 0; j < len; j++) sum += o[j] < thr2 ? o[j] : thr2;                 \
        } else if (mode == 2) {                                                               \
          for (int64_t j = 0; j < len; j++)                                                   \
            if (o[j] <= thr2) sum += o[j], count++;                                           \
        }                                                                                     \
      }                                                                                       \
      if (mode == 1) out[a] = -sum;                                                           \
      if (mode == 2) out[a] = (double)count * (1 + thr2 * (double)n) - sum;                   \
    }                                                                                         \
    return 0;                                                                                 \
  }

/* G (d, d): the scatter matrix sum (x - mean)(x - mean)^T of the points p (n, d), d <= 3
 * (geometry/_common.py, scatter_spectra: the quick test of the estimators' input checks). */
static inline __attribute__((always_inline)) void scatter(int64_t n, const int d,
                                                          const double *p, double *G) {
  double mean[3] = {0, 0, 0}, acc[9] = {0};
  for (int64_t i = 0; i < n; i++)
    for (int k = 0; k < d; k++) mean[k] += p[d * i + k];
  for (int k = 0; k < d; k++) mean[k] /= (double)n;
  for (int64_t i = 0; i < n; i++) {
    double c[3];
    for (int k = 0; k < d; k++) c[k] = p[d * i + k] - mean[k];
    for (int k = 0; k < d; k++)
      for (int l = k; l < d; l++) acc[3 * k + l] += c[k] * c[l];
  }
  for (int k = 0; k < d; k++)
    for (int l = k; l < d; l++) G[d * k + l] = G[d * l + k] = acc[3 * k + l];
}

int torchcam3d_scatter(int64_t n, int64_t d, const double *p, double *G) {
  if (d == 2) scatter(n, 2, p, G); /* the dimension a constant in each variant */
  else if (d == 3) scatter(n, 3, p, G);
  else if (d == 1) scatter(n, 1, p, G);
  return 0;
}

/* ------------------------------------------------------------------ homography */

/* Squared transfer error of homography h (3, 3) at point i of hom1 (3, n), p2t (2, n). */
static inline __attribute__((always_inline)) double h_error(const double *h,
                                                            const double *hom1,
                                                            const double *p2t, int64_t n,
                                                            int64_t i) {
  const double x = hom1[i], y = hom1[n + i], z = hom1[2 * n + i];
  const double iw = 1.0 / (h[6] * x + h[7] * y + h[8] * z);
  const double du = (h[0] * x + h[1] * y + h[2] * z) * iw - p2t[i];
  const double dv = (h[3] * x + h[4] * y + h[5] * z) * iw - p2t[n + i];
  return du * du + dv * dv;
}

/* Transfer errors (or scores) of k homographies H (k, 3, 3) on the columns sel (m indices;
 * NULL: all n, m = n) of hom1 (3, n) and p2t (2, n). */
ERROR_KERNEL(torchcam3d_h_errors, 9, h_error)

/* Hartley's normalisation of the two point sets p1, p2 (n, 2) of a homography search, in
 * one pass per set (geometry/_common.py, hartley_normalisation): T (2, 3, 3), the similarity
 * s (x - mean) with s = sqrt(2) / mean ||x - mean||, for each set; T2inv (3, 3), the inverse
 * of the second; xn (2, n, 2) the normalised points; hom1 (3, n) and p2t (2, n), the pixels
 * as columns (homogeneous for image 1); dist (2), the mean distances (0: the points
 * coincide, and nothing else is written). */
int torchcam3d_h_prepare(int64_t n, const double *p1, const double *p2, double *T,
                         double *T2inv, double *xn, double *hom1, double *p2t, double *dist) {
  const double *p[2] = {p1, p2};
  double s[2], tx[2], ty[2];
  for (int k = 0; k < 2; k++) {
    double mx = 0, my = 0, d = 0;
    for (int64_t i = 0; i < n; i++) mx += p[k][2 * i], my += p[k][2 * i + 1];
    mx /= (double)n, my /= (double)n;
    for (int64_t i = 0; i < n; i++) {
      const double dx = p[k][2 * i] - mx, dy = p[k][2 * i + 1] - my;
      d += sqrt(dx * dx + dy * dy);
    }
    dist[k] = d / (double)n;
    if (!(dist[k] > 0)) return 0;
    s[k] = 1.4142135623730951 / dist[k], tx[k] = -mx * s[k], ty[k] = -my * s[k];
    double *Tk = T + 9 * k;
    Tk[0] = s[k], Tk[1] = 0, Tk[2] = tx[k], Tk[3] = 0, Tk[4] = s[k], Tk[5] = ty[k];
    Tk[6] = 0, Tk[7] = 0, Tk[8] = 1;
    for (int64_t i = 0; i < n; i++) {
      xn[2 * (k * n + i)] = tx[k] + p[k][2 * i] * s[k];
      xn[2 * (k * n + i) + 1] = ty[k] + p[k][2 * i + 1] * s[k];
    }
  }
  T2inv[0] = 1 / s[1], T2inv[1] = 0, T2inv[2] = -tx[1] / s[1];
  T2inv[3] = 0, T2inv[4] = 1 / s[1], T2inv[5] = -ty[1] / s[1];
  T2inv[6] = 0, T2inv[7] = 0, T2inv[8] = 1;
  for (int64_t i = 0; i < n; i++) {
    hom1[i] = p1[2 * i], hom1[n + i] = p1[2 * i + 1], hom1[2 * n + i] = 1;
    p2t[i] = p2[2 * i], p2t[n + i] = p2[2 * i + 1];
  }
  return 0;
}

/* Signed doubled area of the triangle (p, q, r). */
static inline double area2(const double *p, const double *q, const double *r) {
  return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]);
}

/* Homographies Hout (k, 3, 3) of k 4-point samples idx (k, 4) of the normalised points x1n,
 * x2n (N, 2), mapped back to pixels as T2inv Hn T1, and ok (k): the 8x8 system (h33 = 1) is
 * regular, the four points keep (or all flip) their cyclic orientation, |det Hn| > 1e-8
 * ||Hn||_F^3 and H is finite. */
int torchcam3d_h_minimal(int64_t k, const int64_t *idx, const double *x1n, const double *x2n,
                         const double *T1, const double *T2inv, double *Hout, uint8_t *ok) {
  for (int64_t s = 0; s < k; s++) {
    double p[4][2], q[4][2], A[8][9];
    for (int r = 0; r < 4; r++) {
      const int64_t i = idx[4 * s + r];
      p[r][0] = x1n[2 * i], p[r][1] = x1n[2 * i + 1];
      q[r][0] = x2n[2 * i], q[r][1] = x2n[2 * i + 1];
    }
    for (int r = 0; r < 4; r++) {
      const double u = p[r][0], v = p[r][1];
      double *top = A[r], *bot = A[4 + r];
      top[0] = u, top[1] = v, top[2] = 1, top[3] = top[4] = top[5] = 0;
      top[6] = -q[r][0] * u, top[7] = -q[r][0] * v, top[8] = q[r][0];
      bot[0] = bot[1] = bot[2] = 0, bot[3] = u, bot[4] = v, bot[5] = 1;
      bot[6] = -q[r][1] * u, bot[7] = -q[r][1] * v, bot[8] = q[r][1];
    }
    int regular = 1;
    for (int c = 0; c < 8; c++) { /* Gaussian elimination, partial pivoting */
      int piv = c;
      for (int r = c + 1; r < 8; r++)
        if (dabs(A[r][c]) > dabs(A[piv][c])) piv = r;
      if (A[piv][c] == 0) { regular = 0; break; }
      if (piv != c)
        for (int j = c; j < 9; j++) { double t = A[c][j]; A[c][j] = A[piv][j]; A[piv][j] = t; }
      for (int r = c + 1; r < 8; r++) {
        const double f = A[r][c] / A[c][c];
        for (int j = c + 1; j < 9; j++) A[r][j] -= f * A[c][j];
      }
    }
    double h[9];
    h[8] = 1;
    for (int c = 7; c >= 0 && regular; c--) {
      double acc = A[c][8];
      for (int j = c + 1; j < 8; j++) acc -= A[c][j] * h[j];
      h[c] = acc / A[c][c];
    }
    double *Ho = Hout + 9 * s;
    if (!regular) {
      for (int j = 0; j < 9; j++) Ho[j] = 0;
      ok[s] = 0;
      continue;
    }
    int pos = 1, neg = 1;
    for (int r = 0; r < 4; r++) {
      const double a = area2(p[r], p[(r + 1) & 3], p[(r + 2) & 3]);
      const double b = area2(q[r], q[(r + 1) & 3], q[(r + 2) & 3]);
      pos &= a * b > 0;
      neg &= a * b < 0;
    }
    const double det = h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6]) +
                       h[2] * (h[3] * h[7] - h[4] * h[6]);
    double fro2 = 0;
    for (int j = 0; j < 9; j++) fro2 += h[j] * h[j];
    const double fro = sqrt(fro2);
    double M[9];
    for (int r = 0; r < 3; r++)
      for (int c = 0; c < 3; c++)
        M[3 * r + c] = h[3 * r] * T1[c] + h[3 * r + 1] * T1[3 + c] + h[3 * r + 2] * T1[6 + c];
    int finite = 1;
    for (int r = 0; r < 3; r++)
      for (int c = 0; c < 3; c++) {
        const double v = T2inv[3 * r] * M[c] + T2inv[3 * r + 1] * M[3 + c] +
                         T2inv[3 * r + 2] * M[6 + c];
        Ho[3 * r + c] = v;
        finite &= isfinite(v) != 0;
      }
    ok[s] = (pos || neg) && dabs(det) > 1e-8 * fro * fro * fro && finite;
  }
  return 0;
}

/* Gram matrices G = F F^T of per-point rows F (nf, n): the rows of a block of GB points are
 * gathered first (F[a][j], point j of the block), then each pair (a, b) adds the products
 * into 8 lane sums (a loop the compiler vectorises without reassociating), summed once at
 * the end. */
#define GB 64
#define LANES 8

static inline __attribute__((always_inline)) void gram_block(const double *F, int nf,
                                                             double *acc) {
  int t = 0;
  for (int a = 0; a < nf; a++)
    for (int b = a; b < nf; b++, t++) {
      const double *fa = F + a * GB, *fb = F + b * GB;
      double *s = acc + LANES * t;
      for (int j = 0; j < GB; j += LANES)
        for (int l = 0; l < LANES; l++) s[l] += fa[j + l] * fb[j + l];
    }
}

/* The last, partly filled block (its columns from fill on are zeroed), then G (nf, nf). */
static inline __attribute__((always_inline)) void gram_finish(double *F, int nf, int fill,
                                                              double *acc, double *G) {
  if (fill > 0) {
    for (int a = 0; a < nf; a++)
      for (int j = fill; j < GB; j++) F[a * GB + j] = 0;
    gram_block(F, nf, acc);
  }
  int t = 0;
  for (int a = 0; a < nf; a++)
    for (int b = a; b < nf; b++, t++) {
      double sum = 0;
      for (int l = 0; l < LANES; l++) sum += acc[LANES * t + l];
      G[nf * a + b] = G[nf * b + a] = sum;
    }
}

/* G (9, 9) = F F^T of the rows F = (g, u g_xy, v g_xy, u - u2, v - v2) with g = (x, y, 1) / w,
 * (u, v) = (H x)_xy / w, w = (H x)_z, over the points of mask: the cost and normal equations
 * of the forward transfer error at H (h, 9 entries). */
int torchcam3d_h_gram(const double *h, const double *hom1, const double *p2t, int64_t n,
                      const uint8_t *mask, double *G) {
  double acc[45 * LANES] = {0}, F[9 * GB];
  int fill = 0;
  for (int64_t i = 0; i < n; i++) {
    if (mask && !mask[i]) continue;
    const double x = hom1[i], y = hom1[n + i], z = hom1[2 * n + i];
    const double iw = 1.0 / (h[6] * x + h[7] * y + h[8] * z);
    const double u = (h[0] * x + h[1] * y + h[2] * z) * iw;
    const double v = (h[3] * x + h[4] * y + h[5] * z) * iw;
    const double gx = x * iw, gy = y * iw;
    F[fill] = gx, F[GB + fill] = gy, F[2 * GB + fill] = z * iw;
    F[3 * GB + fill] = u * gx, F[4 * GB + fill] = u * gy;
    F[5 * GB + fill] = v * gx, F[6 * GB + fill] = v * gy;
    F[7 * GB + fill] = u - p2t[i], F[8 * GB + fill] = v - p2t[n + i];
    if (++fill == GB) gram_block(F, 9, acc), fill = 0;
  }
  gram_finish(F, 9, fill, acc, G);
  return 0;
}

/* G (9, 9): the Gram matrix of the DLT features (h, u' h, v' h), h = (u, v, 1), of the
 * normalised points x1n, x2n (n, 2) of mask. */
int torchcam3d_dlt_gram(const double *x1n, const double *x2n, int64_t n, const uint8_t *mask,
                        double *G) {
  double acc[45 * LANES] = {0}, F[9 * GB];
  int fill = 0;
  for (int64_t i = 0; i < n; i++) {
    if (mask && !mask[i]) continue;
    const double u = x1n[2 * i], v = x1n[2 * i + 1], up = x2n[2 * i], vp = x2n[2 * i + 1];
    F[fill] = u, F[GB + fill] = v, F[2 * GB + fill] = 1;
    F[3 * GB + fill] = up * u, F[4 * GB + fill] = up * v, F[5 * GB + fill] = up;
    F[6 * GB + fill] = vp * u, F[7 * GB + fill] = vp * v, F[8 * GB + fill] = vp;
    if (++fill == GB) gram_block(F, 9, acc), fill = 0;
  }
  gram_finish(F, 9, fill, acc, G);
  return 0;
}

/* ------------------------------------------------------------------ PnP */

/* Squared reprojection error of the camera matrix c = K [R | t] (3, 4) at point i of Xh
 * (4, n), xt (2, n); inf where the depth is <= 0. */
static inline __attribute__((always_inline)) double pnp_error(const double *c,
                                                              const double *Xh,
                                                              const double *xt, int64_t n,
                                                              int64_t i) {
  const double X = Xh[i], Y = Xh[n + i], Z = Xh[2 * n + i], W = Xh[3 * n + i];
  const double z = c[8] * X + c[9] * Y + c[10] * Z + c[11] * W;
  const double iz = 1.0 / z;
  const double du = (c[0] * X + c[1] * Y + c[2] * Z + c[3] * W) * iz - xt[i];
  const double dv = (c[4] * X + c[5] * Y + c[6] * Z + c[7] * W) * iz - xt[n + i];
  return z <= 0 ? INFINITY : du * du + dv * dv;
}

/* Reprojection errors (or scores) of camera matrices C (k, 3, 4) on the columns sel (NULL:
 * all) of Xh (4, n) and xt (2, n). */
ERROR_KERNEL(torchcam3d_pnp_errors, 12, pnp_error)

/* M (7, 7) = [J | r]^T [J | r] of the pixel residuals r = f (x/z, y/z) + c - x_obs of the
 * pose T (3, 4) (cam_from_world rows) w.r.t. its left perturbation (rho, omega), over the
 * points of mask; fc = (f_u, f_v, c_u, c_v).  Per point, with (x, y) = (X/Z, Y/Z):
 * u-row f_u (1/Z, 0, -x/Z, -x y, 1 + x^2, -y | r_u), v-row f_v (0, 1/Z, -y/Z, -(1 + y^2),
 * x y, x | r_v). */
int torchcam3d_pnp_gram(const double *T, const double *Xh, const double *xt, int64_t n,
                        const uint8_t *mask, const double *fc, double *M) {
  double acc[28 * LANES] = {0}, F[7 * GB];
  const double fu = fc[0], fv = fc[1], cu = fc[2], cv = fc[3];
  int fill = 0; /* two columns per point: its u-row and its v-row */
  for (int64_t i = 0; i < n; i++) {
    if (mask && !mask[i]) continue;
    const double X = Xh[i], Y = Xh[n + i], Z = Xh[2 * n + i], W = Xh[3 * n + i];
    const double xc = T[0] * X + T[1] * Y + T[2] * Z + T[3] * W;
    const double yc = T[4] * X + T[5] * Y + T[6] * Z + T[7] * W;
    const double iz = 1.0 / (T[8] * X + T[9] * Y + T[10] * Z + T[11] * W);
    const double x = xc * iz, y = yc * iz;
    double *a = F + fill, *b = F + fill + 1;
    a[0] = fu * iz, a[GB] = 0, a[2 * GB] = -fu * (x * iz), a[3 * GB] = -fu * (x * y);
    a[4 * GB] = fu * (1 + x * x), a[5 * GB] = -fu * y, a[6 * GB] = (cu - xt[i]) + x * fu;
    b[0] = 0, b[GB] = fv * iz, b[2 * GB] = -fv * (y * iz), b[3 * GB] = -fv * (1 + y * y);
    b[4 * GB] = fv * (x * y), b[5 * GB] = fv * x, b[6 * GB] = (cv - xt[n + i]) + y * fv;
    if ((fill += 2) == GB) gram_block(F, 7, acc), fill = 0;
  }
  gram_finish(F, 7, fill, acc, M);
  return 0;
}

/* Roots (re, im) of z^4 + m[3] z^3 + m[2] z^2 + m[1] z + m[0] by the Aberth-Ehrlich
 * iteration (simultaneous Newton steps, cubically convergent for simple roots). */
static void quartic_roots(const double *m, double *re, double *im) {
  double scale = 0;
  for (int j = 0; j < 4; j++) {
    const double b = pow(dabs(m[j]), 1.0 / (4 - j));
    scale = b > scale ? b : scale;
  }
  if (!(scale > 0)) scale = 1;
  for (int j = 0; j < 4; j++) { /* a circle of starts, off the real axis */
    const double ang = 0.4 + 1.5707963267948966 * j;
    re[j] = scale * cos(ang), im[j] = scale * sin(ang);
  }
  for (int it = 0; it < 80; it++) {
    int moving = 0;
    for (int j = 0; j < 4; j++) {
      double pr = 1, pi = 0, dr = 0, di = 0; /* Horner: p and p' at z */
      const double zr = re[j], zi = im[j];
      for (int c = 3; c >= 0; c--) {
        const double ndr = dr * zr - di * zi + pr, ndi = dr * zi + di * zr + pi;
        dr = ndr, di = ndi;
        const double npr = pr * zr - pi * zi + m[c], npi = pr * zi + pi * zr;
        pr = npr, pi = npi;
      }
      const double dd = dr * dr + di * di;
      if (dd == 0) continue;
      const double nr = (pr * dr + pi * di) / dd, ni = (pi * dr - pr * di) / dd; /* p / p' */
      double sr = 0, si = 0; /* sum over the other roots of 1 / (z - z_l) */
      for (int l = 0; l < 4; l++) {
        if (l == j) continue;
        const double er = zr - re[l], ei = zi - im[l], ee = er * er + ei * ei;
        if (ee == 0) continue;
        sr += er / ee, si -= ei / ee;
      }
      /* w = N / (1 - N S) */
      const double denr = 1 - (nr * sr - ni * si), deni = -(nr * si + ni * sr);
      const double den = denr * denr + deni * deni;
      if (!(den > 0)) continue;
      const double wr = (nr * denr + ni * deni) / den, wi = (ni * denr - nr * deni) / den;
      if (!isfinite(wr) || !isfinite(wi)) continue;
      re[j] = zr - wr, im[j] = zi - wi;
      if (dabs(wr) + dabs(wi) > 1e-15 * (dabs(zr) + dabs(zi)) + 1e-300) moving = 1;
    }
    if (!moving) break;
  }
}

/* Orthonormal frame (columns e1, e2, e3, row-major out) of the triangle A0, A1, A2. */
static void frame(const double *A0, const double *A1, const double *A2, double *F) {
  double a[3], b[3], e1[3], e3[3], e2[3];
  for (int j = 0; j < 3; j++) a[j] = A1[j] - A0[j], b[j] = A2[j] - A0[j];
  const double na = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  for (int j = 0; j < 3; j++) e1[j] = a[j] / na;
  e3[0] = a[1] * b[2] - a[2] * b[1], e3[1] = a[2] * b[0] - a[0] * b[2];
  e3[2] = a[0] * b[1] - a[1] * b[0];
  const double n3 = sqrt(e3[0] * e3[0] + e3[1] * e3[1] + e3[2] * e3[2]);
  for (int j = 0; j < 3; j++) e3[j] /= n3;
  e2[0] = e3[1] * e1[2] - e3[2] * e1[1], e2[1] = e3[2] * e1[0] - e3[0] * e1[2];
  e2[2] = e3[0] * e1[1] - e3[1] * e1[0];
  for (int j = 0; j < 3; j++) F[3 * j] = e1[j], F[3 * j + 1] = e2[j], F[3 * j + 2] = e3[j];
}

/* Grunert's P3P (the formulation of geometry/p3p.py) for k samples idx (k, 3) of the world
 * points P (N, 3) and pixels x (N, 2), intrinsics fc = (f_u, f_v, c_u, c_v): up to four poses
 * per sample, T (k, 4, 4, 4), and valid (k, 4): a real root (|Im| <= 1e-3 |Re|) with
 * positive u, v and q(v), and a finite pose. */
int torchcam3d_p3p(int64_t k, const int64_t *idx, const double *P, const double *x,
                   const double *fc, double *T, uint8_t *valid) {
  for (int64_t s = 0; s < k; s++) {
    double Pw[3][3], f[3][3];
    for (int r = 0; r < 3; r++) {
      const int64_t i = idx[3 * s + r];
      for (int j = 0; j < 3; j++) Pw[r][j] = P[3 * i + j];
      f[r][0] = (x[2 * i] - fc[2]) / fc[0], f[r][1] = (x[2 * i + 1] - fc[3]) / fc[1];
      f[r][2] = 1;
      const double nf = sqrt(f[r][0] * f[r][0] + f[r][1] * f[r][1] + 1);
      for (int j = 0; j < 3; j++) f[r][j] /= nf;
    }
    const double c12 = f[0][0] * f[1][0] + f[0][1] * f[1][1] + f[0][2] * f[1][2];
    const double c13 = f[0][0] * f[2][0] + f[0][1] * f[2][1] + f[0][2] * f[2][2];
    const double c23 = f[1][0] * f[2][0] + f[1][1] * f[2][1] + f[1][2] * f[2][2];
    double d12 = 0, d13 = 0, d23 = 0;
    for (int j = 0; j < 3; j++) {
      d12 += (Pw[0][j] - Pw[1][j]) * (Pw[0][j] - Pw[1][j]);
      d13 += (Pw[0][j] - Pw[2][j]) * (Pw[0][j] - Pw[2][j]);
      d23 += (Pw[1][j] - Pw[2][j]) * (Pw[1][j] - Pw[2][j]);
    }
    const double k1 = d12 / d13, kk = d23 / d13 - k1;
    /* ascending coefficients: n(v), e(v), q(v); the quartic
     * n^2 - k1 q e^2 - 2 c12 n e + e^2 */
    const double nc[3] = {kk + 1, -2 * c13 * kk, kk - 1}, ec[2] = {2 * c12, -2 * c23};
    const double qc[3] = {1, -2 * c13, 1};
    const double e2[3] = {ec[0] * ec[0], 2 * ec[0] * ec[1], ec[1] * ec[1]};
    double quart[5] = {0, 0, 0, 0, 0};
    for (int a = 0; a < 3; a++)
      for (int b = 0; b < 3; b++) quart[a + b] += nc[a] * nc[b] - k1 * qc[a] * e2[b];
    for (int a = 0; a < 3; a++)
      for (int b = 0; b < 2; b++) quart[a + b] -= 2 * c12 * nc[a] * ec[b];
    for (int a = 0; a < 3; a++) quart[a] += e2[a];
    double mon[4];
    int solvable = 1;
    for (int j = 0; j < 4; j++) {
      mon[j] = quart[j] / quart[4];
      solvable &= isfinite(mon[j]) != 0;
    }
    double *Ts = T + 64 * s;
    uint8_t *ok = valid + 4 * s;
    for (int j = 0; j < 64; j++) Ts[j] = 0;
    if (!solvable) {
      for (int j = 0; j < 4; j++) ok[j] = 0;
      continue;
    }
    double re[4], im[4], Fp[9];
    quartic_roots(mon, re, im);
    frame(Pw[0], Pw[1], Pw[2], Fp);
    const double mp[3] = {(Pw[0][0] + Pw[1][0] + Pw[2][0]) / 3,
                          (Pw[0][1] + Pw[1][1] + Pw[2][1]) / 3,
                          (Pw[0][2] + Pw[1][2] + Pw[2][2]) / 3};
    for (int r = 0; r < 4; r++) {
      const double v = re[r], v2 = v * v;
      const double qv = 1 + v2 - 2 * c13 * v;
      const double u = (kk * qv + 1 - v2) / (2 * (c12 - c23 * v));
      const double s1 = sqrt(d13 / qv), depth[3] = {s1, u * s1, v * s1};
      double Q[3][3], Fq[9], R[9];
      for (int a = 0; a < 3; a++)
        for (int j = 0; j < 3; j++) Q[a][j] = depth[a] * f[a][j];
      frame(Q[0], Q[1], Q[2], Fq);
      double *Tr = Ts + 16 * r;
      int finite = 1;
      for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) /* R = Fq Fp^T */
          R[3 * a + b] = Fq[3 * a] * Fp[3 * b] + Fq[3 * a + 1] * Fp[3 * b + 1] +
                         Fq[3 * a + 2] * Fp[3 * b + 2];
      }
      for (int a = 0; a < 3; a++) {
        const double mq = (Q[0][a] + Q[1][a] + Q[2][a]) / 3;
        const double t = mq - (R[3 * a] * mp[0] + R[3 * a + 1] * mp[1] + R[3 * a + 2] * mp[2]);
        for (int b = 0; b < 3; b++) Tr[4 * a + b] = R[3 * a + b];
        Tr[4 * a + 3] = t;
      }
      Tr[15] = 1;
      for (int j = 0; j < 12; j++) finite &= isfinite(Tr[j]) != 0;
      const int real = dabs(im[r]) <= 1e-3 * dabs(v);
      ok[r] = real && u > 0 && v > 0 && qv > 0 && finite;
    }
  }
  return 0;
}
