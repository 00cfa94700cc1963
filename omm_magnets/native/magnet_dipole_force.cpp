/* MagnetDipoleForce: an OpenMM plugin Force for the all-pairs point-dipole interaction of omm-magnets.
 *
 * Particle layout (omm_magnets.forces): centres are particles 0..n-1, orientation particles n..2n-1, whose
 * position is the dipole direction m_i. With r = x_j - x_i, a = m_i.m_j, b = m_i.r, c = m_j.r:
 *
 *     U = k sum_{i<j} [ a / r^3 - 3 b c / r^5 ]
 *
 *     dU/dr   = k [ -3 a r / r^5 - 3 (c m_i + b m_j) / r^5 + 15 b c r / r^7 ]   (force on j is -dU/dr, on i +dU/dr)
 *     dU/dm_i = k [ m_j / r^3 - 3 c r / r^5 ],   dU/dm_j = k [ m_i / r^3 - 3 b r / r^5 ]
 *
 * exactly the energy and forces of forces.dipole_force (a CustomCompoundBondForce), in double precision, with no
 * cutoff and no periodic images. The prefactor k is a context global parameter (default name "k_dip"), so
 * Context.setParameter changes it. The kernel is registered for the CPU and Reference platforms; it reads the
 * positions and accumulates into the forces of the ReferencePlatform::PlatformData that both platforms share. It
 * computes the pairs in 8 x 8 tiles with AVX-512 (see dipoleTileRow) or in rows i (AVX2, portable C++), and
 * splits the rows (tile rows) of the pair triangle over its own threads (the Force's `threads`, 0 = every core; see
 * KernelThreads in magnet_plugin.h), each with its own force buffers summed in a fixed order: a run is
 * bit-identical for a given thread count, and equal to the one-thread sums to round-off.
 *
 * There is no SWIG wrapper: Python creates the Force by deserialising its XML (a SerializationProxy registered
 * when the library is loaded) after openmm.Platform.loadPluginLibrary has run registerKernelFactories().
 */
#include "magnet_plugin.h"

#include "openmm/Vec3.h"
#include "openmm/reference/ReferencePlatform.h"
#include "openmm/serialization/SerializationProxy.h"

#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

using OpenMM::ContextImpl;
using OpenMM::Vec3;

/** The Force: n spheres, the prefactor k (mJ mm^3 in omm-magnets units), the name of its global parameter and the
 *  threads of its kernel (0 = every core this process may use). */
class MagnetDipoleForce : public OpenMM::Force {
public:
    MagnetDipoleForce(int numSpheres, double prefactor, const std::string& parameterName = "k_dip")
        : numSpheres(numSpheres), prefactor(prefactor), parameterName(parameterName) {
        if (numSpheres < 0)
            throw OpenMM::OpenMMException("MagnetDipoleForce: numSpheres must be >= 0");
        setName("MagnetDipoleForce");
    }
    static std::string kernelName() { return "CalcMagnetDipoleForce"; }
    int getNumSpheres() const { return numSpheres; }
    double getPrefactor() const { return prefactor; }
    void setPrefactor(double value) { prefactor = value; }
    const std::string& getParameterName() const { return parameterName; }
    int getThreads() const { return threads; }
    void setThreads(int value) {
        if (value < 0)
            throw OpenMM::OpenMMException("MagnetDipoleForce: threads must be >= 0 (0 = every core)");
        threads = value;
    }
    std::map<std::string, double> defaultParameters() const { return {{parameterName, prefactor}}; }
    bool usesPeriodicBoundaryConditions() const override { return false; }
protected:
    OpenMM::ForceImpl* createImpl() const override {
        return new PluginForceImpl<MagnetDipoleForce>(*this, 2 * numSpheres,
                                                      "2 n particles (centres 0..n-1, orientation particles n..2n-1)");
    }
private:
    int numSpheres;
    double prefactor;
    std::string parameterName;
    int threads = 0;
};

/** Structure-of-arrays copy of the centres and dipoles (filled once per evaluation) and one thread's force sums:
 *  six columns of n doubles in one block, so clearing them is one fill (six were 4 % of a 20-sphere step). */
