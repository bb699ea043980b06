// Fused multiresolution hash encoding, forward and backward, for K stacked grids on the CPU.
// Layout and formulas: online/model/hashgrid.py (tiny-cuda-nn's). Plain C ABI (called with
// ctypes), OpenMP threads. Built with -ffp-contract=off so that pos = x * scale + 0.5 rounds
// like the torch reference (two roundings, no FMA), which keeps floor() identical.
//
// One pass serves up to two grids on the same points (the model's shape grid on all N points
// of an object, its appearance grid on the first nb ≤ N of them): corners, weights and table
// entries are computed once per point and level and used for both tables.
#include <cstdint>
#include <cstring>
#include <vector>
#include <omp.h>

namespace {

struct Level {
    float scale;
    uint32_t res, res2;
    uint32_t size;
    uint32_t mask;  // size - 1 when size is a power of two, else 0
    int64_t offset;  // in entries
    int hashed;
};

inline float clamp01(float v) { return v < 0.f ? 0.f : (v > 1.f ? 1.f : v); }

inline uint32_t wrap(uint32_t h, const Level& L) {
    // h mod size, exactly: a mask for power-of-two tables, else a division only when needed.
    if (L.mask) return h & L.mask;
    return h >= L.size ? h % L.size : h;
}

// The 8 corners of point (px, py, pz) in level L: table entries e[c] and trilinear weights w[c]
// (corner c = (c & 1, (c >> 1) & 1, (c >> 2) & 1), weight (wx · wy) · wz as the reference).
inline void corners(const Level& L, float px, float py, float pz, uint32_t e[8], float w[8]) {
    float p[3] = {px * L.scale, py * L.scale, pz * L.scale};
    uint32_t g[3];
    float f[3];
    for (int d = 0; d < 3; ++d) {
        p[d] = p[d] + 0.5f;
        float fl = __builtin_floorf(p[d]);
        g[d] = (uint32_t)(int)fl;
        f[d] = p[d] - fl;
    }
    uint32_t hx[2], hy[2], hz[2];
    if (L.hashed) {
        hx[0] = g[0]; hx[1] = g[0] + 1u;
        hy[0] = g[1] * 2654435761u; hy[1] = (g[1] + 1u) * 2654435761u;
        hz[0] = g[2] * 805459861u; hz[1] = (g[2] + 1u) * 805459861u;
        for (int c = 0; c < 8; ++c)
            e[c] = wrap(hx[c & 1] ^ hy[(c >> 1) & 1] ^ hz[(c >> 2) & 1], L);
    } else {
        hx[0] = g[0]; hx[1] = g[0] + 1u;
        hy[0] = g[1] * L.res; hy[1] = (g[1] + 1u) * L.res;
        hz[0] = g[2] * L.res2; hz[1] = (g[2] + 1u) * L.res2;
        for (int c = 0; c < 8; ++c)
            e[c] = wrap(hx[c & 1] + hy[(c >> 1) & 1] + hz[(c >> 2) & 1], L);
    }
    const float wx[2] = {1.f - f[0], f[0]}, wy[2] = {1.f - f[1], f[1]},
                wz[2] = {1.f - f[2], f[2]};
    for (int c = 0; c < 8; ++c) w[c] = wx[c & 1] * wy[(c >> 1) & 1] * wz[(c >> 2) & 1];
}

// Grid a on all N points of each object, grid b (when pb) on the first nb of them.
// x (K, N, 3); pa, pb (K, E·F); oa (K, N, L·F); ob (K, nb, L·F).
template <int F>
void forward_impl(const float* x, const float* pa, const float* pb, float* oa, float* ob,
                  int64_t K, int64_t N, int64_t nb, const std::vector<Level>& levels,
                  int64_t n_entries, int threads) {
    const int nl = (int)levels.size();
    const int64_t total = K * N;
    const int64_t LF = (int64_t)nl * F;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < total; ++i) {
        const int64_t k = i / N, j = i - k * N;
        const bool two = pb != nullptr && j < nb;
        const float* ta = pa + k * n_entries * F;
        const float* tb = two ? pb + k * n_entries * F : nullptr;
        const float px = clamp01(x[3 * i]), py = clamp01(x[3 * i + 1]), pz = clamp01(x[3 * i + 2]);
        float* o = oa + i * LF;
        float* q = two ? ob + (k * nb + j) * LF : nullptr;
        for (int l = 0; l < nl; ++l) {
            const Level& L = levels[l];
            uint32_t e[8];
            float w[8];
            corners(L, px, py, pz, e, w);
            float acc[F];
            for (int f = 0; f < F; ++f) acc[f] = 0.f;
            const float* tl = ta + L.offset * F;
            for (int c = 0; c < 8; ++c) {
                const float* t = tl + (int64_t)e[c] * F;
                for (int f = 0; f < F; ++f) acc[f] += w[c] * t[f];
            }
            for (int f = 0; f < F; ++f) o[l * F + f] = acc[f];
            if (two) {
                for (int f = 0; f < F; ++f) acc[f] = 0.f;
                const float* ul = tb + L.offset * F;
                for (int c = 0; c < 8; ++c) {
                    const float* t = ul + (int64_t)e[c] * F;
                    for (int f = 0; f < F; ++f) acc[f] += w[c] * t[f];
                }
                for (int f = 0; f < F; ++f) q[l * F + f] = acc[f];
            }
        }
    }
}

