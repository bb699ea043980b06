// Fused multiresolution hash encoding, forward and backward, for K stacked grids on the CPU.
// Layout and formulas: online/model/hashgrid.py (tiny-cuda-nn's). Plain C ABI (called with
// ctypes), OpenMP threads. Built with -ffp-contract=off so that pos = x * scale + 0.5 rounds
// like the torch reference (two roundings, no FMA), which keeps floor() identical.
#include <cstdint>
#include <cstring>
#include <vector>
#include <omp.h>

namespace {

struct Level {
    float scale;
    uint32_t res;
    uint32_t size;
    int64_t offset;  // in entries
    int hashed;
};

inline uint32_t corner_index(const Level& L, uint32_t cx, uint32_t cy, uint32_t cz) {
    uint32_t h;
    if (L.hashed) {
        h = (cx * 1u) ^ (cy * 2654435761u) ^ (cz * 805459861u);
    } else {
        h = cx + cy * L.res + cz * L.res * L.res;
    }
    return h % L.size;
}

inline float clamp01(float v) { return v < 0.f ? 0.f : (v > 1.f ? 1.f : v); }

template <int F>
void forward_impl(const float* x, const float* params, float* out, int64_t K, int64_t N,
                  const std::vector<Level>& levels, int64_t n_entries, int threads) {
    const int nl = (int)levels.size();
    const int64_t total = K * N;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < total; ++i) {
        const int64_t k = i / N;
        const float* table = params + k * n_entries * F;
        const float px = clamp01(x[3 * i]), py = clamp01(x[3 * i + 1]), pz = clamp01(x[3 * i + 2]);
        float* o = out + i * (int64_t)nl * F;
        for (int l = 0; l < nl; ++l) {
            const Level& L = levels[l];
            float p[3] = {px * L.scale, py * L.scale, pz * L.scale};
            uint32_t g[3];
            float f[3];
            for (int d = 0; d < 3; ++d) {
                p[d] = p[d] + 0.5f;
                float fl = __builtin_floorf(p[d]);
                g[d] = (uint32_t)(int)fl;
                f[d] = p[d] - fl;
            }
            float acc[F];
            for (int j = 0; j < F; ++j) acc[j] = 0.f;
            const float* tl = table + L.offset * F;
            for (int c = 0; c < 8; ++c) {
                const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
                const float wx = bx ? f[0] : 1.f - f[0];
                const float wy = by ? f[1] : 1.f - f[1];
                const float wz = bz ? f[2] : 1.f - f[2];
                const float w = wx * wy * wz;
                const uint32_t e = corner_index(L, g[0] + bx, g[1] + by, g[2] + bz);
                const float* t = tl + (int64_t)e * F;
                for (int j = 0; j < F; ++j) acc[j] += w * t[j];
            }
            for (int j = 0; j < F; ++j) o[l * F + j] = acc[j];
        }
    }
}