struct DipoleArrays {
    std::vector<double> columns;
    int stride = 0;
    void reset(int length) {   // 6 columns of `length` zeros (no allocation once the capacity is there)
        stride = length;
        columns.assign(6 * (size_t) length, 0.0);
    }
    double* column(int c) { return columns.data() + c * (size_t) stride; }
    const double* column(int c) const { return columns.data() + c * (size_t) stride; }
    double* x() { return column(0); }
    double* y() { return column(1); }
    double* z() { return column(2); }
    double* mx() { return column(3); }
    double* my() { return column(4); }
    double* mz() { return column(5); }
    const double* x() const { return column(0); }
    const double* y() const { return column(1); }
    const double* z() const { return column(2); }
    const double* mx() const { return column(3); }
    const double* my() const { return column(4); }
    const double* mz() const { return column(5); }
};

/** Energy of the pairs (i, j) for j = i+1 .. n-1, forces (without k) added into f: one row of the triangle.
 *  The portable path (plain C++), used where neither AVX-512 nor AVX2+FMA is present or $OMM_MAGNETS_SIMD is
 *  portable (simdCeiling in magnet_plugin.h). (GCC leaves this loop scalar even under "omp simd": it was 22 ns per
 *  pair on an AVX2 machine, where the intrinsics row below takes a fraction of that.) */
static double dipoleRowGeneric(int i, int n, const double* __restrict x, const double* __restrict y,
                        const double* __restrict z, const double* __restrict mx, const double* __restrict my,
                        const double* __restrict mz, double* __restrict fx, double* __restrict fy,
                        double* __restrict fz, double* __restrict gx, double* __restrict gy, double* __restrict gz) {
    const double xi = x[i], yi = y[i], zi = z[i], mxi = mx[i], myi = my[i], mzi = mz[i];
    double energy = 0.0, fxi = 0.0, fyi = 0.0, fzi = 0.0, gxi = 0.0, gyi = 0.0, gzi = 0.0;
    for (int j = i + 1; j < n; j++) {
        const double rx = x[j] - xi, ry = y[j] - yi, rz = z[j] - zi;
        const double r2 = rx * rx + ry * ry + rz * rz;
        const double invR = 1.0 / std::sqrt(r2);
        const double invR2 = invR * invR;
        const double invR3 = invR2 * invR;
        const double invR5 = invR3 * invR2;
        const double a = mxi * mx[j] + myi * my[j] + mzi * mz[j];
        const double b = mxi * rx + myi * ry + mzi * rz;
        const double c = mx[j] * rx + my[j] * ry + mz[j] * rz;
        energy += a * invR3 - 3.0 * b * c * invR5;
        // dU/dr / k (force on j is -dU/dr, on i +dU/dr)
        const double s = (-3.0 * a + 15.0 * b * c * invR2) * invR5, t = 3.0 * invR5;
        const double dx = rx * s - (mxi * c + mx[j] * b) * t;
        const double dy = ry * s - (myi * c + my[j] * b) * t;
        const double dz = rz * s - (mzi * c + mz[j] * b) * t;
        fxi += dx;
        fyi += dy;
        fzi += dz;
        fx[j] -= dx;
        fy[j] -= dy;
        fz[j] -= dz;
        // dU/dm_i / k = m_j/r^3 - 3 c r/r^5, dU/dm_j / k = m_i/r^3 - 3 b r/r^5
        const double tc = 3.0 * c * invR5, tb = 3.0 * b * invR5;
        gxi -= mx[j] * invR3 - rx * tc;
        gyi -= my[j] * invR3 - ry * tc;
        gzi -= mz[j] * invR3 - rz * tc;
        gx[j] -= mxi * invR3 - rx * tb;
        gy[j] -= myi * invR3 - ry * tb;
        gz[j] -= mzi * invR3 - rz * tb;
    }
    fx[i] += fxi;
    fy[i] += fyi;
    fz[i] += fzi;
    gx[i] += gxi;
    gy[i] += gyi;
    gz[i] += gzi;
    return energy;
}

/* The AVX-512 path: 8 x 8 tiles. The spheres are padded to a multiple of 8 (dipole zero, centres outside the
 * assembly, so a padding sphere adds exactly nothing to a real one) and dealt into blocks of 8. A tile pairs the 8
 * lanes of block I with the 8 of block J rotated by one lane at a time (s = 0..7: lane l meets sphere J + (l+s) mod 8),
 * so the forces on both blocks accumulate in registers, lane by lane, with no horizontal sum and no store into the
 * j spheres inside the loop; block J's sums rotate with its spheres and are back in order after 8 rotations. The
 * tile of a block with itself takes s = 1..4, lanes 0..3 only at s = 4 (l and l+4 would meet twice). Against the
 * former rows (one i against 8 j at a time, the j forces loaded and stored in the loop, 7 horizontal sums a row)
 * this was 1.15x at N = 20, 1.4x at N = 32 and 1.07-1.09x at N = 100-400 (one thread). 1/r comes from the 14-bit
 * estimate vrsqrt14pd refined by two Newton steps (relative error ~1e-16, like 1/sqrt): the double-precision sqrt
 * and division cost ~3/4 of the pair on this project's machines. */

