/* Richardson–Lucy scattering compensation (spec: lfkernels/tof/deconvolution.py, docs/design.md §4c).
 *
 * P planes of H×W float32 at once (the four buckets of a complex ToF signal, or one amplitude image);
 * the PSF as J kernels of kh×kw taps (J > 1: a radially varying PSF, mixed per pixel by the hat
 * weights alpha[J][H][W]). Direct convolution — kh·kw multiply-adds per pixel and kernel — with the
 * reference's boundary rules:
 *   forward  H f (p) = Σ_j α_j(p) Σ_m h_j[m] f_edge(p − m)        (edge-replicated f)
 *   adjoint Hᵀ y (p) = Σ_j Σ_m h_j[m] α_j(p + m) y_zero(p + m)     (zero outside the image)
 * with m = (a − ry, b − rx) over the kernel's taps. One RL iteration is rl_ratio then rl_update:
 *   ratio = g / H f (0 where H f ≤ eps),   f ← max(f · Hᵀ ratio / norm, 0),   norm = Hᵀ 1.
 */

__kernel void rl_ratio(__global const float *f, __global const float *g, __global const float *h,
                       __global const float *alpha, const int J, const int kh, const int kw, const int H,
                       const int W, const float eps, __global float *ratio) {
    const int x = get_global_id(0), y = get_global_id(1), pl = get_global_id(2);
    if (x >= W || y >= H) return;
    const int ry = kh / 2, rx = kw / 2, N = H * W;
    __global const float *fp = f + pl * N;
    float hf = 0.0f;
    for (int j = 0; j < J; ++j) {
        __global const float *hj = h + j * kh * kw;
        float s = 0.0f;
        for (int a = 0; a < kh; ++a) {
            const int yy = clamp(y - a + ry, 0, H - 1);
            for (int b = 0; b < kw; ++b) s += hj[a * kw + b] * fp[yy * W + clamp(x - b + rx, 0, W - 1)];
        }
        hf += (J > 1 ? alpha[j * N + y * W + x] : 1.0f) * s;
    }
    const int n = pl * N + y * W + x;
    ratio[n] = hf > eps ? g[n] / hf : 0.0f;
}

/* Hᵀ y at (x, y) of plane pl (y of that plane), alpha-weighted per kernel */
inline float rl_adjoint(__global const float *yp, __global const float *h, __global const float *alpha,
                        const int J, const int kh, const int kw, const int H, const int W, const int x,
                        const int y) {
    const int ry = kh / 2, rx = kw / 2, N = H * W;
    float out = 0.0f;
    for (int j = 0; j < J; ++j) {
        __global const float *hj = h + j * kh * kw;
        for (int a = 0; a < kh; ++a) {
            const int yy = y + a - ry;
            if (yy < 0 || yy >= H) continue;
            for (int b = 0; b < kw; ++b) {
                const int xx = x + b - rx;
                if (xx < 0 || xx >= W) continue;
                const int q = yy * W + xx;
                out += hj[a * kw + b] * (J > 1 ? alpha[j * N + q] : 1.0f) * yp[q];
            }
        }
    }
    return out;
}

__kernel void rl_norm(__global const float *ones, __global const float *h, __global const float *alpha, const int J,
                      const int kh, const int kw, const int H, const int W, const float eps, __global float *norm) {
    /* norm = max(Hᵀ 1, eps) (one plane) */
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= W || y >= H) return;
    const float v = rl_adjoint(ones, h, alpha, J, kh, kw, H, W, x, y);
    norm[y * W + x] = v > eps ? v : eps;
}

__kernel void rl_update(__global float *f, __global const float *ratio, __global const float *norm,
                        __global const float *h, __global const float *alpha, const int J, const int kh,
                        const int kw, const int H, const int W, __global float *fnew) {
    const int x = get_global_id(0), y = get_global_id(1), pl = get_global_id(2);
    if (x >= W || y >= H) return;
    const int N = H * W, n = pl * N + y * W + x;
    const float v = f[n] * rl_adjoint(ratio + pl * N, h, alpha, J, kh, kw, H, W, x, y) / norm[y * W + x];
    fnew[n] = v > 0.0f ? v : 0.0f;
}
