/* The vector types the kernels are written in: one source for every target (the path a run takes: simd_path.h).
 *
 * Lanes8 (8 doubles, AVX-512's width) and Lanes4 (4 doubles, AVX2's) are SIMDe types (simde/x86/avx512.h, the
 * portable SIMD library): where the compiler targets the instruction set (the plugin is built for the machine it
 * runs on, -march=native on x86, see build.py) each operation is that one instruction; where it does not, SIMDe
 * emulates it with what the target has (Lanes8 on an AVX2 CPU: two AVX2 registers; either on aarch64: NEON, 2
 * doubles a register), so every path compiles, and runs, everywhere. Nothing here or in the kernels is x86-only:
 * the two native AVX-512 instructions below are behind SIMDe's own test for AVX-512.
 */
#ifndef MAGNET_SIMD_H_
#define MAGNET_SIMD_H_

#include "simd_path.h"

#include <simde/x86/avx512.h>

#include <cstring>
#include <type_traits>

/* Every lane operation inlined: GCC for aarch64 left the split lanes' one-instruction members as calls. */
#define MAGNET_SIMD_INLINE inline __attribute__((always_inline))

namespace MagnetPlugin {

/** The 8-double lanes on SIMDe's 512-bit type: AVX-512's zmm registers where native, two AVX2 registers (with
 *  AVX2's fused multiply-adds) where SIMDe emulates it on an AVX2 CPU. `V` the vector, `W` its width. */
struct Lanes8Wide {
    using V = simde__m512d;
    static constexpr int W = 8;
    static MAGNET_SIMD_INLINE V load(const double* p) { return simde_mm512_loadu_pd(p); }
    /** The lanes p[0..7] built from scalars (not one wide load: see contact_pairs.cpp). */
    static MAGNET_SIMD_INLINE V set(const double* p) { return simde_mm512_set_pd(p[7], p[6], p[5], p[4], p[3], p[2], p[1], p[0]); }
    static MAGNET_SIMD_INLINE void store(double* p, V v) { simde_mm512_storeu_pd(p, v); }
    static MAGNET_SIMD_INLINE V set1(double x) { return simde_mm512_set1_pd(x); }
    static MAGNET_SIMD_INLINE V zero() { return simde_mm512_setzero_pd(); }
    static MAGNET_SIMD_INLINE V add(V a, V b) { return simde_mm512_add_pd(a, b); }
    static MAGNET_SIMD_INLINE V sub(V a, V b) { return simde_mm512_sub_pd(a, b); }
    static MAGNET_SIMD_INLINE V mul(V a, V b) { return simde_mm512_mul_pd(a, b); }
    static MAGNET_SIMD_INLINE V div(V a, V b) { return simde_mm512_div_pd(a, b); }
    static MAGNET_SIMD_INLINE V sqrt(V a) { return simde_mm512_sqrt_pd(a); }
    static MAGNET_SIMD_INLINE V fmadd(V a, V b, V c) { return simde_mm512_fmadd_pd(a, b, c); }     // a b + c, one rounding
    static MAGNET_SIMD_INLINE V fnmadd(V a, V b, V c) { return simde_mm512_fnmadd_pd(a, b, c); }   // c - a b
    static MAGNET_SIMD_INLINE V fmsub(V a, V b, V c) { return simde_mm512_fmsub_pd(a, b, c); }     // a b - c
    /** a with the lanes l >= `lanes` set to +0. */
    static MAGNET_SIMD_INLINE V prefix(V a, int lanes) {
        return simde_mm512_maskz_mov_pd((simde__mmask8) ((1u << lanes) - 1u), a);
    }
    /** lane l <- lane l + 1 (mod 8). */
    static MAGNET_SIMD_INLINE V rotate(V v) {
#if defined(SIMDE_X86_AVX512F_NATIVE)
        return _mm512_castsi512_pd(_mm512_alignr_epi64(_mm512_castpd_si512(v), _mm512_castpd_si512(v), 1));
#else
        return simde_mm512_permutexvar_pd(simde_mm512_set_epi64(0, 7, 6, 5, 4, 3, 2, 1), v);
#endif
    }
    /** lane l <- lane l ^ K (K = 1, 2, 4): within 128-bit pairs, within 256-bit halves, the two halves. */
    template <int K>
    static MAGNET_SIMD_INLINE V exchange(V v) {
        if constexpr (K == 1)
            return simde_mm512_shuffle_pd(v, v, 0x55);
        else if constexpr (K == 2)
            return simde_mm512_castsi512_pd(simde_mm512_permutex_epi64(simde_mm512_castpd_si512(v), 0x4E));
        else
            return simde_mm512_shuffle_f64x2(v, v, 0x4E);
    }
    /** 1/sqrt(r2), relative error ~1e-16: AVX-512's 14-bit estimate and two Newton steps where native (the exact
     *  sqrt and division were ~3/4 of a pair's time there); the exact quotient elsewhere. */
    static MAGNET_SIMD_INLINE V invSqrt(V r2) {
#if defined(SIMDE_X86_AVX512F_NATIVE)
        const V half = set1(0.5), onehalf = set1(1.5);
        V y = _mm512_rsqrt14_pd(r2);
        const V hr2 = mul(half, r2);
        y = mul(y, fnmadd(hr2, mul(y, y), onehalf));
        return mul(y, fnmadd(hr2, mul(y, y), onehalf));
#else
        return div(set1(1.0), sqrt(r2));
#endif
    }
    /** Sum of the lanes in a fixed order: the two halves added, then as Lanes4Wide::sum. */
    static double sum(V v);
    /** The half block: 4 doubles held twice, [a b c d a b c d]. */
    static MAGNET_SIMD_INLINE V loadHalf(const double* p) { return simde_mm512_broadcast_f64x4(simde_mm256_loadu_pd(p)); }
    /** p[q] += lane q + lane q + 4, q = 0..3 (the two copies of half-block sphere q). */
    static MAGNET_SIMD_INLINE void addHalf(double* p, V v) {
        const simde__m256d folded = simde_mm256_add_pd(simde_mm512_castpd512_pd256(v), simde_mm512_extractf64x4_pd(v, 1));
        simde_mm256_storeu_pd(p, simde_mm256_add_pd(simde_mm256_loadu_pd(p), folded));
    }
    /** Bit l set where a[l] < b[l] (ordered), for l < 8. */
    static MAGNET_SIMD_INLINE unsigned lessMask(V a, V b) { return simde_mm512_cmp_pd_mask(a, b, SIMDE_CMP_LT_OQ); }
};

/** The 4-double lanes on SIMDe's 256-bit type: AVX2's ymm registers (used where AVX2 + FMA are native). */
struct Lanes4Wide {
    using V = simde__m256d;
    static constexpr int W = 4;
    static MAGNET_SIMD_INLINE V load(const double* p) { return simde_mm256_loadu_pd(p); }
    static MAGNET_SIMD_INLINE V set(const double* p) { return simde_mm256_set_pd(p[3], p[2], p[1], p[0]); }
    static MAGNET_SIMD_INLINE void store(double* p, V v) { simde_mm256_storeu_pd(p, v); }
    static MAGNET_SIMD_INLINE V set1(double x) { return simde_mm256_set1_pd(x); }
    static MAGNET_SIMD_INLINE V zero() { return simde_mm256_setzero_pd(); }
    static MAGNET_SIMD_INLINE V add(V a, V b) { return simde_mm256_add_pd(a, b); }
    static MAGNET_SIMD_INLINE V sub(V a, V b) { return simde_mm256_sub_pd(a, b); }
    static MAGNET_SIMD_INLINE V mul(V a, V b) { return simde_mm256_mul_pd(a, b); }
    static MAGNET_SIMD_INLINE V div(V a, V b) { return simde_mm256_div_pd(a, b); }
    static MAGNET_SIMD_INLINE V sqrt(V a) { return simde_mm256_sqrt_pd(a); }
    static MAGNET_SIMD_INLINE V fmadd(V a, V b, V c) { return simde_mm256_fmadd_pd(a, b, c); }
    static MAGNET_SIMD_INLINE V fnmadd(V a, V b, V c) { return simde_mm256_fnmadd_pd(a, b, c); }
    static MAGNET_SIMD_INLINE V fmsub(V a, V b, V c) { return simde_mm256_fmsub_pd(a, b, c); }
    static MAGNET_SIMD_INLINE V prefix(V a, int lanes) {
        const simde__m256i lane = simde_mm256_set_epi64x(3, 2, 1, 0);
        return simde_mm256_and_pd(a, simde_mm256_castsi256_pd(simde_mm256_cmpgt_epi64(simde_mm256_set1_epi64x(lanes), lane)));
    }
    static MAGNET_SIMD_INLINE V rotate(V v) { return simde_mm256_permute4x64_pd(v, 0x39); }     // lanes (1, 2, 3, 0)
    /** lane l <- lane l ^ K (K = 1, 2): within 128-bit pairs (one in-lane shuffle), the two halves. */
    template <int K>
    static MAGNET_SIMD_INLINE V exchange(V v) {
        static_assert(K == 1 || K == 2, "4 lanes");
        if constexpr (K == 1)
            return simde_mm256_permute_pd(v, 0x5);
        else
            return simde_mm256_permute2f128_pd(v, v, 0x01);
    }
    static MAGNET_SIMD_INLINE V invSqrt(V r2) { return div(set1(1.0), sqrt(r2)); }
    /** ((0 + 2) + (1 + 3)). */
    static MAGNET_SIMD_INLINE double sum(V v) {
        const simde__m128d pair = simde_mm_add_pd(simde_mm256_castpd256_pd128(v), simde_mm256_extractf128_pd(v, 1));
        return simde_mm_cvtsd_f64(simde_mm_add_sd(pair, simde_mm_unpackhi_pd(pair, pair)));
    }
    static MAGNET_SIMD_INLINE V loadHalf(const double* p) { return simde_mm256_broadcast_pd(reinterpret_cast<const simde__m128d*>(p)); }
    static MAGNET_SIMD_INLINE void addHalf(double* p, V v) {
        const simde__m128d folded = simde_mm_add_pd(simde_mm256_castpd256_pd128(v), simde_mm256_extractf128_pd(v, 1));
        simde_mm_storeu_pd(p, simde_mm_add_pd(simde_mm_loadu_pd(p), folded));
    }
    static MAGNET_SIMD_INLINE unsigned lessMask(V a, V b) {
        return (unsigned) simde_mm256_movemask_pd(simde_mm256_cmp_pd(a, b, SIMDE_CMP_LT_OQ));
    }
};

MAGNET_SIMD_INLINE double Lanes8Wide::sum(V v) {
    return Lanes4Wide::sum(simde_mm256_add_pd(simde_mm512_castpd512_pd256(v), simde_mm512_extractf64x4_pd(v, 1)));
}

/** W = 2 P lanes as P registers of 2 doubles (SIMDe's 128-bit type): NEON's q registers on aarch64, SSE2's xmm
 *  on an x86 CPU without AVX2. SIMDe's wider types would emulate their fused multiply-adds as a multiply and an
 *  add there (two roundings: not the native builds' numbers, and no NEON fmla); its 128-bit fmadd is vfmaq_f64 on
 *  NEON. The same interface, lane order and summation order as the wide types. */
template <int P>
struct SplitLanes {
    struct V {
        simde__m128d p[P];
    };
    static constexpr int W = 2 * P;
    template <class F>
    static MAGNET_SIMD_INLINE V each(F f) {
        V r;
        for (int k = 0; k < P; k++)
            r.p[k] = f(k);
        return r;
    }
    static MAGNET_SIMD_INLINE V load(const double* x) { return each([&](int k) { return simde_mm_loadu_pd(x + 2 * k); }); }
    static MAGNET_SIMD_INLINE V set(const double* x) { return each([&](int k) { return simde_mm_set_pd(x[2 * k + 1], x[2 * k]); }); }
    static MAGNET_SIMD_INLINE void store(double* x, V v) {
        for (int k = 0; k < P; k++)
            simde_mm_storeu_pd(x + 2 * k, v.p[k]);
    }
    static MAGNET_SIMD_INLINE V set1(double x) { return each([&](int) { return simde_mm_set1_pd(x); }); }
    static MAGNET_SIMD_INLINE V zero() { return each([&](int) { return simde_mm_setzero_pd(); }); }
    static MAGNET_SIMD_INLINE V add(V a, V b) { return each([&](int k) { return simde_mm_add_pd(a.p[k], b.p[k]); }); }
    static MAGNET_SIMD_INLINE V sub(V a, V b) { return each([&](int k) { return simde_mm_sub_pd(a.p[k], b.p[k]); }); }
    static MAGNET_SIMD_INLINE V mul(V a, V b) { return each([&](int k) { return simde_mm_mul_pd(a.p[k], b.p[k]); }); }
    static MAGNET_SIMD_INLINE V div(V a, V b) { return each([&](int k) { return simde_mm_div_pd(a.p[k], b.p[k]); }); }
    static MAGNET_SIMD_INLINE V sqrt(V a) { return each([&](int k) { return simde_mm_sqrt_pd(a.p[k]); }); }
    static MAGNET_SIMD_INLINE V fmadd(V a, V b, V c) { return each([&](int k) { return simde_mm_fmadd_pd(a.p[k], b.p[k], c.p[k]); }); }
    static MAGNET_SIMD_INLINE V fnmadd(V a, V b, V c) { return each([&](int k) { return simde_mm_fnmadd_pd(a.p[k], b.p[k], c.p[k]); }); }
    /** a b - c as a b + (-c): one rounding (the negation is exact). */
    static MAGNET_SIMD_INLINE V fmsub(V a, V b, V c) {
        const simde__m128d sign = simde_mm_set1_pd(-0.0);
        return each([&](int k) { return simde_mm_fmadd_pd(a.p[k], b.p[k], simde_mm_xor_pd(c.p[k], sign)); });
    }
    static MAGNET_SIMD_INLINE V prefix(V a, int lanes) {
        return each([&](int k) {
            const simde__m128i keep = simde_mm_set_epi64x(2 * k + 1 < lanes ? -1 : 0, 2 * k < lanes ? -1 : 0);
            return simde_mm_and_pd(a.p[k], simde_mm_castsi128_pd(keep));
        });
    }
    /** lane l <- lane l + 1 (mod W): register k takes (its lane 1, lane 0 of register k + 1). */
    static MAGNET_SIMD_INLINE V rotate(V v) { return each([&](int k) { return simde_mm_shuffle_pd(v.p[k], v.p[(k + 1) % P], 1); }); }
    /** lane l <- lane l ^ K: K = 1 swaps each register's two lanes, K = 2, 4 swap whole registers (no instruction). */
    template <int K>
    static MAGNET_SIMD_INLINE V exchange(V v) {
        if constexpr (K == 1)
            return each([&](int k) { return simde_mm_shuffle_pd(v.p[k], v.p[k], 1); });
        else
            return each([&](int k) { return v.p[k ^ (K / 2)]; });
    }
    static MAGNET_SIMD_INLINE V invSqrt(V r2) { return div(set1(1.0), sqrt(r2)); }
    /** The wide types' order: halves added (P = 4), then ((0 + 2) + (1 + 3)). */
    static MAGNET_SIMD_INLINE double sum(V v) {
        simde__m128d pair = P == 4 ? simde_mm_add_pd(simde_mm_add_pd(v.p[0], v.p[2]), simde_mm_add_pd(v.p[1], v.p[3]))
                                   : simde_mm_add_pd(v.p[0], v.p[P - 1]);
        return simde_mm_cvtsd_f64(simde_mm_add_sd(pair, simde_mm_unpackhi_pd(pair, pair)));
    }
    static MAGNET_SIMD_INLINE V loadHalf(const double* x) { return each([&](int k) { return simde_mm_loadu_pd(x + 2 * (k % (P / 2))); }); }
    static MAGNET_SIMD_INLINE void addHalf(double* x, V v) {
        for (int k = 0; k < P / 2; k++)
            simde_mm_storeu_pd(x + 2 * k, simde_mm_add_pd(simde_mm_loadu_pd(x + 2 * k),
                                                          simde_mm_add_pd(v.p[k], v.p[k + P / 2])));
    }
    static MAGNET_SIMD_INLINE unsigned lessMask(V a, V b) {
        unsigned bits = 0;
        for (int k = 0; k < P; k++)
            bits |= (unsigned) simde_mm_movemask_pd(simde_mm_cmplt_pd(a.p[k], b.p[k])) << (2 * k);
        return bits;
    }
};

/** W lanes as a GCC/Clang vector extension (vector_size): the compiler lowers each operation to the target's own
 *  registers (SSE/AVX on x86) with no intrinsic at all. The lane loops (sqrt, fma) are element-wise and
 *  vectorise (-fno-math-errno: build.py). The 4-lane tiles in it ran at 0.88x the native AVX2 ones on an AVX2-only
 *  EPYC (N = 100); the 8 lanes, wider than AVX2's registers, far slower. */
typedef double DoubleVector8 __attribute__((vector_size(64)));
typedef double DoubleVector4 __attribute__((vector_size(32)));
typedef long long MaskVector8 __attribute__((vector_size(64)));
typedef long long MaskVector4 __attribute__((vector_size(32)));

template <int Width>
struct VectorLanes {
    // (GCC ignores vector_size on a typedef that depends on a template parameter: hence the named types above)
    using V = std::conditional_t<Width == 8, DoubleVector8, DoubleVector4>;
    using M = std::conditional_t<Width == 8, MaskVector8, MaskVector4>;
    static constexpr int W = Width;
    static MAGNET_SIMD_INLINE V load(const double* p) {
        V v;
        std::memcpy(&v, p, sizeof v);
        return v;
    }
    static MAGNET_SIMD_INLINE void store(double* p, V v) { std::memcpy(p, &v, sizeof v); }
    static MAGNET_SIMD_INLINE V set(const double* p) {
        V v;
        for (int l = 0; l < W; l++)
            v[l] = p[l];
        return v;
    }
    static MAGNET_SIMD_INLINE V set1(double x) { return V{} + x; }
    static MAGNET_SIMD_INLINE V zero() { return V{}; }
    static MAGNET_SIMD_INLINE V add(V a, V b) { return a + b; }
    static MAGNET_SIMD_INLINE V sub(V a, V b) { return a - b; }
    static MAGNET_SIMD_INLINE V mul(V a, V b) { return a * b; }
    static MAGNET_SIMD_INLINE V div(V a, V b) { return a / b; }
    static MAGNET_SIMD_INLINE V sqrt(V a) {
        V r;
        for (int l = 0; l < W; l++)
            r[l] = __builtin_sqrt(a[l]);
        return r;
    }
    static MAGNET_SIMD_INLINE V fmadd(V a, V b, V c) {
        V r;
        for (int l = 0; l < W; l++)
            r[l] = __builtin_fma(a[l], b[l], c[l]);
        return r;
    }
    static MAGNET_SIMD_INLINE V fnmadd(V a, V b, V c) { return fmadd(-a, b, c); }    // negation is exact
    static MAGNET_SIMD_INLINE V fmsub(V a, V b, V c) { return fmadd(a, b, -c); }
    static MAGNET_SIMD_INLINE V prefix(V a, int lanes) {
        M keep;
        for (int l = 0; l < W; l++)
            keep[l] = l < lanes ? -1 : 0;
        return (V) ((M) a & keep);
    }
    static MAGNET_SIMD_INLINE V rotate(V v) {
#if defined(__clang__) || __GNUC__ >= 12
        if constexpr (W == 8)
            return __builtin_shufflevector(v, v, 1, 2, 3, 4, 5, 6, 7, 0);
        else
            return __builtin_shufflevector(v, v, 1, 2, 3, 0);
#else
        if constexpr (W == 8)
            return __builtin_shuffle(v, M{1, 2, 3, 4, 5, 6, 7, 0});
        else
            return __builtin_shuffle(v, M{1, 2, 3, 0});
#endif
    }
    /** lane l <- lane l ^ K (K < W). */
    template <int K>
    static MAGNET_SIMD_INLINE V exchange(V v) {
#if defined(__clang__) || __GNUC__ >= 12
        if constexpr (W == 8)
            return __builtin_shufflevector(v, v, 0 ^ K, 1 ^ K, 2 ^ K, 3 ^ K, 4 ^ K, 5 ^ K, 6 ^ K, 7 ^ K);
        else
            return __builtin_shufflevector(v, v, 0 ^ K, 1 ^ K, 2 ^ K, 3 ^ K);
#else
        if constexpr (W == 8)
            return __builtin_shuffle(v, M{0 ^ K, 1 ^ K, 2 ^ K, 3 ^ K, 4 ^ K, 5 ^ K, 6 ^ K, 7 ^ K});
        else
            return __builtin_shuffle(v, M{0 ^ K, 1 ^ K, 2 ^ K, 3 ^ K});
#endif
    }
    static MAGNET_SIMD_INLINE V invSqrt(V r2) { return div(set1(1.0), sqrt(r2)); }
    /** The wide types' order: halves added (W = 8), then ((0 + 2) + (1 + 3)). */
    static MAGNET_SIMD_INLINE double sum(V v) {
        if constexpr (W == 8)
            return ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]));
        else
            return (v[0] + v[2]) + (v[1] + v[3]);
    }
    static MAGNET_SIMD_INLINE V loadHalf(const double* p) {
        V v;
        std::memcpy(&v, p, sizeof v / 2);
        std::memcpy(reinterpret_cast<double*>(&v) + W / 2, p, sizeof v / 2);
        return v;
    }
    static MAGNET_SIMD_INLINE void addHalf(double* p, V v) {
        for (int q = 0; q < W / 2; q++)
            p[q] += v[q] + v[q + W / 2];
    }
    static MAGNET_SIMD_INLINE unsigned lessMask(V a, V b) {
        unsigned bits = 0;
        for (int l = 0; l < W; l++)
            bits |= (unsigned) (a[l] < b[l]) << l;
        return bits;
    }
};