/** One block of 8 spheres: the centres and dipoles, or the forces on them (x, y, z) and on their dipoles (mx..mz). */
struct Lanes6 {
    __m512d x, y, z, mx, my, mz;
};

__attribute__((target("avx512f")))
static inline __m512d rotateLanes(__m512d v) {     // lane l <- lane l + 1 (mod 8)
    return _mm512_castsi512_pd(_mm512_alignr_epi64(_mm512_castpd_si512(v), _mm512_castpd_si512(v), 1));
}

__attribute__((target("avx512f")))
static inline void rotateLanes(Lanes6& v) {
    v.x = rotateLanes(v.x); v.y = rotateLanes(v.y); v.z = rotateLanes(v.z);
    v.mx = rotateLanes(v.mx); v.my = rotateLanes(v.my); v.mz = rotateLanes(v.mz);
}

__attribute__((target("avx512f")))
static inline Lanes6 loadLanes(const double* const* columns, int offset) {
    return {_mm512_loadu_pd(columns[0] + offset), _mm512_loadu_pd(columns[1] + offset),
            _mm512_loadu_pd(columns[2] + offset), _mm512_loadu_pd(columns[3] + offset),
            _mm512_loadu_pd(columns[4] + offset), _mm512_loadu_pd(columns[5] + offset)};
}

__attribute__((target("avx512f")))
static inline void addToColumns(double* const* columns, int offset, const Lanes6& v) {
    const __m512d* parts[6] = {&v.x, &v.y, &v.z, &v.mx, &v.my, &v.mz};
    for (int c = 0; c < 6; c++)
        _mm512_storeu_pd(columns[c] + offset, _mm512_add_pd(_mm512_loadu_pd(columns[c] + offset), *parts[c]));
}

/** The pairs (lane l of I, lane l of J) on the lanes of `m`: dU/dr and dU/dm (without k) added to fi and taken
 *  from fj (as the portable row's fxi and fx[j]), the energy added to `energy`. */
