/* The cost volume's inner loop, fused: project one chunk's points with every candidate translation, add each landing
 * point's row into its pixel, and turn the sums into the scatter-mean (calib_app/mafree/native.py builds and
 * loads this file; cost_volume.py calls it).
 *
 * The arithmetic is the torch path's (project_chunk + scatter_sum + PoseCostVolume._mean_sum), operation for
 * operation in float32, so the same (candidate, point) pairs land on the same pixels and each pixel's rows are added
 * in the same order; only the correlation dot products and the mean's last rounding may differ by float error.
 * Compiled without FMA contraction (-ffp-contract=off) for that reason.
 * Per candidate: a branch-free pass over a block of points that the compiler vectorises (depth, projection,
 * bounds, pixel index; a branch per point would be mispredicted about half the time), the landing rows added into
 * an accumulator of one candidate (w * h * kt floats: it stays in the L2 cache), then the means written out.
 */
#include <stdint.h>
#include <string.h>

#define BLOCK 256

/* qx, qy, qz: (nv,) rotated points (camera axes, translation not added); keep: (nv,) their rows in `rows`;
 * t: (mc, 3) candidate translations; rows: (n, kt) per point: k values, then 1 (the count), then the weight when
 * has_w. acc: (w * h * kt) scratch. Outputs per candidate m and pixel x: mean[m, x, :k] = base[x] + sum / count
 * (sum / max(count, 1) without base; base alone where no point lands), count[m, x], wsum[m, x] (when has_w);
 * with wdir (k,) (needs has_w) every mean also gets wsum * wdir (the factored first layer's a_w3 W~3d term).
 * With dir != NULL (the correlation channel): each hit's row is rows[keep] + dot * dir in its first kc columns,
 * dot = f3d[keep] . f2d[pixel] over f channels (f3d: (n, f), f2d: (w * h, f)).
 * Returns the number of hits. */
int64_t project_scatter_mean(const float *restrict qx, const float *restrict qy, const float *restrict qz,
                             const int64_t *restrict keep, int64_t nv, const float *restrict t, int64_t mc,
                             float fx, float fy, float cx, float cy, int64_t w, int64_t h, float min_depth,
                             const float *restrict rows, int64_t kt, int64_t k, int64_t has_w,
                             const float *restrict wdir, const float *restrict base, float *restrict mean,
                             float *restrict count,
                             float *restrict wsum, float *restrict acc,
                             const float *restrict f3d, const float *restrict f2d, int64_t f,
                             const float *restrict dir, int64_t kc)
{
    const float u_lo = -0.5f, u_hi = (float)w - 0.5f, v_lo = -0.5f, v_hi = (float)h - 0.5f;
    const int32_t wi = (int32_t)w;
    const int64_t hw = w * h;
    int64_t hits = 0;
    int32_t pix[BLOCK], sel[BLOCK];
    for (int64_t m = 0; m < mc; ++m) {
        const float tx = t[3 * m], ty = t[3 * m + 1], tz = t[3 * m + 2];
        memset(acc, 0, (size_t)(hw * kt) * sizeof(float));
        for (int64_t i0 = 0; i0 < nv; i0 += BLOCK) {
            const int nb = (int)(nv - i0 < BLOCK ? nv - i0 : BLOCK);
            const float *bx = qx + i0, *by = qy + i0, *bz = qz + i0;
            for (int j = 0; j < nb; ++j) {  /* vectorised: no branches */
                const float Z = bz[j] + tz;
                const float inv_z = 1.0f / Z;
                const float u = ((bx[j] + tx) * inv_z) * fx + cx;
                const float v = ((by[j] + ty) * inv_z) * fy + cy;
                const int ok = (Z > min_depth) & (u >= u_lo) & (u < u_hi) & (v >= v_lo) & (v < v_hi);
                /* u + 0.5 >= 0 where ok, so truncation is the torch path's floor; the integer v * w + u is exact,
                 * as that path's float32 one is (w * h < 2^24); converted only where ok (else 0) */
                const int32_t iu = (int32_t)(ok ? u + 0.5f : 0.0f), iv = (int32_t)(ok ? v + 0.5f : 0.0f);
                pix[j] = ok ? iv * wi + iu : -1;
            }
            int n = 0;
            for (int j = 0; j < nb; ++j) {  /* compaction without branches */
                sel[n] = j;
                n += pix[j] >= 0;
            }
            for (int s = 0; s < n; ++s) {
                const int j = sel[s];
                const int64_t p = keep[i0 + j];
                const float *restrict row = rows + p * kt;
                float *restrict cell = acc + (int64_t)pix[j] * kt;
                if (dir != 0) {
                    const float *a = f3d + p * f, *b = f2d + (int64_t)pix[j] * f;
                    float part[8] = {0, 0, 0, 0, 0, 0, 0, 0};  /* 8 partial sums: vectorisable */
                    int64_t c = 0;
                    for (; c + 8 <= f; c += 8)
                        for (int l = 0; l < 8; ++l)
                            part[l] += a[c + l] * b[c + l];
                    float dot = ((part[0] + part[1]) + (part[2] + part[3]))
                                + ((part[4] + part[5]) + (part[6] + part[7]));
                    for (; c < f; ++c)
                        dot += a[c] * b[c];
                    for (c = 0; c < kc; ++c)
                        cell[c] += row[c] + dot * dir[c];
                    for (c = kc; c < kt; ++c)
                        cell[c] += row[c];
                } else {
                    for (int64_t c = 0; c < kt; ++c)
                        cell[c] += row[c];
                }
            }
            hits += n;
        }
        float *restrict mo = mean + m * hw * k;
        float *restrict co = count + m * hw;
        for (int64_t x = 0; x < hw; ++x) {
            const float *restrict cell = acc + x * kt;
            const float cnt = cell[k];
            const float clamped = cnt > 1.0f ? cnt : 1.0f;
            co[x] = cnt;
            if (base != 0) {
                const float r = 1.0f / clamped;
                for (int64_t c = 0; c < k; ++c)
                    mo[x * k + c] = base[x * k + c] + cell[c] * r;
            } else {
                for (int64_t c = 0; c < k; ++c)
                    mo[x * k + c] = cell[c] / clamped;
            }
        }
        if (has_w) {
            float *restrict wo = wsum + m * hw;
            for (int64_t x = 0; x < hw; ++x)
                wo[x] = acc[x * kt + k + 1];
            if (wdir != 0)
                for (int64_t x = 0; x < hw; ++x)
                    for (int64_t c = 0; c < k; ++c)
                        mo[x * k + c] += wo[x] * wdir[c];
        }
    }
    return hits;
}

