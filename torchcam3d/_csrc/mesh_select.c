/* Native kernel of the mesh rasteriser's face selection (the "native" backend): the K best
 * faces per pixel, without autograd.
 *
 * Built on first use by torchcam3d/_native.py and called through ctypes; the PyTorch version
 * of the same selection is torchcam3d/render/_mesh_kernels.py (_select_faces), which the tests
 * compare this kernel with, face for face.  The arithmetic is the PyTorch kernels', operation
 * for operation and in the table's precision (compiled without floating-point contraction),
 * so the keys are bitwise the same:
 *
 *   x_i = vx_i - px, y_i = vy_i - py            (pixel centre p, vertices v_i)
 *   w_0 = x_1 y_2 - y_1 x_2 (and cyclic), sw_i = sign(A) w_i    (A: the doubled signed area)
 *   hard:  candidate where min_i sw_i >= 0;  key = (sw_0 kz_0 + sw_1 kz_1 + sw_2 kz_2) / |A|
 *   soft:  line = max_i sw_i * -(1 / sqrt(|e_i|^2))  (e_i: the edge opposite v_i);
 *          candidate where line < radius;  key = -line ("distance" order), or the soft depth
 *          key with b_i = max(sw_i, 0): (b_0 kz_0 + b_1 kz_1 + b_2 kz_2) / (b_0 + b_1 + b_2)
 *
 * Larger keys are nearer.  K = 1 keeps the largest key (ties: the smaller face id); K > 1 ranks
 * the keys at float32 resolution (ties: the smaller face id), best first, -1 in empty slots.
 * The result does not depend on the order the faces are visited in (a total order), so they
 * may be visited nearest first (`order`, NULL: as stored), and with a key bound per face
 * (`upper`, float32, at least every key of the face rounded to float32; NULL: none) a pair
 * is skipped without its edge functions where the bound is below the pixel's K-th best
 * rounded to float32 (rounding is monotonic, so the face's key is below it too).  `top_row`: the global image row
 * (rows of all N images stacked) of each face's box; a call fills the rows r0 <= r < r1, so
 * calls on disjoint row bands may run on separate threads.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* float32 bits as an unsigned code that orders like -key (smaller code: larger key). */
static inline uint32_t descending_code(float key) {
  int32_t bits;
  memcpy(&bits, &key, sizeof bits);
  int32_t mono = bits < 0 ? bits ^ 0x7FFFFFFF : bits;
  return (uint32_t)(0x7FFFFFFF - (int64_t)mono);
}

