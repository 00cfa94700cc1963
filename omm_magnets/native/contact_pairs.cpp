/* The contact pairs on plain arrays (contact_pairs.h): the scalar pair, and the same pairs 8 at a time (Lanes8 of
 * simd.h; the 4-lane path takes the scalar pairs, see accumulateContactPairs). No OpenMM here. At N = 20 the scalar
 * pairs waited on the divider: 14 % of a step (AVX-512). On an AVX2-only AMD EPYC (Zen 3) the 4-lane pairs ran at
 * half the scalar ones' speed while their lanes were loaded from the W scalar separations just stored (a wide load
 * of narrow stores waits for them to retire instead of being forwarded): built from the scalars (L::set), 90
 * against 165 ns for the 20 touching pairs of a compressed ring (issue 28), still not faster than the scalar pairs
 * there, where the divider is not the limit.
 */
#include "contact_pairs.h"
#include "simd.h"

#include <algorithm>
#include <cmath>

namespace MagnetPlugin {

/** The pair (i, j), one at a time. */
static inline void addPair(const double* pos, const char* clamped, int i, int j, double d0, double d0Squared,
                           double& energy, double* force) {
    const double rx = pos[3 * j] - pos[3 * i], ry = pos[3 * j + 1] - pos[3 * i + 1], rz = pos[3 * j + 2] - pos[3 * i + 2];
    const double r2 = rx * rx + ry * ry + rz * rz;
    if (!(r2 < d0Squared) || (clamped[i] && clamped[j]))
        return;
    const double distance = std::sqrt(r2);
    const double delta = d0 - distance;
    if (!(delta > 0.0))
        return;
    const double root = std::sqrt(delta);
    energy += delta * delta * root;
    if (distance > 0.0) {
        const double scale = delta * root / distance;
        const double fx = rx * scale, fy = ry * scale, fz = rz * scale;
        force[3 * j] += fx; force[3 * j + 1] += fy; force[3 * j + 2] += fz;
        force[3 * i] -= fx; force[3 * i + 1] -= fy; force[3 * i + 2] -= fz;
    }
}

/** addPair for W listed pairs at a time: separations gathered into lanes, r2, the square roots and the division in
 *  vectors (no fused multiply-adds: addPair has none), then the sums pair by pair in list order. */
template <class L>
static void addPairsVector(const double* pos, const char* clamped, const std::pair<int, int>* pairs, size_t first,
                           size_t last, double d0, double d0Squared, double* energySum, double* force) {
    using V = typename L::V;
    constexpr int W = L::W;
    alignas(64) double rx[W], ry[W], rz[W], energy[W], scale[W];
    const V limit = L::set1(d0Squared), contact = L::set1(d0), zero = L::zero();
    double sum = *energySum;      // in a register: through the pointer, which may alias `force`, it was a store a pair
    for (size_t start = first; start < last; start += W) {
        const int lanes = (int) std::min<size_t>(W, last - start);
        unsigned keep = 0;
        for (int l = 0; l < W; l++) {
            if (l >= lanes) {
                rx[l] = ry[l] = rz[l] = 0.0;
                continue;
            }
            const int i = pairs[start + l].first, j = pairs[start + l].second;
            rx[l] = pos[3 * j] - pos[3 * i];
            ry[l] = pos[3 * j + 1] - pos[3 * i + 1];
            rz[l] = pos[3 * j + 2] - pos[3 * i + 2];
            if (!(clamped[i] && clamped[j]))
                keep |= 1u << l;
        }
        const V x = L::set(rx), y = L::set(ry), z = L::set(rz);     // not L::load: see the top
        const V r2 = L::add(L::add(L::mul(x, x), L::mul(y, y)), L::mul(z, z));
        keep &= L::lessMask(r2, limit);
        const V distance = L::sqrt(r2);
        const V delta = L::sub(contact, distance);
        keep &= L::lessMask(zero, delta);
        if (!keep)
            continue;
        const V root = L::sqrt(delta);            // NaN on lanes with delta < 0: never read (keep)
        L::store(energy, L::mul(L::mul(delta, delta), root));
        const unsigned apart = keep & L::lessMask(zero, distance);
        L::store(scale, L::div(L::mul(delta, root), distance));
        for (unsigned bits = keep; bits; bits &= bits - 1) {
            const int l = __builtin_ctz(bits);
            sum += energy[l];
            if ((apart >> l) & 1) {
                const int i = pairs[start + l].first, j = pairs[start + l].second;
                const double fx = rx[l] * scale[l], fy = ry[l] * scale[l], fz = rz[l] * scale[l];
                force[3 * j] += fx; force[3 * j + 1] += fy; force[3 * j + 2] += fz;
                force[3 * i] -= fx; force[3 * i + 1] -= fy; force[3 * i + 2] -= fz;
            }
        }
    }
    *energySum = sum;
}

void accumulateContactPairs(const double* pos, const char* clamped, const std::pair<int, int>* pairs, size_t first,
                            size_t last, double d0, double d0Squared, double* energy, double* force, SimdPath path) {
    // The 4-lane path takes the scalar pairs: on the AVX2-only EPYC they were faster than the 4-lane ones even
    // with the lanes built from scalars (a ring of 20 with half its 20 listed pairs touching: 126 against 176 ns;
    // all 20 touching: 82 against 92; a compressed ring of 100: 330 against 442), and a branch-free form of the
    // lanes (every lane computed, the ones not touching set to +0) was slower still (219 ns).
    if (path == SimdPath::Lanes8)
        addPairsVector<Lanes8>(pos, clamped, pairs, first, last, d0, d0Squared, energy, force);
    else {
        double sum = *energy;
        for (size_t p = first; p < last; p++)
            addPair(pos, clamped, pairs[p].first, pairs[p].second, d0, d0Squared, sum, force);
        *energy = sum;
    }
}

}  // namespace MagnetPlugin
