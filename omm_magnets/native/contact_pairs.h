/* The arithmetic of the Hertz sphere-sphere contact on plain arrays (no OpenMM): what MagnetHertzContactForce's
 * kernel (magnet_contact_force.cpp) runs on its listed pairs, and what a driver built for another CPU runs alike.
 *
 * For a pair (i, j), r = |x_j - x_i|, delta = d0 - r:  U / k = (2/5) delta^{5/2} summed (the caller multiplies by
 * 0.4 k), F_j = -F_i = k delta^{3/2} (x_j - x_i) / r (zero when r = 0); only pairs with delta > 0 and not both clamped.
 */
#ifndef MAGNET_CONTACT_PAIRS_H_
#define MAGNET_CONTACT_PAIRS_H_

#include "simd_path.h"

#include <cstddef>
#include <utility>

namespace MagnetPlugin {

/** Adds delta^{5/2} of the pairs first..last-1 of `pairs` (each (i, j), i < j) to *energy and delta^{3/2} r / r to
 *  force[3 j ..] (subtracted from force[3 i ..]); `pos` and `force` are 3 doubles a centre, `clamped` one char a
 *  centre. `d0Squared` (a hair above d0^2) rejects cheaply; the exact test delta > 0 decides. Every path gives the
 *  same sums to the bit: the 8-lane one ("avx512") takes the square roots and the division of 8 pairs in one
 *  instruction each (correctly rounded, as the scalar ones), every other operation is the scalar code's in its order
 *  without fused multiply-adds, and the sums are taken pair by pair in list order; "avx2" and "portable" run the
 *  scalar pairs (measured faster on an AVX2 CPU: contact_pairs.cpp). */
void accumulateContactPairs(const double* pos, const char* clamped, const std::pair<int, int>* pairs, size_t first,
                            size_t last, double d0, double d0Squared, double* energy, double* force, SimdPath path);

}  // namespace MagnetPlugin

#endif  // MAGNET_CONTACT_PAIRS_H_