/** The lanes the kernels use on this target, chosen by measurement (docs/native_integrator.md, issue 28):
 *  - x86 with AVX2 + FMA (AVX-512 or not): SIMDe's wide types, native instructions (14 % faster than the vector
 *    extensions' code for the 4-lane tiles on an AVX2-only EPYC; the 8-lane tiles on an AVX2-only CPU are the
 *    emulated AVX-512 ones: slow, tested, not the default there);
 *  - aarch64: the split 128-bit lanes, SIMDe's NEON intrinsics (every pair term a NEON fmla; the vector
 *    extensions left half the fused multiply-adds scalar there);
 *  - anything else, and the timing build without native intrinsics ($OMM_MAGNETS_SIMDE_PORTABLE: SIMDe's
 *    SIMDE_NO_NATIVE): the compiler's vector extensions (VectorLanes). */
#if defined(SIMDE_X86_AVX2_NATIVE) && defined(SIMDE_X86_FMA_NATIVE) && !defined(MAGNET_SPLIT_LANES)
using Lanes8 = Lanes8Wide;
using Lanes4 = Lanes4Wide;
#elif defined(SIMDE_ARM_NEON_A64V8_NATIVE) || defined(MAGNET_SPLIT_LANES)
using Lanes8 = SplitLanes<4>;
using Lanes4 = SplitLanes<2>;
#else
using Lanes8 = VectorLanes<8>;
using Lanes4 = VectorLanes<4>;
#endif

}  // namespace MagnetPlugin

#endif  // MAGNET_SIMD_H_