/* cost_volume.cull_points for an undistorted, unskewed camera, in the same float32 operations: writes the indices
 * of the points q (n, 3) that may land in the image [xa, xb] x [ya, yb] (normalised coordinates) for some translation
 * in the box [t_lo, t_hi] (3,) into idx (n,), ascending; returns their number. scale * (1 + |q|_max + t_abs) is the
 * slack that keeps the test conservative under rounding. */
int64_t cull_box(const float *restrict q, int64_t n, const float *restrict t_lo, const float *restrict t_hi,
                 float min_depth, float xa, float xb, float ya, float yb, float scale, float t_abs,
                 int64_t *restrict idx)
{
    int64_t kept = 0;
    for (int64_t i = 0; i < n; ++i) {
        const float x = q[3 * i], y = q[3 * i + 1], z = q[3 * i + 2];
        const float z_lo = z + t_lo[2], z_hi = z + t_hi[2];
        const float z0 = z_lo > min_depth ? z_lo : min_depth, z1 = z_hi > min_depth ? z_hi : min_depth;
        float amax = x < 0 ? -x : x;
        const float ay = y < 0 ? -y : y, az = z < 0 ? -z : z;
        amax = ay > amax ? ay : amax;
        amax = az > amax ? az : amax;
        const float slack = scale * ((1.0f + amax) + t_abs);
        int ok = z_hi > min_depth;
        const float lx = (x + t_lo[0]) - slack, hx = (x + t_hi[0]) + slack;
        const float ly = (y + t_lo[1]) - slack, hy = (y + t_hi[1]) + slack;
        const float bx0 = xb * z0, bx1 = xb * z1, by0 = yb * z0, by1 = yb * z1;
        const float ax0 = hx - xa * z0, ax1 = hx - xa * z1, ay0 = hy - ya * z0, ay1 = hy - ya * z1;
        ok &= (bx0 > bx1 ? bx0 : bx1) >= lx;
        ok &= (ax0 > ax1 ? ax0 : ax1) >= 0.0f;
        ok &= (by0 > by1 ? by0 : by1) >= ly;
        ok &= (ay0 > ay1 ? ay0 : ay1) >= 0.0f;
        idx[kept] = i;
        kept += ok;
    }
    return kept;
}
