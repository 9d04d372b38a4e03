/* Stage 1 — separable 4D gradient filtering (spec: lfkernels/reference/gradients.py).
 *
 * mid_diff:    M = (L0 + L1) / 2 and Δ = L1 - L0, elementwise.
 * filter_axis: y[n] = Σ_m taps[m] x[n + (m - r) * stride] along one axis of length n_axis, with the
 *              border extension of the reference: BORDER 0 = "odd" (x[-m] = 2 x[0] - x[m]),
 *              1 = "reflect" (x[-m] = x[m]). Requires r <= n_axis - 1 (checked on the host).
 * One work-item per output sample; each reads 2r + 1 inputs (cached: neighbours share them).
 */

__kernel void mid_diff(__global const float *L0, __global const float *L1,
                       __global float *mid, __global float *diff, const long n) {
    const long g = get_global_id(0);
    if (g >= n) return;
    const float a = L0[g], b = L1[g];
    mid[g] = 0.5f * (a + b);
    diff[g] = b - a;
}

inline float sample_ext(__global const float *x, long base, long stride, int a, int n, int border) {
    /* value at axis position a (possibly outside 0..n-1) of the line starting at base */
    if (a < 0) {
        const float m = x[base + (long)(-a) * stride];
        return border == 0 ? 2.0f * x[base] - m : m;
    }
    if (a >= n) {
        const int e = n - 1;
        const float m = x[base + (long)(2 * e - a) * stride];
        return border == 0 ? 2.0f * x[base + (long)e * stride] - m : m;
    }
    return x[base + (long)a * stride];
}

__kernel void filter_axis(__global const float *x, __global float *y, __constant float *taps,
                          const int radius, const int n_axis, const long stride, const int border,
                          const long n_total) {
    const long g = get_global_id(0);
    if (g >= n_total) return;
    const int a = (int)((g / stride) % n_axis);
    const long base = g - (long)a * stride;
    float acc = 0.0f;
    for (int m = -radius; m <= radius; ++m) {
        const float h = taps[m + radius];
        if (h != 0.0f) acc += h * sample_ext(x, base, stride, a + m, n_axis, border);
    }
    y[g] = acc;
}