__attribute__((target("avx512f")))
static inline void tilePairs(const Lanes6& I, const Lanes6& J, __mmask8 m, Lanes6& fi, Lanes6& fj, __m512d& energy) {
    const __m512d half = _mm512_set1_pd(0.5), three = _mm512_set1_pd(3.0), onehalf = _mm512_set1_pd(1.5),
                  fifteen = _mm512_set1_pd(15.0);
    const __m512d rx = _mm512_sub_pd(J.x, I.x), ry = _mm512_sub_pd(J.y, I.y), rz = _mm512_sub_pd(J.z, I.z);
    const __m512d r2 = _mm512_fmadd_pd(rz, rz, _mm512_fmadd_pd(ry, ry, _mm512_mul_pd(rx, rx)));
    __m512d invR = _mm512_rsqrt14_pd(r2);
    const __m512d hr2 = _mm512_mul_pd(half, r2);
    invR = _mm512_mul_pd(invR, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(invR, invR), onehalf));
    invR = _mm512_mul_pd(invR, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(invR, invR), onehalf));
    const __m512d invR2 = _mm512_mul_pd(invR, invR), invR3 = _mm512_mul_pd(invR2, invR),
                  invR5 = _mm512_mul_pd(invR3, invR2);
    const __m512d a = _mm512_fmadd_pd(I.mz, J.mz, _mm512_fmadd_pd(I.my, J.my, _mm512_mul_pd(I.mx, J.mx)));
    const __m512d b = _mm512_fmadd_pd(I.mz, rz, _mm512_fmadd_pd(I.my, ry, _mm512_mul_pd(I.mx, rx)));
    const __m512d c = _mm512_fmadd_pd(J.mz, rz, _mm512_fmadd_pd(J.my, ry, _mm512_mul_pd(J.mx, rx)));
    const __m512d bc = _mm512_mul_pd(b, c);
    energy = _mm512_mask_add_pd(energy, m, energy,
                                _mm512_fnmadd_pd(_mm512_mul_pd(three, bc), invR5, _mm512_mul_pd(a, invR3)));
    const __m512d s = _mm512_mul_pd(_mm512_fmsub_pd(fifteen, _mm512_mul_pd(bc, invR2), _mm512_mul_pd(three, a)), invR5);
    const __m512d t = _mm512_mul_pd(three, invR5);
    const __m512d dx = _mm512_fnmadd_pd(_mm512_fmadd_pd(I.mx, c, _mm512_mul_pd(J.mx, b)), t, _mm512_mul_pd(rx, s));
    const __m512d dy = _mm512_fnmadd_pd(_mm512_fmadd_pd(I.my, c, _mm512_mul_pd(J.my, b)), t, _mm512_mul_pd(ry, s));
    const __m512d dz = _mm512_fnmadd_pd(_mm512_fmadd_pd(I.mz, c, _mm512_mul_pd(J.mz, b)), t, _mm512_mul_pd(rz, s));
    fi.x = _mm512_mask_add_pd(fi.x, m, fi.x, dx);
    fi.y = _mm512_mask_add_pd(fi.y, m, fi.y, dy);
    fi.z = _mm512_mask_add_pd(fi.z, m, fi.z, dz);
    fj.x = _mm512_mask_sub_pd(fj.x, m, fj.x, dx);
    fj.y = _mm512_mask_sub_pd(fj.y, m, fj.y, dy);
    fj.z = _mm512_mask_sub_pd(fj.z, m, fj.z, dz);
    // dU/dm_i / k = m_j/r^3 - 3 c r/r^5, dU/dm_j / k = m_i/r^3 - 3 b r/r^5
    const __m512d tc = _mm512_mul_pd(_mm512_mul_pd(three, c), invR5), tb = _mm512_mul_pd(_mm512_mul_pd(three, b), invR5);
    fi.mx = _mm512_mask_sub_pd(fi.mx, m, fi.mx, _mm512_fnmadd_pd(rx, tc, _mm512_mul_pd(J.mx, invR3)));
    fi.my = _mm512_mask_sub_pd(fi.my, m, fi.my, _mm512_fnmadd_pd(ry, tc, _mm512_mul_pd(J.my, invR3)));
    fi.mz = _mm512_mask_sub_pd(fi.mz, m, fi.mz, _mm512_fnmadd_pd(rz, tc, _mm512_mul_pd(J.mz, invR3)));
    fj.mx = _mm512_mask_sub_pd(fj.mx, m, fj.mx, _mm512_fnmadd_pd(rx, tb, _mm512_mul_pd(I.mx, invR3)));
    fj.my = _mm512_mask_sub_pd(fj.my, m, fj.my, _mm512_fnmadd_pd(ry, tb, _mm512_mul_pd(I.my, invR3)));
    fj.mz = _mm512_mask_sub_pd(fj.mz, m, fj.mz, _mm512_fnmadd_pd(rz, tb, _mm512_mul_pd(I.mz, invR3)));
}

/** The last 4 spheres (a "half block", at `offset`) held twice in the 8 lanes: [a b c d a b c d]. A one-lane
 *  rotation of the whole vector then rotates each half, so lane l meets sphere (l + s) mod 4 of the half block:
 *  against 8 spheres, 4 rotations pair each of them with each of the 4 (an 8-sphere block would take 8, half of
 *  them on padding). */
__attribute__((target("avx512f")))
static inline Lanes6 loadHalfBlock(const double* const* columns, int offset) {
    __m512d parts[6];
    for (int c = 0; c < 6; c++)
        parts[c] = _mm512_broadcast_f64x4(_mm256_loadu_pd(columns[c] + offset));
    return {parts[0], parts[1], parts[2], parts[3], parts[4], parts[5]};
}

/** Adds lanes q and q + 4 of each part (the two copies of half-block sphere q) into the columns at offset + q. */
__attribute__((target("avx512f")))
static inline void addHalfBlockToColumns(double* const* columns, int offset, const Lanes6& v) {
    const __m512d* parts[6] = {&v.x, &v.y, &v.z, &v.mx, &v.my, &v.mz};
    for (int c = 0; c < 6; c++) {
        const __m256d folded = _mm256_add_pd(_mm512_castpd512_pd256(*parts[c]), _mm512_extractf64x4_pd(*parts[c], 1));
        _mm256_storeu_pd(columns[c] + offset, _mm256_add_pd(_mm256_loadu_pd(columns[c] + offset), folded));
    }
}

__attribute__((target("avx512f")))
static inline void addLanes(Lanes6& to, const Lanes6& from) {
    to.x = _mm512_add_pd(to.x, from.x); to.y = _mm512_add_pd(to.y, from.y); to.z = _mm512_add_pd(to.z, from.z);
    to.mx = _mm512_add_pd(to.mx, from.mx); to.my = _mm512_add_pd(to.my, from.my); to.mz = _mm512_add_pd(to.mz, from.mz);
}

