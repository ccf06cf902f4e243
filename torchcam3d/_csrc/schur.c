/* Native kernel of bundle adjustment's reduced camera system (the "native" backend, float64
 * CPU, dense solver).
 *
 * Built on first use with the system C compiler by torchcam3d/_native.py and called through
 * ctypes; torchcam3d/optim/_schur.py holds the PyTorch version of the same computation
 * (solve_damped: Q, Z, the camera blocks and _assemble), which the tests compare this kernel
 * with and which runs where this file cannot be built.
 *
 * With the point factors L^-1 (6, P) (lower triangles of V_p + lam Dp = L L^T, from
 * _point_factor), per observation a of point p: Q_a = Jp_a L^-T (2 x 3), Z_a = Jc_a^T Q_a
 * (m x 3).  The reduced system is
 *
 *   S = sum_a Jc_a^T Jc_a - sum_p sum_{a, b in track(p)} Z_a Z_b^T,
 *   rhs = sum_a Jc_a^T Q_a L^-1 gp_p   (the caller subtracts gc and applies the free mask),
 *
 * each m x m block scattered to the positions lay (N, m) of its cameras' parameters in the
 * factorisation order.  Only the lower triangle of S is written (the Cholesky factorisations
 * read no other): an entry (i, j) of the full matrix adds into (max, min); the two mirrored
 * entries of a pair block that meet on the diagonal (one camera seeing the point twice, or
 * intrinsics shared by two cameras) both add there.
 *
 * Layouts: Jc (2, m, M) and Jp (2, 3, M) component-major, Li (6, P) and gp (3, P); the
 * observations of each point track[ptr[p]:ptr[p+1]]; S (n, n) and rhs (n,) zeroed by the
 * caller, rhs indexed by the camera-side layout (N, m).  Returns 0, or 1 if m is above 32 or
 * the scratch space cannot be allocated (the caller then uses the PyTorch kernel).
 */
#include <stdint.h>
#include <stdlib.h>

#define MAX_M 32

/* row c of B (m x m, row-major) -= sum_j A[j][c] C[j][:] for 3 x m matrices A, C (rows of
 * stride m): B -= A^T C. */
static inline __attribute__((always_inline)) void sub_atc(double *restrict B,
                                                          const double *restrict A,
                                                          const double *restrict C,
                                                          const int64_t m) {
  for (int64_t c = 0; c < m; c++) {
    const double a0 = A[c], a1 = A[m + c], a2 = A[2 * m + c];
    double *restrict row = B + c * m;
    for (int64_t d = 0; d < m; d++) row[d] -= a0 * C[d] + a1 * C[m + d] + a2 * C[2 * m + d];
  }
}

/* The blocks of S per camera pair, G (N, N, m, m), G[i][j] for cameras i >= j (rows: the
 * parameters of camera i): each observation adds Jc^T Jc - Z Z^T to its camera's diagonal
 * block, each pair of observations of one point (b before a in the track, so camera(b) <=
 * camera(a)) adds -Z_a^T Z_b to G[camera(a)][camera(b)] (and its transpose when both are
 * one camera).  m is a constant in each variant so that the loops unroll. */
static inline __attribute__((always_inline)) void blocks(
    const int64_t m, int64_t M, int64_t P, int64_t N, const double *Jc, const double *Jp,
    const double *Li, const double *gp, const int64_t *ptr, const int64_t *track,
    const int64_t *camera_index, const int64_t *layout, double *G, double *rhs, double *Zbuf,
    double *X) {
  const int64_t mm = m * m, w = 2 * m + 6;
  /* observation-major copy of the Jacobians, X[a] = (Jc_0, Jc_1, Jp_0, Jp_1): the point loop
   * below visits the observations out of order, and reads one row of X per observation
   * instead of 2 m + 6 scattered values */
  for (int64_t k = 0; k < 2 * m; k++)
    for (int64_t a = 0; a < M; a++) X[a * w + k] = Jc[k * M + a];
  for (int64_t k = 0; k < 6; k++)
    for (int64_t a = 0; a < M; a++) X[a * w + 2 * m + k] = Jp[k * M + a];
  for (int64_t p = 0; p < P; p++) {
    const int64_t s0 = ptr[p], len = ptr[p + 1] - s0;
    if (p + 2 < P) /* the observations come out of order: fetch a later point's rows early */
      for (int64_t t = ptr[p + 2]; t < ptr[p + 3]; t++) {
        __builtin_prefetch(X + track[t] * w);
        __builtin_prefetch(X + track[t] * w + 8);
        __builtin_prefetch(X + track[t] * w + 2 * m + 5);
      }
    const double i00 = Li[p], i10 = Li[P + p], i11 = Li[2 * P + p], i20 = Li[3 * P + p],
                 i21 = Li[4 * P + p], i22 = Li[5 * P + p];
    const double g0 = gp[p], g1 = gp[P + p], g2 = gp[2 * P + p];
    const double w0 = i00 * g0, w1 = i10 * g0 + i11 * g1, w2 = i20 * g0 + i21 * g1 + i22 * g2;
    for (int64_t t = 0; t < len; t++) {
      const int64_t a = track[s0 + t], cam = camera_index[a];
      const double *x = X + a * w, *J0 = x, *J1 = x + m;
      double Q[2][3];
      for (int r = 0; r < 2; r++) {
        const double j0 = x[2 * m + 3 * r], j1 = x[2 * m + 3 * r + 1], j2 = x[2 * m + 3 * r + 2];
        Q[r][0] = i00 * j0, Q[r][1] = i10 * j0 + i11 * j1;
        Q[r][2] = i20 * j0 + i21 * j1 + i22 * j2;
      }
      const double qw0 = Q[0][0] * w0 + Q[0][1] * w1 + Q[0][2] * w2;
      const double qw1 = Q[1][0] * w0 + Q[1][1] * w1 + Q[1][2] * w2;
      double *Z = Zbuf + t * 3 * m; /* Z[j * m + c] */
      const int64_t *oc = layout + cam * m;
      for (int64_t c = 0; c < m; c++) rhs[oc[c]] += J0[c] * qw0 + J1[c] * qw1;
      for (int j = 0; j < 3; j++)
        for (int64_t c = 0; c < m; c++) Z[j * m + c] = Q[0][j] * J0[c] + Q[1][j] * J1[c];
      double *restrict D = G + (cam * N + cam) * mm;
      for (int64_t c = 0; c < m; c++) {
        const double a0 = J0[c], a1 = J1[c];
        double *restrict row = D + c * m;
        for (int64_t d = 0; d < m; d++) row[d] += a0 * J0[d] + a1 * J1[d];
      }
      sub_atc(D, Z, Z, m);
      for (int64_t u = 0; u < t; u++) {
        const double *Zb = Zbuf + u * 3 * m;
        const int64_t cb = camera_index[track[s0 + u]];
        double *B = G + (cam * N + cb) * mm;
        sub_atc(B, Z, Zb, m);
        if (cb == cam) sub_atc(B, Zb, Z, m); /* one camera twice: the transpose too */
      }
    }
  }
}

