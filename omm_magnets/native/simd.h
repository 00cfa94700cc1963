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

namespace MagnetPlugin {

/** The 8-double lanes: AVX-512's zmm registers where native. `V` the vector, `W` its width. */
struct Lanes8 {
    using V = simde__m512d;
    static constexpr int W = 8;
    static V load(const double* p) { return simde_mm512_loadu_pd(p); }
    static void store(double* p, V v) { simde_mm512_storeu_pd(p, v); }
    static V set1(double x) { return simde_mm512_set1_pd(x); }
    static V zero() { return simde_mm512_setzero_pd(); }
    static V add(V a, V b) { return simde_mm512_add_pd(a, b); }
    static V sub(V a, V b) { return simde_mm512_sub_pd(a, b); }
    static V mul(V a, V b) { return simde_mm512_mul_pd(a, b); }
    static V div(V a, V b) { return simde_mm512_div_pd(a, b); }
    static V sqrt(V a) { return simde_mm512_sqrt_pd(a); }
    static V fmadd(V a, V b, V c) { return simde_mm512_fmadd_pd(a, b, c); }     // a b + c, one rounding
    static V fnmadd(V a, V b, V c) { return simde_mm512_fnmadd_pd(a, b, c); }   // c - a b
    static V fmsub(V a, V b, V c) { return simde_mm512_fmsub_pd(a, b, c); }     // a b - c
    /** a with the lanes l >= `lanes` set to +0. */
    static V prefix(V a, int lanes) {
        return simde_mm512_maskz_mov_pd((simde__mmask8) ((1u << lanes) - 1u), a);
    }
    /** lane l <- lane l + 1 (mod 8). */
    static V rotate(V v) {
#if defined(SIMDE_X86_AVX512F_NATIVE)
        return _mm512_castsi512_pd(_mm512_alignr_epi64(_mm512_castpd_si512(v), _mm512_castpd_si512(v), 1));
#else
        return simde_mm512_permutexvar_pd(simde_mm512_set_epi64(0, 7, 6, 5, 4, 3, 2, 1), v);
#endif
    }
    /** 1/sqrt(r2), relative error ~1e-16: AVX-512's 14-bit estimate and two Newton steps where native (the exact
     *  sqrt and division were ~3/4 of a pair's time there); the exact quotient elsewhere. */
    static V invSqrt(V r2) {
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
    /** Sum of the lanes in a fixed order: the two halves added, then as Lanes4::sum. */
    static double sum(V v);
    /** The half block: 4 doubles held twice, [a b c d a b c d]. */
    static V loadHalf(const double* p) { return simde_mm512_broadcast_f64x4(simde_mm256_loadu_pd(p)); }
    /** p[q] += lane q + lane q + 4, q = 0..3 (the two copies of half-block sphere q). */
    static void addHalf(double* p, V v) {
        const simde__m256d folded = simde_mm256_add_pd(simde_mm512_castpd512_pd256(v), simde_mm512_extractf64x4_pd(v, 1));
        simde_mm256_storeu_pd(p, simde_mm256_add_pd(simde_mm256_loadu_pd(p), folded));
    }
    /** Bit l set where a[l] < b[l] (ordered), for l < 8. */
    static unsigned lessMask(V a, V b) { return simde_mm512_cmp_pd_mask(a, b, SIMDE_CMP_LT_OQ); }
};

/** The 4-double lanes: AVX2's ymm registers where native (two NEON registers on aarch64). */
struct Lanes4 {
    using V = simde__m256d;
    static constexpr int W = 4;
    static V load(const double* p) { return simde_mm256_loadu_pd(p); }
    static void store(double* p, V v) { simde_mm256_storeu_pd(p, v); }
    static V set1(double x) { return simde_mm256_set1_pd(x); }
    static V zero() { return simde_mm256_setzero_pd(); }
    static V add(V a, V b) { return simde_mm256_add_pd(a, b); }
    static V sub(V a, V b) { return simde_mm256_sub_pd(a, b); }
    static V mul(V a, V b) { return simde_mm256_mul_pd(a, b); }
    static V div(V a, V b) { return simde_mm256_div_pd(a, b); }
    static V sqrt(V a) { return simde_mm256_sqrt_pd(a); }
    static V fmadd(V a, V b, V c) { return simde_mm256_fmadd_pd(a, b, c); }
    static V fnmadd(V a, V b, V c) { return simde_mm256_fnmadd_pd(a, b, c); }
    static V fmsub(V a, V b, V c) { return simde_mm256_fmsub_pd(a, b, c); }
    static V prefix(V a, int lanes) {
        const simde__m256i lane = simde_mm256_set_epi64x(3, 2, 1, 0);
        return simde_mm256_and_pd(a, simde_mm256_castsi256_pd(simde_mm256_cmpgt_epi64(simde_mm256_set1_epi64x(lanes), lane)));
    }
    static V rotate(V v) { return simde_mm256_permute4x64_pd(v, 0x39); }     // lanes (1, 2, 3, 0)
    static V invSqrt(V r2) { return div(set1(1.0), sqrt(r2)); }
    /** ((0 + 2) + (1 + 3)). */
    static double sum(V v) {
        const simde__m128d pair = simde_mm_add_pd(simde_mm256_castpd256_pd128(v), simde_mm256_extractf128_pd(v, 1));
        return simde_mm_cvtsd_f64(simde_mm_add_sd(pair, simde_mm_unpackhi_pd(pair, pair)));
    }
    static V loadHalf(const double* p) { return simde_mm256_broadcast_pd(reinterpret_cast<const simde__m128d*>(p)); }
    static void addHalf(double* p, V v) {
        const simde__m128d folded = simde_mm_add_pd(simde_mm256_castpd256_pd128(v), simde_mm256_extractf128_pd(v, 1));
        simde_mm_storeu_pd(p, simde_mm_add_pd(simde_mm_loadu_pd(p), folded));
    }
    static unsigned lessMask(V a, V b) {
        return (unsigned) simde_mm256_movemask_pd(simde_mm256_cmp_pd(a, b, SIMDE_CMP_LT_OQ));
    }
};

inline double Lanes8::sum(V v) {
    return Lanes4::sum(simde_mm256_add_pd(simde_mm512_castpd512_pd256(v), simde_mm512_extractf64x4_pd(v, 1)));
}

}  // namespace MagnetPlugin

#endif  // MAGNET_SIMD_H_
