/* The OET voxeliser's CPU kernel: the algorithm of o3f_maniskill/oet.py, one box at a time in C.

   A voxel's value is the largest code among the boxes that contain its centre (box frame, boundary
   inclusive). Per box: the voxel columns under its world-frame bounds, and in each column the run of
   voxels where the column's vertical line lies inside all three slabs |(p - c) . a_k| <= h_k, solved
   for z in closed form (oet.py's _boxes states the formula). Every voxel a box touches is written
   once with max(old, code), so no sorting by code is needed and only the voxels inside some box are
   ever touched: the cost is the boxes' columns and voxels, not the grid.

   The numpy and torch back ends compute the same quantities with row-affine updates; this one
   evaluates each column directly (float64 throughout). Compiled without floating-point contraction
   (pyproject.toml) so that every platform rounds the same way.

   Python calls oet_voxelize through ctypes (o3f_maniskill/oet.py, which checks shapes and dtypes and
   finds this library where setuptools built it as the extension o3f_maniskill._oet_kernel; it is
   never imported as a module, so it needs no Python headers, only a C compiler). */
#include <math.h>
#include <stdint.h>

/* Inline min/max/ceil/floor: libm's fmin/fmax/ceil/floor are calls on baseline x86-64 (NaN rules, no
   SSE4.1), a dozen a column. Inputs are finite (checked per box); ceil_to/floor_to take values already
   clamped to a small range, so the truncating cast is exact. */
static inline double max2(double a, double b) { return a > b ? a : b; }
static inline double min2(double a, double b) { return a < b ? a : b; }
static inline int64_t ceil_to(double v) { int64_t t = (int64_t)v; return t < v ? t + 1 : t; }
static inline int64_t floor_to(double v) { int64_t t = (int64_t)v; return t > v ? t - 1 : t; }

/* The argument list's version: oet.py refuses a library built from another one (a stale build). */
int64_t oet_kernel_abi(void) { return 1; }

/* Returns -1 when done; otherwise the flat index (env * num_boxes + box) of the first box with a
   code outside 0..num_codes-1 (nothing written), or, as -2 - index, of the first coded box with a
   non-finite centre, quaternion or size, or a zero quaternion (boxes before it are written). */
int64_t oet_voxelize(const double *centers, const double *quats, const double *half_sizes,
                     const int64_t *codes, int64_t num_envs, int64_t num_boxes, double lower_x,
                     double lower_y, double lower_z, double voxel, int64_t X, int64_t Y, int64_t Z,
                     double tolerance, int64_t num_codes, uint8_t *out) {
    const int64_t total = num_envs * num_boxes;
    for (int64_t b = 0; b < total; ++b)  /* checked before any write: a bad call changes nothing */
        if (codes[b] < 0 || codes[b] >= num_codes) return b;
    const double lower[3] = {lower_x, lower_y, lower_z};
    const int64_t dims[3] = {X, Y, Z};
    for (int64_t b = 0; b < total; ++b) {
        const int64_t code = codes[b];
        if (code == 0) continue;
        const double *c = centers + 3 * b, *q = quats + 4 * b, *hs = half_sizes + 3 * b;
        const double w = q[0], x = q[1], y = q[2], z = q[3];
        const double n2 = w * w + x * x + y * y + z * z;
        /* rot[r][k]: world axis r of box axis k (any quaternion norm) */
        const double rot[3][3] = {
            {(w * w + x * x - y * y - z * z) / n2, (2 * x * y - 2 * w * z) / n2, (2 * x * z + 2 * w * y) / n2},
            {(2 * x * y + 2 * w * z) / n2, (w * w - x * x + y * y - z * z) / n2, (2 * y * z - 2 * w * x) / n2},
            {(2 * x * z - 2 * w * y) / n2, (2 * y * z + 2 * w * x) / n2, (w * w - x * x - y * y + z * z) / n2},
        };
        const double h[3] = {hs[0] + tolerance, hs[1] + tolerance, hs[2] + tolerance};
        int finite = isfinite(n2) && n2 > 0;
        for (int k = 0; k < 3; ++k) finite = finite && isfinite(c[k]) && isfinite(h[k]);
        if (!finite) return -2 - b;
        /* the voxel indices whose centres lower + (i + 0.5) v lie in the world bounds */
        int64_t first[3], last[3];
        int empty = 0;
        for (int r = 0; r < 3; ++r) {
            const double e = fabs(rot[r][0]) * h[0] + fabs(rot[r][1]) * h[1] + fabs(rot[r][2]) * h[2];
            first[r] = ceil_to(min2(max2((c[r] - e - lower[r]) / voxel - 0.5, -1.0), (double)dims[r]));
            last[r] = floor_to(max2(min2((c[r] + e - lower[r]) / voxel - 0.5, (double)dims[r]), -1.0));
            first[r] = first[r] < 0 ? 0 : first[r];
            last[r] = last[r] > dims[r] - 1 ? dims[r] - 1 : last[r];
            empty = empty || last[r] < first[r];
        }
        if (empty) continue;
        /* slab k along the column's line: kz in [m_k - r_k, m_k + r_k], m_k = off - s_k / (a_kz v) */
        double neg_inv[3], radius[3];
        for (int k = 0; k < 3; ++k) {
            /* an axis level with the table: the slab holds the whole line or none of it */
            const double az = fabs(rot[2][k]) < 1e-9 ? 1e-12 : rot[2][k];
            neg_inv[k] = -1.0 / (az * voxel);
            radius[k] = fabs(h[k] * neg_inv[k]);
        }
        const double off = (c[2] - lower[2]) / voxel - 0.5;
        const uint8_t value = (uint8_t)code;
        uint8_t *env_out = out + (b / num_boxes) * X * Y * Z;
        for (int64_t i = first[0]; i <= last[0]; ++i) {
            const double dx = lower[0] + (i + 0.5) * voxel - c[0];
            for (int64_t j = first[1]; j <= last[1]; ++j) {
                const double dy = lower[1] + (j + 0.5) * voxel - c[1];
                double lo = -INFINITY, hi = INFINITY;
                for (int k = 0; k < 3; ++k) {
                    const double m = (dx * rot[0][k] + dy * rot[1][k]) * neg_inv[k] + off;
                    lo = max2(lo, m - radius[k]);
                    hi = min2(hi, m + radius[k]);
                }
                const int64_t k0 = ceil_to(min2(max2(lo, 0.0), (double)Z));
                const int64_t k1 = floor_to(max2(min2(hi, (double)(Z - 1)), -1.0));
                uint8_t *column = env_out + (i * Y + j) * Z;
                for (int64_t kz = k0; kz <= k1; ++kz)
                    if (column[kz] < value) column[kz] = value;
            }
        }
    }
    return -1;
}
