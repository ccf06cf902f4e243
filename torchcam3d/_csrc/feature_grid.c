/* Native kernels of the 3D feature grids (the "native" backend): the trilinear lookup, forward
 * and backward of F.grid_sample on one (C, D, H, W) grid at P points, with border padding and
 * align_corners=True, the mode torchcam3d.scene.FeatureGrid uses; and the grid's total
 * variation with its gradient (FeatureGrid.total_variation).
 *
 * Built on first use by torchcam3d/_native.py and called through ctypes; the PyTorch version
 * is F.grid_sample itself (torchcam3d/scene/_grid_kernels.py calls one or the other), which
 * the tests compare this kernel with, value and gradients.  The formula, per point
 * (x, y, z) in [-1, 1] (x along W, y along H, z along D):
 *
 *   u = (x + 1) / 2 * (W - 1), clamped to [0, W - 1] (its gradient 0 where clamped, the
 *   bound included, as PyTorch's border padding); likewise v (H) and w (D);
 *   i = floor(u) (at most W - 2), a = u - i; the same for v, w (j, b) and (k, c);
 *   out[p, ch] = sum over the 8 corners of the weights (1 - a or a) (1 - b or b) (1 - c or c)
 *   times grid[ch, k (+1), j (+1), i (+1)].
 *
 * At u = W - 1 the kernel takes i = W - 2 and a = 1 where PyTorch takes i = W - 1 and a = 0:
 * the same value and the same gradient.  A size-1 axis ignores its coordinate (even an
 * infinite one); a coordinate that is NaN gives NaN features and no gradient.  The grid is
 * read through the element strides `st` of its channel, depth, height and width axes (the
 * standard or the channels-last layout); `grad_grid` has the same strides and is accumulated
 * into (a caller that splits the points over threads gives each range its own).  `coords`,
 * `out` and `grad_coords` are (P, 3), (P, C) and (P, 3) row-major.  A call handles the
 * points p0 <= p < p1.
 */
#include <math.h>
#include <stdint.h>

/* One point's cell: the offset of its base corner, the fractions along x, y, z, the scales of
 * d u / d x (0 where clamped) and the weights of the 8 corners; 0 for a NaN coordinate. */
#define CORNERS(T)                                                                            \
  static inline int corners_##T(const T *xyz, int64_t D, int64_t H, int64_t W,                \
                                const int64_t *st, int64_t *base, T *frac, T *scale,          \
                                T *weight) {                                                  \
    const int64_t size[3] = {W, H, D};                                                        \
    int64_t index[3];                                                                         \
    for (int d = 0; d < 3; ++d) {                                                             \
      const T hi = (T)(size[d] - 1);                                                          \
      if (xyz[d] != xyz[d]) return 0;                                                         \
      T u = size[d] > 1 ? (xyz[d] + (T)1) * (T)0.5 * hi : (T)0;                               \
      scale[d] = (T)0.5 * hi;                                                                 \
      if (u <= (T)0) {                                                                        \
        u = (T)0;                                                                             \
        scale[d] = (T)0;                                                                      \
      } else if (u >= hi) {                                                                   \
        u = hi;                                                                               \
        scale[d] = (T)0;                                                                      \
      }                                                                                       \
      int64_t i = (int64_t)u; /* u >= 0: the floor */                                         \
      if (i > size[d] - 2) i = size[d] - 2;                                                   \
      if (i < 0) i = 0;                                                                       \
      index[d] = i;                                                                           \
      frac[d] = size[d] > 1 ? u - (T)i : (T)0;                                                \
    }                                                                                         \
    *base = index[2] * st[1] + index[1] * st[2] + index[0] * st[3];                           \
    for (int n = 0; n < 8; ++n) /* corner n: bit 0 the x step, bit 1 y, bit 2 z */            \
      weight[n] = (n & 1 ? frac[0] : 1 - frac[0]) * (n & 2 ? frac[1] : 1 - frac[1]) *         \
                  (n & 4 ? frac[2] : 1 - frac[2]);                                            \
    return 1;                                                                                 \
  }

