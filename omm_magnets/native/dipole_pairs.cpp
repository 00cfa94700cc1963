/* The dipole pairs on plain arrays (dipole_pairs.h): one template of 8 x 8 / 4 x 4 tiles for the vector paths
 * (Lanes8, Lanes4 of simd.h: one source for AVX-512, AVX2 and NEON) and the plain C++ rows for the portable one.
 * No OpenMM here: the aarch64 build of this file runs under qemu in the tests against the x86 build.
 */
#include "dipole_pairs.h"
#include "simd.h"

#include <algorithm>
#include <cmath>

namespace MagnetPlugin {

/** Energy of the pairs (i, j) for j = i+1 .. n-1, forces (without k) added into f: one row of the triangle.
 *  The portable path (plain C++), used where $OMM_MAGNETS_SIMD is
 *  portable (simd.h). (GCC leaves this loop scalar even under "omp simd": it was 22 ns per
 *  pair on an AVX2 machine, where the tiles below take a fraction of that.) */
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


/* The vector paths: W x W tiles (W = L::W, 8 or 4). The spheres are padded (dipole zero, centres outside the
 * assembly, so a padding sphere adds exactly nothing to a real one) and dealt into blocks of W. A tile pairs the W
 * lanes of block I with the W of another block J in W steps s = 0..W-1, lane l meeting sphere J + (l ^ g(s)),
 * g(s) = s ^ (s >> 1) (tileAgainst), so the forces on both blocks accumulate in registers, lane by lane, with no
 * horizontal sum and no store into the j spheres inside the loop; block J's sums move with its spheres and are put
 * back in order at the end. The tile of a block with itself rotates J by one lane at a time and takes
 * s = 1..W/2, lanes 0..W/2-1 only at s = W/2 (l and l + W/2 would meet twice). Against rows (one i against W j at
 * a time, the j forces loaded and stored in the loop, 7 horizontal sums a row) the 8-lane tiles were 1.15x at
 * N = 20, 1.4x at N = 32 and 1.07-1.09x at N = 100-400 (one thread, AVX-512). 1/r: L::invSqrt (simd.h).
 *
 * Measured on an AVX2-only AMD EPYC (Zen 3, 4-lane tiles, one thread; issue 28), against the tiles that rotated J
 * one lane at a time and computed each pair's terms right after its own square root and division: computing the
 * separations and 1/r of a tile's W steps first (the divider then works on W independent quotients while the
 * rest of the terms wait on none) 1.2-1.3x at N = 20-100; stepping by lane exchanges (a one-instruction shuffle
 * within 128 bits for half the steps, where the lane rotation crosses them every time) and writing the terms with
 * fewer multiplications (3/r^5 once: 4 fewer a pair) and fused sums of the dipole terms about 1.1x more. Replacing
 * the fused multiply-adds by a multiplication and an addition (an instruction model's advice) was 0.9x. */

/** One block of W spheres: the centres and dipoles, or the forces on them (x, y, z) and on their dipoles. */
template <class L>
struct Block {
    typename L::V x, y, z, mx, my, mz;
};

template <class L>
static MAGNET_SIMD_INLINE Block<L> zeroBlock() {
    const typename L::V o = L::zero();
    return {o, o, o, o, o, o};
}

template <class L>
static MAGNET_SIMD_INLINE void rotateLanes(Block<L>& v) {
    v.x = L::rotate(v.x); v.y = L::rotate(v.y); v.z = L::rotate(v.z);
    v.mx = L::rotate(v.mx); v.my = L::rotate(v.my); v.mz = L::rotate(v.mz);
}

template <class L>
static MAGNET_SIMD_INLINE Block<L> loadBlock(const double* const* columns, int offset) {
    return {L::load(columns[0] + offset), L::load(columns[1] + offset), L::load(columns[2] + offset),
            L::load(columns[3] + offset), L::load(columns[4] + offset), L::load(columns[5] + offset)};
}

template <class L>
static MAGNET_SIMD_INLINE void addToColumns(double* const* columns, int offset, const Block<L>& v) {
    const typename L::V* parts[6] = {&v.x, &v.y, &v.z, &v.mx, &v.my, &v.mz};
    for (int c = 0; c < 6; c++)
        L::store(columns[c] + offset, L::add(L::load(columns[c] + offset), *parts[c]));
}

/** The last W/2 spheres (a "half block", at `offset`) held twice in the W lanes: [a b c d a b c d]. A one-lane
 *  rotation of the whole vector then rotates each half, so lane l meets sphere (l + s) mod W/2 of the half block:
 *  against W spheres, W/2 rotations pair each of them with each of the W/2 (a full block would take W, half of
 *  them on padding). */
template <class L>
static MAGNET_SIMD_INLINE Block<L> loadHalfBlock(const double* const* columns, int offset) {
    return {L::loadHalf(columns[0] + offset), L::loadHalf(columns[1] + offset), L::loadHalf(columns[2] + offset),
            L::loadHalf(columns[3] + offset), L::loadHalf(columns[4] + offset), L::loadHalf(columns[5] + offset)};
}

/** Adds lanes q and q + W/2 of each part (the two copies of half-block sphere q) into the columns at offset + q. */
template <class L>
static MAGNET_SIMD_INLINE void addHalfBlockToColumns(double* const* columns, int offset, const Block<L>& v) {
    const typename L::V* parts[6] = {&v.x, &v.y, &v.z, &v.mx, &v.my, &v.mz};
    for (int c = 0; c < 6; c++)
        L::addHalf(columns[c] + offset, *parts[c]);
}

template <class L>
static MAGNET_SIMD_INLINE void addLanes(Block<L>& to, const Block<L>& from) {
    to.x = L::add(to.x, from.x); to.y = L::add(to.y, from.y); to.z = L::add(to.z, from.z);
    to.mx = L::add(to.mx, from.mx); to.my = L::add(to.my, from.my); to.mz = L::add(to.mz, from.mz);
}

/** The separation r = x_j - x_i of the pairs (lane l of I, lane l of J) and 1/|r|: the part of a tile with the
 *  long latency (square root, division), computed for all the rotations of a tile before the rest (see tileAgainst). */
template <class L>
struct Separation {
    typename L::V rx, ry, rz, invR;
};

template <class L>
static MAGNET_SIMD_INLINE Separation<L> separation(const Block<L>& I, const typename L::V& jx, const typename L::V& jy,
                                                   const typename L::V& jz) {
    using V = typename L::V;
    const V rx = L::sub(jx, I.x), ry = L::sub(jy, I.y), rz = L::sub(jz, I.z);
    const V r2 = L::fmadd(rz, rz, L::fmadd(ry, ry, L::mul(rx, rx)));
    return {rx, ry, rz, L::invSqrt(r2)};
}

/** The pairs (lane l of I, lane l of J) on the first `lanes` lanes (all W: lanes = W), their separation `r`
 *  (separation()): dU/dr and dU/dm (without k) added to fi and taken from fj (as the portable row's fxi and fx[j]),
 *  the energy added to `energy`. The lanes past `lanes` add +0 (their terms are finite: distinct spheres or
 *  padding). Only the dipoles of I and J are read (the centres are in `r`). */
template <class L>
static MAGNET_SIMD_INLINE void tilePairs(const Block<L>& I, const Block<L>& J, const Separation<L>& r, int lanes,
                                         Block<L>& fi, Block<L>& fj, typename L::V& energy) {
    using V = typename L::V;
    const V three = L::set1(3.0), five = L::set1(5.0);
    auto keep = [lanes](V v) { return lanes == L::W ? v : L::prefix(v, lanes); };
    const V rx = r.rx, ry = r.ry, rz = r.rz, invR = r.invR;
    const V invR2 = L::mul(invR, invR), invR3 = L::mul(invR2, invR), invR5 = L::mul(invR3, invR2);
    const V a = L::fmadd(I.mz, J.mz, L::fmadd(I.my, J.my, L::mul(I.mx, J.mx)));
    const V b = L::fmadd(I.mz, rz, L::fmadd(I.my, ry, L::mul(I.mx, rx)));
    const V c = L::fmadd(J.mz, rz, L::fmadd(J.my, ry, L::mul(J.mx, rx)));
    const V bc = L::mul(b, c);
    const V t = L::mul(three, invR5);                                     // 3 / r^5
    energy = L::add(energy, keep(L::fnmadd(bc, t, L::mul(a, invR3))));    // a / r^3 - 3 b c / r^5
    const V s = L::mul(L::fmsub(five, L::mul(bc, invR2), a), t);          // (15 b c / r^2 - 3 a) / r^5
    const V dx = keep(L::fnmadd(L::fmadd(I.mx, c, L::mul(J.mx, b)), t, L::mul(rx, s)));
    const V dy = keep(L::fnmadd(L::fmadd(I.my, c, L::mul(J.my, b)), t, L::mul(ry, s)));
    const V dz = keep(L::fnmadd(L::fmadd(I.mz, c, L::mul(J.mz, b)), t, L::mul(rz, s)));
    fi.x = L::add(fi.x, dx);
    fi.y = L::add(fi.y, dy);
    fi.z = L::add(fi.z, dz);
    fj.x = L::sub(fj.x, dx);
    fj.y = L::sub(fj.y, dy);
    fj.z = L::sub(fj.z, dz);
    // dU/dm_i / k = m_j/r^3 - 3 c r/r^5, dU/dm_j / k = m_i/r^3 - 3 b r/r^5
    const V tc = L::mul(c, t), tb = L::mul(b, t);
    if (lanes == L::W) {      // fused into the sums: fi.m - m_j/r^3 + 3 c r/r^5 as two fused multiply-adds
        fi.mx = L::fnmadd(J.mx, invR3, L::fmadd(rx, tc, fi.mx));
        fi.my = L::fnmadd(J.my, invR3, L::fmadd(ry, tc, fi.my));
        fi.mz = L::fnmadd(J.mz, invR3, L::fmadd(rz, tc, fi.mz));
        fj.mx = L::fnmadd(I.mx, invR3, L::fmadd(rx, tb, fj.mx));
        fj.my = L::fnmadd(I.my, invR3, L::fmadd(ry, tb, fj.my));
        fj.mz = L::fnmadd(I.mz, invR3, L::fmadd(rz, tb, fj.mz));
        return;
    }
    fi.mx = L::sub(fi.mx, keep(L::fnmadd(rx, tc, L::mul(J.mx, invR3))));
    fi.my = L::sub(fi.my, keep(L::fnmadd(ry, tc, L::mul(J.my, invR3))));
    fi.mz = L::sub(fi.mz, keep(L::fnmadd(rz, tc, L::mul(J.mz, invR3))));
    fj.mx = L::sub(fj.mx, keep(L::fnmadd(rx, tb, L::mul(I.mx, invR3))));
    fj.my = L::sub(fj.my, keep(L::fnmadd(ry, tb, L::mul(I.my, invR3))));
    fj.mz = L::sub(fj.mz, keep(L::fnmadd(rz, tb, L::mul(I.mz, invR3))));
}

/** lane l <- lane l ^ k, k = 1, 2 or 4 (a constant once inlined). */
template <class L>
static MAGNET_SIMD_INLINE typename L::V exchange(typename L::V v, int k) {
    if (k == 1)
        return L::template exchange<1>(v);
    if constexpr (L::W == 4)
        return L::template exchange<2>(v);
    else
        return k == 2 ? L::template exchange<2>(v) : L::template exchange<4>(v);
}

template <class L>
static MAGNET_SIMD_INLINE void exchangeLanes(Block<L>& v, int k) {
    v.x = exchange<L>(v.x, k); v.y = exchange<L>(v.y, k); v.z = exchange<L>(v.z, k);
    v.mx = exchange<L>(v.mx, k); v.my = exchange<L>(v.my, k); v.mz = exchange<L>(v.mz, k);
}

/** Block xi against the block xj of another W spheres (rotations = W) or a half block held twice (W/2): the forces
 *  on xi added to fi, those on xj returned (in xj's lane order). Tile s pairs lane l of xi with lane l ^ g(s) of xj,
 *  g(s) = s ^ (s >> 1) (the Gray code: each step from one tile to the next exchanges lanes l and l ^ k for one bit
 *  k, mostly k = 1, a shuffle within 128 bits; over s = 0..W-1 each lane meets every lane of xj once). Two passes:
 *  the separations and 1/r of every tile first (independent square roots and divisions, which the divider
 *  overlaps), then the pair terms. */
template <class L>
static MAGNET_SIMD_INLINE Block<L> tileAgainst(const Block<L>& xi, Block<L> xj, int rotations, Block<L>& fi,
                                               typename L::V& energy) {
    Separation<L> r[L::W];
    for (int s = 0; s < rotations; s++) {
        r[s] = separation<L>(xi, xj.x, xj.y, xj.z);
        if (s + 1 < rotations) {
            const int k = (s + 1) & -(s + 1);
            xj.x = exchange<L>(xj.x, k); xj.y = exchange<L>(xj.y, k); xj.z = exchange<L>(xj.z, k);
        }
    }
    Block<L> fj = zeroBlock<L>();
    for (int s = 0; s < rotations; s++) {
        tilePairs<L>(xi, xj, r[s], L::W, fi, fj, energy);
        const int k = s + 1 < rotations ? (s + 1) & -(s + 1) : rotations / 2;    // the last: back in order
        if (s + 1 < rotations) {
            xj.mx = exchange<L>(xj.mx, k); xj.my = exchange<L>(xj.my, k); xj.mz = exchange<L>(xj.mz, k);
        }
        exchangeLanes<L>(fj, k);
    }
    return fj;
}

/** The tile of a block with itself, `width` = W spheres, or H = W/2 (a half block held twice, whose lane l is sphere
 *  l mod H): the pairs (l, l + s mod width) for s = 1 .. width/2, on lanes 0 .. width/2 - 1 only at s = width/2 (l
 *  and l + width/2 would meet twice); the forces on both ends added to fi. As tileAgainst, the separations first. */
template <class L>
static MAGNET_SIMD_INLINE void selfTile(const Block<L>& xi, int width, Block<L>& fi, typename L::V& energy) {
    Separation<L> r[L::W / 2];
    typename L::V x = xi.x, y = xi.y, z = xi.z;
    for (int s = 1; 2 * s <= width; s++) {
        x = L::rotate(x); y = L::rotate(y); z = L::rotate(z);
        r[s - 1] = separation<L>(xi, x, y, z);
    }
    Block<L> xj = xi, fj = zeroBlock<L>();
    for (int s = 1; 2 * s <= width; s++) {
        xj.mx = L::rotate(xj.mx); xj.my = L::rotate(xj.my); xj.mz = L::rotate(xj.mz);
        rotateLanes<L>(fj);
        tilePairs<L>(xi, xj, r[s - 1], 2 * s < width ? width : width / 2, fi, fj, energy);
    }
    for (int s = width / 2; s < width; s++)     // rotated by `width` in all: back in order
        rotateLanes<L>(fj);
    addLanes<L>(fi, fj);
}

/** Energy (without k) of the tiles of block row I (block I with itself and with every later block of the
 *  `blocksEnd` spheres in full blocks, then with the half block at blocksEnd if `halfBlock`), forces (without k)
 *  added into the six columns of `sums`. I == blocksEnd: the half block with itself. */
template <class L>
__attribute__((noinline)) double dipoleTileRow(int I, int blocksEnd, bool halfBlock, const double* const* spheres,
                                               double* const* sums) {
    constexpr int W = L::W, H = L::W / 2;
    typename L::V energy = L::zero();
    if (I == blocksEnd) {    // the half block's H (H - 1) / 2 pairs: (q, q + s mod H) for s = 1 .. H/2
        const Block<L> xi = loadHalfBlock<L>(spheres, I);
        Block<L> fi = zeroBlock<L>();
        selfTile<L>(xi, H, fi, energy);
        addHalfBlockToColumns<L>(sums, I, fi);
        return L::sum(energy);
    }
    const Block<L> xi = loadBlock<L>(spheres, I);
    Block<L> fi = zeroBlock<L>();
    selfTile<L>(xi, W, fi, energy);
    for (int J = I + W; J < blocksEnd; J += W)
        addToColumns<L>(sums, J, tileAgainst<L>(xi, loadBlock<L>(spheres, J), W, fi, energy));
    if (halfBlock)
        addHalfBlockToColumns<L>(sums, blocksEnd, tileAgainst<L>(xi, loadHalfBlock<L>(spheres, blocksEnd), H, fi, energy));
    addToColumns<L>(sums, I, fi);
    return L::sum(energy);
}

bool lanes8Native() {
#if defined(SIMDE_X86_AVX512F_NATIVE)
    return true;
#else
    return false;
#endif
}

bool lanes4Native() {
#if defined(SIMDE_X86_AVX2_NATIVE) && defined(SIMDE_X86_FMA_NATIVE)
    return true;
#else
    return false;
#endif
}

/** What this build runs, for `omm-magnets doctor` and the build's own tests (ommMagnetsSimdDescription()). */
const char* simdBuildDescription() {
    if (lanes8Native())
        return "native AVX-512 (8-lane tiles) and AVX2 (4-lane tiles)";
    if (lanes4Native())
        return "native AVX2+FMA (4-lane tiles); the 8-lane AVX-512 tiles emulated by SIMDe";
#if defined(SIMDE_ARM_NEON_A64V8_NATIVE)
    return "NEON through SIMDe (both tile widths)";
#else
    return "the compiler's vector extensions (no native intrinsics)";
#endif
}


static int laneWidth(SimdPath path) {
    return path == SimdPath::Lanes8 ? 8 : path == SimdPath::Lanes4 ? 4 : 1;
}

int dipolePaddedLength(int n, SimdPath path) {
    const int W = laneWidth(path);
    if (W == 1)
        return n;
    const int rest = n % W;
    return n - rest + (rest == 0 ? 0 : rest <= W / 2 ? W / 2 : W);
}

void fillDipolePadding(DipoleArrays& p, int n) {
    if (p.stride == n)        // no padding (n a multiple of the width): the reach pass was 1 % of a 20-sphere step
        return;
    double reach = 0.0;
    for (int i = 0; i < n; i++)
        reach = std::max(reach, std::fabs(p.x()[i]) + std::fabs(p.y()[i]) + std::fabs(p.z()[i]));
    for (int k = n; k < p.stride; k++) {
        p.x()[k] = 2.0 * reach + 3.0 * (k - n + 1);
        p.y()[k] = p.z()[k] = p.mx()[k] = p.my()[k] = p.mz()[k] = 0.0;
    }
}

int dipoleWorkRows(int n, int stride, SimdPath path) {
    const int W = laneWidth(path);
    return W == 1 ? n : (stride + W - 1) / W;
}

template <class L>
static double accumulateTiles(const DipoleArrays& p, int thread, int numThreads, DipoleArrays& f) {
    const double* spheres[6] = {p.x(), p.y(), p.z(), p.mx(), p.my(), p.mz()};
    double* sums[6] = {f.x(), f.y(), f.z(), f.mx(), f.my(), f.mz()};
    const bool halfBlock = p.stride % L::W == L::W / 2;
    const int blocksEnd = p.stride - (halfBlock ? L::W / 2 : 0);
    const int period = 2 * numThreads;
    double energy = 0.0;
    for (int block = 0; L::W * block < p.stride; block++) {
        const int slot = block % period;
        if (slot == thread || slot == period - 1 - thread)
            energy += dipoleTileRow<L>(L::W * block, blocksEnd, halfBlock, spheres, sums);
    }
    return energy;
}

double accumulateDipolePairs(const DipoleArrays& p, int n, int thread, int numThreads, DipoleArrays& f,
                             SimdPath path) {
    if (path == SimdPath::Lanes8)
        return accumulateTiles<Lanes8>(p, thread, numThreads, f);
    if (path == SimdPath::Lanes4)
        return accumulateTiles<Lanes4>(p, thread, numThreads, f);
    const int period = 2 * numThreads;
    double energy = 0.0;
    for (int i = 0; i < n - 1; i++) {
        const int slot = i % period;
        if (slot == thread || slot == period - 1 - thread)
            energy += dipoleRowGeneric(i, n, p.x(), p.y(), p.z(), p.mx(), p.my(), p.mz(), f.x(), f.y(), f.z(),
                                       f.mx(), f.my(), f.mz());
    }
    return energy;
}

double dipoleEnergyAndForces(int n, const double* centres, const double* dipoles, double* force, double* dipoleForce,
                             SimdPath path) {
    DipoleArrays spheres, sums;
    spheres.reset(dipolePaddedLength(n, path));
    sums.reset(spheres.stride);
    for (int i = 0; i < n; i++)
        for (int a = 0; a < 3; a++) {
            spheres.column(a)[i] = centres[3 * i + a];
            spheres.column(3 + a)[i] = dipoles[3 * i + a];
        }
    fillDipolePadding(spheres, n);
    const double energy = accumulateDipolePairs(spheres, n, 0, 1, sums, path);
    for (int i = 0; i < n; i++)
        for (int a = 0; a < 3; a++) {
            force[3 * i + a] = sums.column(a)[i];
            dipoleForce[3 * i + a] = sums.column(3 + a)[i];
        }
    return energy;
}

}  // namespace MagnetPlugin