/** Block xi against the block xj of another 8 spheres (rotations = 8) or a half block held twice (4): the forces
 *  on xi added to fi, those on xj returned (in xj's lane order). */
__attribute__((target("avx512f")))
static inline Lanes6 tileAgainst(const Lanes6& xi, Lanes6 xj, int rotations, Lanes6& fi, __m512d& energy) {
    const __m512d zero = _mm512_setzero_pd();
    Lanes6 fj = {zero, zero, zero, zero, zero, zero};
    for (int s = 0; s < rotations; s++) {
        tilePairs(xi, xj, 0xFF, fi, fj, energy);
        rotateLanes(xj);
        rotateLanes(fj);
    }
    return fj;
}

/** Energy (without k) of the tiles of block row I (block I with itself and with every later block of the
 *  `blocksEnd` spheres in full blocks, then with the half block at blocksEnd if `halfBlock`), forces (without k)
 *  added into the six columns of `sums`. I == blocksEnd: the half block with itself. */
__attribute__((target("avx512f")))
static double dipoleTileRow(int I, int blocksEnd, bool halfBlock, const double* const* spheres, double* const* sums) {
    const __m512d zero = _mm512_setzero_pd();
    const Lanes6 none = {zero, zero, zero, zero, zero, zero};
    __m512d energy = zero;
    if (I == blocksEnd) {    // the half block's 6 pairs: (q, q+1) on lanes 0..3 at s = 1, (q, q+2) on 0..1 at s = 2
        const Lanes6 xi = loadHalfBlock(spheres, I);
        Lanes6 xj = xi, fi = none, fj = none;
        for (int s = 1; s <= 2; s++) {
            rotateLanes(xj);
            rotateLanes(fj);
            tilePairs(xi, xj, s == 1 ? (__mmask8) 0x0F : (__mmask8) 0x03, fi, fj, energy);
        }
        rotateLanes(fj);      // rotated by 4 in all: lane l holds sphere l mod 4 again
        rotateLanes(fj);
        addLanes(fi, fj);
        addHalfBlockToColumns(sums, I, fi);
        return _mm512_reduce_add_pd(energy);
    }
    const Lanes6 xi = loadLanes(spheres, I);
    Lanes6 fi = none;
    {
        Lanes6 xj = xi, fj = none;
        for (int s = 1; s <= 4; s++) {
            rotateLanes(xj);
            rotateLanes(fj);
            tilePairs(xi, xj, s < 4 ? (__mmask8) 0xFF : (__mmask8) 0x0F, fi, fj, energy);
        }
        for (int s = 4; s < 8; s++)       // back in order
            rotateLanes(fj);
        addLanes(fi, fj);
    }
    for (int J = I + 8; J < blocksEnd; J += 8)
        addToColumns(sums, J, tileAgainst(xi, loadLanes(spheres, J), 8, fi, energy));
    if (halfBlock)
        addHalfBlockToColumns(sums, blocksEnd, tileAgainst(xi, loadHalfBlock(spheres, blocksEnd), 4, fi, energy));
    addToColumns(sums, I, fi);
    return _mm512_reduce_add_pd(energy);
}

/** Sum of the 4 lanes, in a fixed order ((0 + 2) + (1 + 3)). */
__attribute__((target("avx2,fma")))
static inline double horizontalSum(__m256d v) {
    const __m128d pair = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    return _mm_cvtsd_f64(_mm_add_sd(pair, _mm_unpackhi_pd(pair, pair)));
}

/** The same row with AVX2+FMA intrinsics, 4 pairs at a time (masked tail): the portable row's operations on 4
 *  lanes (exact double sqrt and division, so every pair's terms are those of the portable row). Lanes past the
 *  end load zeros (r2 set to 1), so they add exactly nothing. */