#define SELECT(T)                                                                             \
  int torchcam3d_select_faces_##T(const T *rows, int64_t M, const int64_t *nb,               \
                                  const int64_t *base, const int64_t *gid,                   \
                                  const int64_t *top_row, const int64_t *order,              \
                                  const float *upper, int64_t width, int64_t r0,             \
                                  int64_t r1,                                                \
                                  int k, int soft, int by_distance, double radius_d,         \
                                  double *best_key, uint32_t *best_code,                     \
                                  int64_t *best_face) {                                      \
    const T *X = rows, *Y = rows + 3 * M, *A = rows + 6 * M, *C0X = rows + 7 * M;           \
    const T *C0Y = rows + 8 * M, *KZ = rows + 10 * M;                                       \
    const T radius = (T)radius_d;                                                           \
    const int bounded = upper != 0;                                                         \
    for (int64_t p = r0 * width; p < r1 * width; ++p) {                                     \
      for (int s = 0; s < k; ++s) {                                                         \
        best_key[p * k + s] = -INFINITY;                                                    \
        best_code[p * k + s] = UINT32_MAX;                                                  \
        best_face[p * k + s] = -1;                                                          \
      }                                                                                     \
    }                                                                                       \
    for (int64_t o = 0; o < M; ++o) {                                                       \
      const int64_t f = order ? order[o] : o;                                               \
      const int64_t top = top_row[f], nx = nb[f];                                           \
      const int64_t ly0 = r0 > top ? r0 - top : 0;                                          \
      const int64_t ly1 = r1 - top < nb[M + f] ? r1 - top : nb[M + f];                      \
      if (ly0 >= ly1) continue; /* the box misses rows r0 <= r < r1 */                      \
      const float ub = bounded ? upper[f] : 0;                                              \
      const uint32_t ub_code = descending_code(ub);                                         \
      const T x0 = X[f], x1 = X[M + f], x2 = X[2 * M + f];                                  \
      const T y0 = Y[f], y1 = Y[M + f], y2 = Y[2 * M + f];                                  \
      const T area = A[f], sg = area > 0 ? (T)1 : (T)-1, absa = area > 0 ? area : -area;    \
      const T kz0 = KZ[f], kz1 = KZ[M + f], kz2 = KZ[2 * M + f];                            \
      T n0 = 0, n1 = 0, n2 = 0;                                                             \
      if (soft) { /* -(1 / |edge opposite v_i|) */                                          \
        T ex = x2 - x1, ey = y2 - y1;                                                       \
        n0 = -((T)1 / (T)sqrt(ex * ex + ey * ey));                                          \
        ex = x0 - x2, ey = y0 - y2;                                                         \
        n1 = -((T)1 / (T)sqrt(ex * ex + ey * ey));                                          \
        ex = x1 - x0, ey = y1 - y0;                                                         \
        n2 = -((T)1 / (T)sqrt(ex * ex + ey * ey));                                          \
      }                                                                                     \
      const int64_t g = gid[f];                                                             \
      for (int64_t ly = ly0; ly < ly1; ++ly) {                                              \
        const T py = C0Y[f] + (T)ly;                                                        \
        const T dy0 = y0 - py, dy1 = y1 - py, dy2 = y2 - py;                                \
        int64_t prow = base[f] + ly * width;                                                \
        for (int64_t lx = 0; lx < nx; ++lx) {                                               \
          const int64_t p = prow + lx;                                                      \
          if (bounded) { /* the face cannot reach this pixel's top k */                     \
            if (k == 1 ? ub < (float)best_key[p] : ub_code > best_code[p * k + k - 1])      \
              continue;                                                                     \
          }                                                                                 \
          const T px = C0X[f] + (T)lx;                                                      \
          const T dx0 = x0 - px, dx1 = x1 - px, dx2 = x2 - px;                              \
          const T sw0 = (dx1 * dy2 - dy1 * dx2) * sg;                                       \
          const T sw1 = (dx2 * dy0 - dy2 * dx0) * sg;                                       \
          const T sw2 = (dx0 * dy1 - dy0 * dx1) * sg;                                       \
          T key;                                                                            \
          if (soft) {                                                                       \
            T l0 = sw0 * n0, l1 = sw1 * n1, l2 = sw2 * n2;                                  \
            T line = l0 > l1 ? l0 : l1;                                                     \
            line = line > l2 ? line : l2;                                                   \
            if (!(line < radius)) continue;                                                 \
            if (by_distance) {                                                              \
              key = -line;                                                                  \
            } else {                                                                        \
              T b0 = sw0 > 0 ? sw0 : 0, b1 = sw1 > 0 ? sw1 : 0, b2 = sw2 > 0 ? sw2 : 0;     \
              key = (b0 * kz0 + b1 * kz1 + b2 * kz2) / (b0 + b1 + b2);                      \
            }                                                                               \
          } else {                                                                          \
            T lo = sw0 < sw1 ? sw0 : sw1;                                                   \
            lo = lo < sw2 ? lo : sw2;                                                       \
            if (!(lo >= 0)) continue;                                                       \
            key = (sw0 * kz0 + sw1 * kz1 + sw2 * kz2) / absa;                               \
          }                                                                                 \
          double *bk = best_key + p * k;                                                    \
          int64_t *bf = best_face + p * k;                                                  \
          if (k == 1) {                                                                     \
            double kd = (double)key;                                                        \
            if (kd > bk[0] || (kd == bk[0] && (bf[0] < 0 || g < bf[0]))) {                  \
              bk[0] = kd;                                                                   \
              bf[0] = g;                                                                    \
            }                                                                               \
            continue;                                                                       \
          }                                                                                 \
          uint32_t code = descending_code((float)key), *bc = best_code + p * k;             \
          int last = k - 1;                                                                 \
          if (code > bc[last] || (code == bc[last] && bf[last] >= 0 && g > bf[last]))       \
            continue;                                                                       \
          int s = last;                                                                     \
          while (s > 0 && (code < bc[s - 1] || (code == bc[s - 1] && g < bf[s - 1]))) {     \
            bc[s] = bc[s - 1];                                                              \
            bk[s] = bk[s - 1];                                                              \
            bf[s] = bf[s - 1];                                                              \
            --s;                                                                            \
          }                                                                                 \
          bc[s] = code;                                                                     \
          bk[s] = (double)key;                                                              \
          bf[s] = g;                                                                        \
        }                                                                                   \
      }                                                                                     \
    }                                                                                       \
    return 0;                                                                               \
  }

SELECT(float)
SELECT(double)