int torchcam3d_schur_dense(int64_t M, int64_t m, int64_t P, int64_t N, int64_t n,
                           const double *Jc, const double *Jp, const double *Li,
                           const double *gp, const int64_t *ptr, const int64_t *track,
                           const int64_t *camera_index, const int64_t *lay,
                           const int64_t *layout, double *S, double *rhs) {
  if (m > MAX_M) return 1;
  int64_t longest = 1;
  for (int64_t p = 0; p < P; p++)
    if (ptr[p + 1] - ptr[p] > longest) longest = ptr[p + 1] - ptr[p];
  const int64_t mm = m * m;
  double *Zbuf = malloc(sizeof(double) * 3 * (size_t)m * (size_t)longest); /* one track */
  double *G = calloc((size_t)(N * N * mm), sizeof(double));
  double *X = malloc(sizeof(double) * (size_t)(M * (2 * m + 6)));
  if (!Zbuf || !G || !X) {
    free(Zbuf), free(G), free(X);
    return 1;
  }
  if (m == 6)
    blocks(6, M, P, N, Jc, Jp, Li, gp, ptr, track, camera_index, layout, G, rhs, Zbuf, X);
  else if (m == 9)
    blocks(9, M, P, N, Jc, Jp, Li, gp, ptr, track, camera_index, layout, G, rhs, Zbuf, X);
  else
    blocks(m, M, P, N, Jc, Jp, Li, gp, ptr, track, camera_index, layout, G, rhs, Zbuf, X);
  /* scatter the blocks into the lower triangle of S: entry (i, j) of the full matrix adds
   * into (max, min); a pair block's entry and its mirror that meet on the diagonal (intrinsics
   * shared by the two cameras) both add there */
  for (int64_t i = 0; i < N; i++)
    for (int64_t j = 0; j <= i; j++) {
      const double *B = G + (i * N + j) * mm;
      const int64_t *li = lay + i * m, *lj = lay + j * m;
      for (int64_t c = 0; c < m; c++)
        for (int64_t d = 0; d < m; d++) {
          const double v = B[c * m + d];
          const int64_t r = li[c], q = lj[d];
          if (i == j) {
            if (r >= q) S[r * n + q] += v;
          } else if (r > q) {
            S[r * n + q] += v;
          } else if (r < q) {
            S[q * n + r] += v;
          } else {
            S[r * n + r] += 2 * v;
          }
        }
    }
  free(Zbuf), free(G), free(X);
  return 0;
}

/* adj (N, N), one byte per camera pair, set for the cameras that observe a common point
 * (both orders; the caller adds the diagonal): the camera graph of the factorisation order
 * and of S's envelope. */
int torchcam3d_camera_graph(int64_t P, const int64_t *ptr, const int64_t *track,
                            const int64_t *camera_index, int64_t N, uint8_t *adj) {
  for (int64_t p = 0; p < P; p++)
    for (int64_t t = ptr[p]; t < ptr[p + 1]; t++) {
      const int64_t ca = camera_index[track[t]];
      for (int64_t u = ptr[p]; u < t; u++) {
        const int64_t cb = camera_index[track[u]];
        adj[ca * N + cb] = adj[cb * N + ca] = 1;
      }
    }
  return 0;
}