template <int F>
void backward_impl(const float* x, const float* grad_out, float* grad_params, int64_t K,
                   int64_t N, const std::vector<Level>& levels, int64_t n_entries, int threads) {
    const int nl = (int)levels.size();
    const int64_t total = K * N;
    const int64_t P = K * n_entries * F;
    if (threads < 1) threads = 1;
    // One private gradient buffer per thread (tables are small: 65k floats per grid), summed after.
    std::vector<float> bufs((size_t)(threads > 1 ? threads - 1 : 0) * (size_t)P, 0.f);
    std::memset(grad_params, 0, sizeof(float) * (size_t)P);
#pragma omp parallel num_threads(threads)
    {
        const int tid = omp_get_thread_num();
        const int nt = omp_get_num_threads();
        float* gbuf = tid == 0 ? grad_params : bufs.data() + (size_t)(tid - 1) * (size_t)P;
        const int64_t chunk = (total + nt - 1) / nt;
        const int64_t lo = tid * chunk, hi = lo + chunk < total ? lo + chunk : total;
        for (int64_t i = lo; i < hi; ++i) {
            const int64_t k = i / N;
            float* gt = gbuf + k * n_entries * F;
            const float px = clamp01(x[3 * i]), py = clamp01(x[3 * i + 1]),
                        pz = clamp01(x[3 * i + 2]);
            const float* go = grad_out + i * (int64_t)nl * F;
            for (int l = 0; l < nl; ++l) {
                const Level& L = levels[l];
                float p[3] = {px * L.scale, py * L.scale, pz * L.scale};
                uint32_t g[3];
                float f[3];
                for (int d = 0; d < 3; ++d) {
                    p[d] = p[d] + 0.5f;
                    float fl = __builtin_floorf(p[d]);
                    g[d] = (uint32_t)(int)fl;
                    f[d] = p[d] - fl;
                }
                float gl[F];
                for (int j = 0; j < F; ++j) gl[j] = go[l * F + j];
                float* tl = gt + L.offset * F;
                for (int c = 0; c < 8; ++c) {
                    const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
                    const float wx = bx ? f[0] : 1.f - f[0];
                    const float wy = by ? f[1] : 1.f - f[1];
                    const float wz = bz ? f[2] : 1.f - f[2];
                    const float w = wx * wy * wz;
                    const uint32_t e = corner_index(L, g[0] + bx, g[1] + by, g[2] + bz);
                    float* t = tl + (int64_t)e * F;
                    for (int j = 0; j < F; ++j) t[j] += w * gl[j];
                }
            }
        }
    }
    if (threads > 1) {
#pragma omp parallel for schedule(static) num_threads(threads)
        for (int64_t p = 0; p < P; ++p) {
            float s = grad_params[p];
            for (int t = 0; t < threads - 1; ++t) s += bufs[(size_t)t * (size_t)P + p];
            grad_params[p] = s;
        }
    }
}

std::vector<Level> make_levels(int n_levels, const float* scales, const int64_t* res,
                               const int64_t* sizes, const int64_t* offsets,
                               const uint8_t* hashed) {
    std::vector<Level> v((size_t)n_levels);
    for (int l = 0; l < n_levels; ++l) {
        v[l] = Level{scales[l], (uint32_t)res[l], (uint32_t)sizes[l], offsets[l], (int)hashed[l]};
    }
    return v;
}

}  // namespace

extern "C" {

int priorlib_hg_version() { return 1; }

// Returns 0 on success, -1 for an unsupported feature count.
int priorlib_hg_forward(const float* x, const float* params, float* out, int64_t K, int64_t N,
                        int n_levels, int n_features, const float* scales, const int64_t* res,
                        const int64_t* sizes, const int64_t* offsets, const uint8_t* hashed,
                        int threads) {
    auto levels = make_levels(n_levels, scales, res, sizes, offsets, hashed);
    const int64_t E = offsets[n_levels];
    switch (n_features) {
        case 1: forward_impl<1>(x, params, out, K, N, levels, E, threads); return 0;
        case 2: forward_impl<2>(x, params, out, K, N, levels, E, threads); return 0;
        case 4: forward_impl<4>(x, params, out, K, N, levels, E, threads); return 0;
        case 8: forward_impl<8>(x, params, out, K, N, levels, E, threads); return 0;
        default: return -1;
    }
}

int priorlib_hg_backward(const float* x, const float* grad_out, float* grad_params, int64_t K,
                         int64_t N, int n_levels, int n_features, const float* scales,
                         const int64_t* res, const int64_t* sizes, const int64_t* offsets,
                         const uint8_t* hashed, int threads) {
    auto levels = make_levels(n_levels, scales, res, sizes, offsets, hashed);
    const int64_t E = offsets[n_levels];
    switch (n_features) {
        case 1: backward_impl<1>(x, grad_out, grad_params, K, N, levels, E, threads); return 0;
        case 2: backward_impl<2>(x, grad_out, grad_params, K, N, levels, E, threads); return 0;
        case 4: backward_impl<4>(x, grad_out, grad_params, K, N, levels, E, threads); return 0;
        case 8: backward_impl<8>(x, grad_out, grad_params, K, N, levels, E, threads); return 0;
        default: return -1;
    }
}

}  // extern "C"