__attribute__((target("avx2,fma")))
static double dipoleRowAvx2(int i, int n, const double* __restrict x, const double* __restrict y, const double* __restrict z,
  const double* __restrict mx, const double* __restrict my, const double* __restrict mz,
  double* __restrict fx, double* __restrict fy, double* __restrict fz, double* __restrict gx, double* __restrict gy, double* __restrict gz) {
    const __m256d xi = _mm256_set1_pd(x[i]), yi = _mm256_set1_pd(y[i]), zi = _mm256_set1_pd(z[i]);
    const __m256d mxi = _mm256_set1_pd(mx[i]), myi = _mm256_set1_pd(my[i]), mzi = _mm256_set1_pd(mz[i]);
    const __m256d one = _mm256_set1_pd(1.0), three = _mm256_set1_pd(3.0), fifteen = _mm256_set1_pd(15.0);
    const __m256i lane = _mm256_set_epi64x(3, 2, 1, 0);
    __m256d energy = _mm256_setzero_pd(), fxi = energy, fyi = energy, fzi = energy, gxi = energy, gyi = energy, gzi = energy;
    for (int j = i + 1; j < n; j += 4) {
        // lanes j + l < n: all bits set where valid (maskload/maskstore read the sign bit)
        const __m256i m = _mm256_cmpgt_epi64(_mm256_set1_epi64x(n - j), lane);
        const __m256d valid = _mm256_castsi256_pd(m);
        const __m256d xj = _mm256_maskload_pd(x + j, m), yj = _mm256_maskload_pd(y + j, m), zj = _mm256_maskload_pd(z + j, m);
        const __m256d mxj = _mm256_maskload_pd(mx + j, m), myj = _mm256_maskload_pd(my + j, m), mzj = _mm256_maskload_pd(mz + j, m);
        const __m256d rx = _mm256_sub_pd(xj, xi), ry = _mm256_sub_pd(yj, yi), rz = _mm256_sub_pd(zj, zi);
        __m256d r2 = _mm256_fmadd_pd(rz, rz, _mm256_fmadd_pd(ry, ry, _mm256_mul_pd(rx, rx)));
        r2 = _mm256_blendv_pd(one, r2, valid);
        const __m256d invR = _mm256_div_pd(one, _mm256_sqrt_pd(r2));
        const __m256d invR2 = _mm256_mul_pd(invR, invR), invR3 = _mm256_mul_pd(invR2, invR), invR5 = _mm256_mul_pd(invR3, invR2);
        const __m256d a = _mm256_fmadd_pd(mzi, mzj, _mm256_fmadd_pd(myi, myj, _mm256_mul_pd(mxi, mxj)));
        const __m256d b = _mm256_fmadd_pd(mzi, rz, _mm256_fmadd_pd(myi, ry, _mm256_mul_pd(mxi, rx)));
        const __m256d c = _mm256_fmadd_pd(mzj, rz, _mm256_fmadd_pd(myj, ry, _mm256_mul_pd(mxj, rx)));
        const __m256d bc = _mm256_mul_pd(b, c);
        energy = _mm256_add_pd(energy, _mm256_fnmadd_pd(_mm256_mul_pd(three, bc), invR5, _mm256_mul_pd(a, invR3)));
        const __m256d s = _mm256_mul_pd(_mm256_fmsub_pd(fifteen, _mm256_mul_pd(bc, invR2), _mm256_mul_pd(three, a)), invR5);
        const __m256d t = _mm256_mul_pd(three, invR5);
        const __m256d dx = _mm256_fnmadd_pd(_mm256_fmadd_pd(mxi, c, _mm256_mul_pd(mxj, b)), t, _mm256_mul_pd(rx, s));
        const __m256d dy = _mm256_fnmadd_pd(_mm256_fmadd_pd(myi, c, _mm256_mul_pd(myj, b)), t, _mm256_mul_pd(ry, s));
        const __m256d dz = _mm256_fnmadd_pd(_mm256_fmadd_pd(mzi, c, _mm256_mul_pd(mzj, b)), t, _mm256_mul_pd(rz, s));
        fxi = _mm256_add_pd(fxi, dx); fyi = _mm256_add_pd(fyi, dy); fzi = _mm256_add_pd(fzi, dz);
        _mm256_maskstore_pd(fx + j, m, _mm256_sub_pd(_mm256_maskload_pd(fx + j, m), dx));
        _mm256_maskstore_pd(fy + j, m, _mm256_sub_pd(_mm256_maskload_pd(fy + j, m), dy));
        _mm256_maskstore_pd(fz + j, m, _mm256_sub_pd(_mm256_maskload_pd(fz + j, m), dz));
        const __m256d tc = _mm256_mul_pd(_mm256_mul_pd(three, c), invR5), tb = _mm256_mul_pd(_mm256_mul_pd(three, b), invR5);
        gxi = _mm256_sub_pd(gxi, _mm256_fnmadd_pd(rx, tc, _mm256_mul_pd(mxj, invR3)));
        gyi = _mm256_sub_pd(gyi, _mm256_fnmadd_pd(ry, tc, _mm256_mul_pd(myj, invR3)));
        gzi = _mm256_sub_pd(gzi, _mm256_fnmadd_pd(rz, tc, _mm256_mul_pd(mzj, invR3)));
        _mm256_maskstore_pd(gx + j, m, _mm256_sub_pd(_mm256_maskload_pd(gx + j, m), _mm256_fnmadd_pd(rx, tb, _mm256_mul_pd(mxi, invR3))));
        _mm256_maskstore_pd(gy + j, m, _mm256_sub_pd(_mm256_maskload_pd(gy + j, m), _mm256_fnmadd_pd(ry, tb, _mm256_mul_pd(myi, invR3))));
        _mm256_maskstore_pd(gz + j, m, _mm256_sub_pd(_mm256_maskload_pd(gz + j, m), _mm256_fnmadd_pd(rz, tb, _mm256_mul_pd(mzi, invR3))));
    }
    fx[i] += horizontalSum(fxi); fy[i] += horizontalSum(fyi); fz[i] += horizontalSum(fzi);
    gx[i] += horizontalSum(gxi); gy[i] += horizontalSum(gyi); gz[i] += horizontalSum(gzi);
    return horizontalSum(energy);
}