// Gradients of forward_impl w.r.t. the tables: ga (K, E·F) from go_a (K, N, L·F), and gb from
// go_b (K, nb, L·F) when gb. Each thread scatters into its own buffers (no atomics), summed after.
template <int F>
void backward_impl(const float* x, const float* go_a, const float* go_b, float* ga, float* gb,
                   int64_t K, int64_t N, int64_t nb, const std::vector<Level>& levels,
                   int64_t n_entries, int threads) {
    const int nl = (int)levels.size();
    const int64_t total = K * N;
    const int64_t LF = (int64_t)nl * F;
    const int64_t P = K * n_entries * F;
    const int ngrids = gb != nullptr ? 2 : 1;
    if (threads < 1) threads = 1;
    std::vector<float> bufs((size_t)(threads > 1 ? threads - 1 : 0) * (size_t)(ngrids * P), 0.f);
    std::memset(ga, 0, sizeof(float) * (size_t)P);
    if (gb) std::memset(gb, 0, sizeof(float) * (size_t)P);
#pragma omp parallel num_threads(threads)
    {
        const int tid = omp_get_thread_num();
        const int nt = omp_get_num_threads();
        float* bufa = tid == 0 ? ga : bufs.data() + (size_t)(tid - 1) * (size_t)(ngrids * P);
        float* bufb = gb == nullptr ? nullptr : (tid == 0 ? gb : bufa + P);
        const int64_t chunk = (total + nt - 1) / nt;
        const int64_t lo = tid * chunk, hi = lo + chunk < total ? lo + chunk : total;
        for (int64_t i = lo; i < hi; ++i) {
            const int64_t k = i / N, j = i - k * N;
            const bool two = bufb != nullptr && j < nb;
            float* gta = bufa + k * n_entries * F;
            float* gtb = two ? bufb + k * n_entries * F : nullptr;
            const float px = clamp01(x[3 * i]), py = clamp01(x[3 * i + 1]),
                        pz = clamp01(x[3 * i + 2]);
            const float* g = go_a + i * LF;
            const float* h = two ? go_b + (k * nb + j) * LF : nullptr;
            for (int l = 0; l < nl; ++l) {
                const Level& L = levels[l];
                uint32_t e[8];
                float w[8];
                corners(L, px, py, pz, e, w);
                float gl[F];
                for (int f = 0; f < F; ++f) gl[f] = g[l * F + f];
                float* tl = gta + L.offset * F;
                for (int c = 0; c < 8; ++c) {
                    float* t = tl + (int64_t)e[c] * F;
                    for (int f = 0; f < F; ++f) t[f] += w[c] * gl[f];
                }
                if (two) {
                    for (int f = 0; f < F; ++f) gl[f] = h[l * F + f];
                    float* ul = gtb + L.offset * F;
                    for (int c = 0; c < 8; ++c) {
                        float* t = ul + (int64_t)e[c] * F;
                        for (int f = 0; f < F; ++f) t[f] += w[c] * gl[f];
                    }
                }
            }
        }
    }
    if (threads > 1) {
        for (int gi = 0; gi < ngrids; ++gi) {
            float* dst = gi == 0 ? ga : gb;
#pragma omp parallel for schedule(static) num_threads(threads)
            for (int64_t p = 0; p < P; ++p) {
                float s = dst[p];
                for (int t = 0; t < threads - 1; ++t)
                    s += bufs[(size_t)t * (size_t)(ngrids * P) + (size_t)gi * (size_t)P + p];
                dst[p] = s;
            }
        }
    }
}