/* Offsets of the 8 corners from the base cell (a size-1 axis steps by 0). */
static inline void offsets(int64_t D, int64_t H, int64_t W, const int64_t *st, int64_t *off) {
  const int64_t sx = W > 1 ? st[3] : 0, sy = H > 1 ? st[2] : 0, sz = D > 1 ? st[1] : 0;
  for (int n = 0; n < 8; ++n) off[n] = (n & 1 ? sx : 0) + (n & 2 ? sy : 0) + (n & 4 ? sz : 0);
}

#define FORWARD(T)                                                                            \
  void torchcam3d_grid3_forward_##T(const T *grid, int64_t C, int64_t D, int64_t H,           \
                                    int64_t W, const int64_t *st, const T *coords, int64_t p0, \
                                    int64_t p1, T *out) {                                     \
    const int64_t plane = st[0];                                                              \
    int64_t off[8];                                                                           \
    offsets(D, H, W, st, off);                                                                \
    for (int64_t p = p0; p < p1; ++p) {                                                       \
      int64_t base;                                                                           \
      T f[3], s[3], w[8];                                                                     \
      T *o = out + p * C;                                                                     \
      if (!corners_##T(coords + 3 * p, D, H, W, st, &base, f, s, w)) {                        \
        for (int64_t ch = 0; ch < C; ++ch) o[ch] = (T)NAN;                                    \
        continue;                                                                             \
      }                                                                                       \
      for (int64_t ch = 0; ch < C; ++ch) {                                                    \
        const T *g = grid + ch * plane + base;                                                \
        T acc = 0;                                                                            \
        for (int n = 0; n < 8; ++n) acc += w[n] * g[off[n]];                                  \
        o[ch] = acc;                                                                          \
      }                                                                                       \
    }                                                                                         \
  }

#define BACKWARD(T)                                                                           \
  void torchcam3d_grid3_backward_##T(const T *grid, int64_t C, int64_t D, int64_t H,          \
                                     int64_t W, const int64_t *st, const T *coords, int64_t p0, \
                                     int64_t p1, const T *grad_out, T *grad_grid,             \
                                     T *grad_coords) {                                        \
    const int64_t plane = st[0];                                                              \
    int64_t off[8];                                                                           \
    offsets(D, H, W, st, off);                                                                \
    for (int64_t p = p0; p < p1; ++p) {                                                       \
      int64_t base;                                                                           \
      T f[3], s[3], w[8];                                                                     \
      const T *go = grad_out + p * C;                                                         \
      T *gc = grad_coords ? grad_coords + 3 * p : 0;                                          \
      if (!corners_##T(coords + 3 * p, D, H, W, st, &base, f, s, w)) {                        \
        if (gc) gc[0] = gc[1] = gc[2] = 0;                                                    \
        continue;                                                                             \
      }                                                                                       \
      if (grad_grid) {                                                                        \
        for (int64_t ch = 0; ch < C; ++ch) {                                                  \
          T *g = grad_grid + ch * plane + base;                                               \
          const T d = go[ch];                                                                 \
          for (int n = 0; n < 8; ++n) g[off[n]] += w[n] * d;                                  \
        }                                                                                     \
      }                                                                                       \
      if (gc) {                                                                               \
        /* d out / d frac along each axis: differences of the corner values across it */      \
        T da = 0, db = 0, dc = 0;                                                             \
        const T ax = f[0], by = f[1], cz = f[2];                                              \
        for (int64_t ch = 0; ch < C; ++ch) {                                                  \
          const T *g = grid + ch * plane + base;                                              \
          T v[8];                                                                             \
          for (int n = 0; n < 8; ++n) v[n] = g[off[n]];                                       \
          const T e00 = v[1] - v[0], e10 = v[3] - v[2], e01 = v[5] - v[4], e11 = v[7] - v[6]; \
          const T n00 = v[2] - v[0], n10 = v[3] - v[1], n01 = v[6] - v[4], n11 = v[7] - v[5]; \
          const T t00 = v[4] - v[0], t10 = v[5] - v[1], t01 = v[6] - v[2], t11 = v[7] - v[3]; \
          const T d = go[ch];                                                                 \
          da += d * ((1 - cz) * ((1 - by) * e00 + by * e10) + cz * ((1 - by) * e01 + by * e11)); \
          db += d * ((1 - cz) * ((1 - ax) * n00 + ax * n10) + cz * ((1 - ax) * n01 + ax * n11)); \
          dc += d * ((1 - by) * ((1 - ax) * t00 + ax * t10) + by * ((1 - ax) * t01 + ax * t11)); \
        }                                                                                     \
        gc[0] = da * s[0];                                                                    \
        gc[1] = db * s[1];                                                                    \
        gc[2] = dc * s[2];                                                                    \
      }                                                                                       \
    }                                                                                         \
  }