static inline double dipoleRow(int i, int n, const double* x, const double* y, const double* z, const double* mx,
                               const double* my, const double* mz, double* fx, double* fy, double* fz, double* gx,
                               double* gy, double* gz) {
    if (useAvx2())
        return dipoleRowAvx2(i, n, x, y, z, mx, my, mz, fx, fy, fz, gx, gy, gz);
    return dipoleRowGeneric(i, n, x, y, z, mx, my, mz, fx, fy, fz, gx, gy, gz);
}

/** Energy (without k) of the work of one thread; forces (without k) into `f`: on the centres in its columns x, y, z
 *  and on the dipoles in mx, my, mz. The rows i (the portable and AVX2 paths) or the tile rows of blocks of 8 (the
 *  AVX-512 path, `p` padded to a multiple of 8) are dealt out boustrophedon (0, 1, ..., T-1, T-1, ..., 0, ...), so
 *  the triangle's work is balanced and every thread's share is fixed: the sums are the same from call to call. */
static double accumulatePairs(const DipoleArrays& p, int n, int thread, int numThreads, DipoleArrays& f) {
    double energy = 0.0;
    const int period = 2 * numThreads;
    auto mine = [&](int row) {
        const int slot = row % period;
        return slot == thread || slot == period - 1 - thread;
    };
    if (useAvx512()) {
        const double* spheres[6] = {p.x(), p.y(), p.z(), p.mx(), p.my(), p.mz()};
        double* sums[6] = {f.x(), f.y(), f.z(), f.mx(), f.my(), f.mz()};
        const bool halfBlock = p.stride % 8 == 4;
        const int blocksEnd = p.stride - (halfBlock ? 4 : 0);
        for (int block = 0; 8 * block < p.stride; block++)
            if (mine(block))
                energy += dipoleTileRow(8 * block, blocksEnd, halfBlock, spheres, sums);
        return energy;
    }
    for (int i = 0; i < n - 1; i++)
        if (mine(i))
            energy += dipoleRow(i, n, p.x(), p.y(), p.z(), p.mx(), p.my(), p.mz(), f.x(), f.y(), f.z(), f.mx(),
                                f.my(), f.mz());
    return energy;
}

/** The padded length of the arrays: for the AVX-512 tiles, full blocks of 8 and a half block of 4 where the last
 *  1-4 spheres fit one (n = 20: 8 + 8 + 4); n otherwise. */
static int paddedLength(int n) {
    if (!useAvx512())
        return n;
    const int rest = n % 8;
    return n - rest + (rest == 0 ? 0 : rest <= 4 ? 4 : 8);
}

/** Fills the padding spheres n..padded-1: dipole zero (so every pair term with a real sphere is exactly zero) and
 *  centres on the x axis beyond every real centre, 3 apart (so no pair distance is zero or tiny). */
static void fillPadding(DipoleArrays& p, int n) {
    double reach = 0.0;
    for (int i = 0; i < n; i++)
        reach = std::max(reach, std::fabs(p.x()[i]) + std::fabs(p.y()[i]) + std::fabs(p.z()[i]));
    for (int k = n; k < p.stride; k++) {
        p.x()[k] = 2.0 * reach + 3.0 * (k - n + 1);
        p.y()[k] = p.z()[k] = p.mx()[k] = p.my()[k] = p.mz()[k] = 0.0;
    }
}