std::vector<Level> make_levels(int n_levels, const float* scales, const int64_t* res,
                               const int64_t* sizes, const int64_t* offsets,
                               const uint8_t* hashed) {
    std::vector<Level> v((size_t)n_levels);
    for (int l = 0; l < n_levels; ++l) {
        const uint32_t r = (uint32_t)res[l], s = (uint32_t)sizes[l];
        const uint32_t mask = (s & (s - 1)) == 0 ? s - 1 : 0;
        v[l] = Level{scales[l], r, r * r, s, mask, offsets[l], (int)hashed[l]};
    }
    return v;
}

}  // namespace

extern "C" {

int priorlib_hg_version() { return 2; }

// Encodes x (K, N, 3) with tables pa into oa (K, N, L·F) and, when pb is not null, with tables
// pb into ob (K, nb, L·F) for the first nb points of each object, in one pass.
// Returns 0 on success, -1 for an unsupported feature count, -2 for nb outside [0, N].
int priorlib_hg_forward2(const float* x, const float* pa, const float* pb, float* oa, float* ob,
                         int64_t K, int64_t N, int64_t nb, int n_levels, int n_features,
                         const float* scales, const int64_t* res, const int64_t* sizes,
                         const int64_t* offsets, const uint8_t* hashed, int threads) {
    if (pb != nullptr && (nb < 0 || nb > N)) return -2;
    auto levels = make_levels(n_levels, scales, res, sizes, offsets, hashed);
    const int64_t E = offsets[n_levels];
    switch (n_features) {
        case 1: forward_impl<1>(x, pa, pb, oa, ob, K, N, nb, levels, E, threads); return 0;
        case 2: forward_impl<2>(x, pa, pb, oa, ob, K, N, nb, levels, E, threads); return 0;
        case 4: forward_impl<4>(x, pa, pb, oa, ob, K, N, nb, levels, E, threads); return 0;
        case 8: forward_impl<8>(x, pa, pb, oa, ob, K, N, nb, levels, E, threads); return 0;
        default: return -1;
    }
}

// Table gradients of priorlib_hg_forward2: ga (K, E·F) from go_a, gb from go_b (when gb).
int priorlib_hg_backward2(const float* x, const float* go_a, const float* go_b, float* ga,
                          float* gb, int64_t K, int64_t N, int64_t nb, int n_levels,
                          int n_features, const float* scales, const int64_t* res,
                          const int64_t* sizes, const int64_t* offsets, const uint8_t* hashed,
                          int threads) {
    if (gb != nullptr && (nb < 0 || nb > N)) return -2;
    auto levels = make_levels(n_levels, scales, res, sizes, offsets, hashed);
    const int64_t E = offsets[n_levels];
    switch (n_features) {
        case 1: backward_impl<1>(x, go_a, go_b, ga, gb, K, N, nb, levels, E, threads); return 0;
        case 2: backward_impl<2>(x, go_a, go_b, ga, gb, K, N, nb, levels, E, threads); return 0;
        case 4: backward_impl<4>(x, go_a, go_b, ga, gb, K, N, nb, levels, E, threads); return 0;
        case 8: backward_impl<8>(x, go_a, go_b, ga, gb, K, N, nb, levels, E, threads); return 0;
        default: return -1;
    }
}

}  // extern "C"