CORNERS(float)
CORNERS(double)
FORWARD(float)
FORWARD(double)
BACKWARD(float)
BACKWARD(double)

/* Total variation of one (C, D, H, W) grid with strides st: over the three spatial axes, the
 * mean over all neighbour pairs and channels of the squared difference, as
 * sum_a mean(diff(g, a)^2) (FeatureGrid.total_variation's PyTorch formula); the value in
 * *value (accumulated in double) and its gradient written to grad (the grid's strides), in one
 * pass over the cells: per cell and axis a with n_a pairs, the gradient is
 * (2 / n_a) ((g - g_prev) - (g_next - g)) over the neighbours that exist.  The channels are
 * the innermost loop (stride 1 in the channels-last layout).
 */
#define TOTAL_VARIATION(T)                                                                    \
  void torchcam3d_grid3_tv_##T(const T *grid, int64_t C, int64_t D, int64_t H, int64_t W,     \
                               const int64_t *st, T *grad, double *value) {                   \
    const int64_t size[3] = {D, H, W};                                                        \
    double inv[3];                                                                            \
    T k[3];                                                                                   \
    for (int a = 0; a < 3; ++a) {                                                             \
      inv[a] = size[a] > 1 ? 1.0 / ((double)C * (double)(D * H * W / size[a]) *               \
                                    (double)(size[a] - 1))                                    \
                           : 0.0;                                                             \
      k[a] = (T)(2.0 * inv[a]);                                                               \
    }                                                                                         \
    double acc[3] = {0, 0, 0};                                                                \
    for (int64_t z = 0; z < D; ++z)                                                           \
      for (int64_t y = 0; y < H; ++y) {                                                       \
        T part[3] = {0, 0, 0};                                                                \
        for (int64_t x = 0; x < W; ++x) {                                                     \
          const int64_t o = z * st[1] + y * st[2] + x * st[3];                                \
          const int64_t pos[3] = {z, y, x};                                                   \
          const int has_next[3] = {z + 1 < D, y + 1 < H, x + 1 < W};                          \
          for (int64_t c = 0; c < C; ++c) {                                                   \
            const int64_t i = o + c * st[0];                                                  \
            const T v = grid[i];                                                              \
            T gi = 0;                                                                         \
            for (int a = 0; a < 3; ++a) {                                                     \
              const int64_t step = st[1 + a];                                                 \
              if (has_next[a]) {                                                              \
                const T d = grid[i + step] - v;                                               \
                part[a] += d * d;                                                             \
                gi -= k[a] * d;                                                               \
              }                                                                               \
              if (pos[a] > 0) gi += k[a] * (v - grid[i - step]);                              \
            }                                                                                 \
            grad[i] = gi;                                                                     \
          }                                                                                   \
        }                                                                                     \
        for (int a = 0; a < 3; ++a) acc[a] += (double)part[a];                                \
      }                                                                                       \
    *value = acc[0] * inv[0] + acc[1] * inv[1] + acc[2] * inv[2];                             \
  }

TOTAL_VARIATION(float)
TOTAL_VARIATION(double)