/** The kernel for the CPU and Reference platforms. No allocation after the first call. */
class CpuCalcMagnetDipoleForceKernel : public ForceKernel<MagnetDipoleForce> {
public:
    CpuCalcMagnetDipoleForceKernel(std::string name, const OpenMM::Platform& platform)
        : ForceKernel<MagnetDipoleForce>(name, platform), numSpheres(0) {}
    void initialize(const OpenMM::System& system, const MagnetDipoleForce& force) override {
        numSpheres = force.getNumSpheres();
        prefactor = ParameterReader(force.getParameterName());
        threads.setRequested(force.getThreads());
        arrays.reset(paddedLength(numSpheres));
    }
    double execute(ContextImpl& context, bool includeForces, bool includeEnergy) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& pos = *data->positions;
        std::vector<Vec3>& forces = *data->forces;
        const double k = prefactor(context);
        const int n = numSpheres;
        const long long pairs = (long long) n * (n - 1) / 2;
        // Below THREAD_PAIRS pairs one thread is faster (handing the arrays and force buffers from core to core
        // costs more than half the rows). Each thread gets at least two rows (tile rows) of the boustrophedon.
        const int rows = useAvx512() ? (arrays.stride + 7) / 8 : n;
        const int numThreads = pairs < THREAD_PAIRS ? 1 : std::max(1, std::min(threads.size(), rows / 2));
        if ((int) threadSums.size() < numThreads)
            threadSums.resize(numThreads);
        threadEnergy.assign(numThreads, 0.0);
        double *x = arrays.x(), *y = arrays.y(), *z = arrays.z(), *mx = arrays.mx(), *my = arrays.my(),
               *mz = arrays.mz();
        for (int i = 0; i < n; i++) {
            x[i] = pos[i][0];
            y[i] = pos[i][1];
            z[i] = pos[i][2];
            mx[i] = pos[n + i][0];
            my[i] = pos[n + i][1];
            mz[i] = pos[n + i][2];
        }
        fillPadding(arrays, n);
        threads.run(numThreads, [&](int thread) {
            threadSums[thread].reset(arrays.stride);     // each thread clears its own buffer (first touch on its core)
            threadEnergy[thread] = accumulatePairs(arrays, n, thread, numThreads, threadSums[thread]);
        });
        double energy = 0.0;
        for (int t = 0; t < numThreads; t++) {   // fixed order: the same sums for a given thread count
            energy += threadEnergy[t];
            if (includeForces) {
                const DipoleArrays& f = threadSums[t];
                const double *fx = f.x(), *fy = f.y(), *fz = f.z(), *gx = f.mx(), *gy = f.my(), *gz = f.mz();
                for (int i = 0; i < n; i++) {
                    forces[i] += Vec3(fx[i], fy[i], fz[i]) * k;
                    forces[n + i] += Vec3(gx[i], gy[i], gz[i]) * k;
                }
            }
        }
        return includeEnergy ? k * energy : 0.0;
    }
    /** Pairs below which the pair loop runs on the calling thread only: measured on the ring (docs/native_integrator.md,
     *  "Threads"), two threads lost at N = 64-100 (4950 pairs: 0.74-0.92x) and gained from N = 150 (11175 pairs). */
    static constexpr long long THREAD_PAIRS = 10000;
private:
    int numSpheres;
    ParameterReader prefactor;
    KernelThreads threads;
    DipoleArrays arrays;
    std::vector<DipoleArrays> threadSums;   // per thread: forces on the centres (x, y, z) and dipoles (mx, my, mz)
    std::vector<double> threadEnergy;
};

class MagnetDipoleForceProxy : public OpenMM::SerializationProxy {
public:
    MagnetDipoleForceProxy() : SerializationProxy("MagnetDipoleForce") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const MagnetDipoleForce& force = *reinterpret_cast<const MagnetDipoleForce*>(object);
        serializeForceHeader(force, node);
        node.setDoubleProperty("prefactor", force.getPrefactor());
        node.setStringProperty("parameter", force.getParameterName());
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        checkSerializationVersion(node, "MagnetDipoleForce");
        return deserializedForce(new MagnetDipoleForce(node.getIntProperty("numSpheres"),
                                                       node.getDoubleProperty("prefactor"),
                                                       node.getStringProperty("parameter", "k_dip")),
                                 node, "MagnetDipoleForce");
    }
};

void registerDipoleKernelFactory(OpenMM::Platform& platform) {
    registerSingleKernel<MagnetDipoleForce, CpuCalcMagnetDipoleForceKernel>(platform);
}

void registerDipoleSerializationProxy() {
    registerForceProxy<MagnetDipoleForce, MagnetDipoleForceProxy>();
}

}  // namespace MagnetPlugin