namespace {

// ---------------------------------------------------------------------------------------------
// Volume rendering and per-ray losses, eqs. (1)-(6) of the paper (reference: render.py and
// losses.py), fused per ray. occ, t (R, S) with samples sorted along each ray; col (R, S, 3) or
// null (then Ĉ = 0); targets C (R, 3), D (R), M (R). Per-ray outputs: l_col = M·Σ|C − Ĉ|,
// l_depth = M·|D − D̂| / (sqrt(V̂) + eps), l_mask = |M − M̂|. The backward takes the gradients of
// the three per-ray losses and returns those of occ and col (V̂ is detached, as the reference).

inline float sgn(float v) { return v > 0.f ? 1.f : (v < 0.f ? -1.f : 0.f); }

struct RayOut {
    float rgb[3], depth, mask, var;
};

inline RayOut composite_ray(const float* o, const float* t, const float* c, int S) {
    RayOut r{{0.f, 0.f, 0.f}, 0.f, 0.f, 0.f};
    float T = 1.f;
    float w[256];
    for (int i = 0; i < S; ++i) {
        w[i] = o[i] * T;
        T = T * (1.f - o[i]);
        r.depth += w[i] * t[i];
        r.mask += w[i];
        if (c)
            for (int j = 0; j < 3; ++j) r.rgb[j] += w[i] * c[3 * i + j];
    }
    for (int i = 0; i < S; ++i) {
        const float d = t[i] - r.depth;
        r.var += w[i] * (d * d);
    }
    return r;
}

}  // namespace

extern "C" {

// Returns 0, or -1 when S exceeds the kernel's 256 samples per ray.
int priorlib_render_loss_forward(const float* occ, const float* t, const float* col,
                                 const float* C, const float* D, const float* M, int64_t R,
                                 int S, float eps, float* l_col, float* l_depth, float* l_mask,
                                 int threads) {
    if (S > 256) return -1;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t r = 0; r < R; ++r) {
        const RayOut o = composite_ray(occ + r * S, t + r * S, col ? col + r * S * 3 : nullptr, S);
        const float m = M[r];
        float lc = 0.f;
        for (int j = 0; j < 3; ++j) {
            const float d = C[3 * r + j] - o.rgb[j];
            lc += d < 0.f ? -d : d;
        }
        l_col[r] = m * lc;
        const float sd = __builtin_sqrtf(o.var > 0.f ? o.var : 0.f) + eps;
        const float dd = D[r] - o.depth;
        l_depth[r] = m * (dd < 0.f ? -dd : dd) / sd;
        const float dm = m - o.mask;
        l_mask[r] = dm < 0.f ? -dm : dm;
    }
    return 0;
}

int priorlib_render_loss_backward(const float* occ, const float* t, const float* col,
                                  const float* C, const float* D, const float* M, int64_t R,
                                  int S, float eps, const float* g_col, const float* g_depth,
                                  const float* g_mask, float* d_occ, float* d_colors,
                                  int threads) {
    if (S > 256) return -1;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t r = 0; r < R; ++r) {
        const float* o = occ + r * S;
        const float* tr = t + r * S;
        const float* c = col ? col + r * S * 3 : nullptr;
        const RayOut out = composite_ray(o, tr, c, S);
        const float m = M[r];
        float drgb[3];  // dL/dĈ
        for (int j = 0; j < 3; ++j) drgb[j] = -g_col[r] * m * sgn(C[3 * r + j] - out.rgb[j]);
        const float sd = __builtin_sqrtf(out.var > 0.f ? out.var : 0.f) + eps;
        const float ddepth = -g_depth[r] * m * sgn(D[r] - out.depth) / sd;  // dL/dD̂
        const float dmask = -g_mask[r] * sgn(m - out.mask);                 // dL/dM̂
        // dL/dw_i, then dL/do_i = T_i (gw_i − U_i), U_i = Σ_{k>i} gw_k o_k Π_{i<j<k} (1 − o_j)
        float gw[256], T[256];
        float acc = 1.f;
        for (int i = 0; i < S; ++i) {
            T[i] = acc;
            acc = acc * (1.f - o[i]);
            gw[i] = ddepth * tr[i] + dmask;
            if (c) gw[i] += drgb[0] * c[3 * i] + drgb[1] * c[3 * i + 1] + drgb[2] * c[3 * i + 2];
        }
        float U = 0.f;
        for (int i = S - 1; i >= 0; --i) {
            d_occ[r * S + i] = T[i] * (gw[i] - U);
            U = gw[i] * o[i] + (1.f - o[i]) * U;
        }
        if (c && d_colors) {
            float* dc = d_colors + r * S * 3;
            for (int i = 0; i < S; ++i) {
                const float w = o[i] * T[i];
                for (int j = 0; j < 3; ++j) dc[3 * i + j] = drgb[j] * w;
            }
        }
    }
    return 0;
}

}  // extern "C"
