/* The arithmetic of the all-pairs point-dipole force, on plain arrays (no OpenMM): what MagnetDipoleForce's kernel
 * (magnet_dipole_force.cpp) runs, and what a driver built for another CPU (tests/native_driver) runs alike.
 *
 * With r = x_j - x_i, a = m_i.m_j, b = m_i.r, c = m_j.r, for all pairs i < j:
 *
 *     U / k   = sum [ a / r^3 - 3 b c / r^5 ]
 *     dU/dr   = k [ -3 a r / r^5 - 3 (c m_i + b m_j) / r^5 + 15 b c r / r^7 ]   (force on j is -dU/dr, on i +dU/dr)
 *     dU/dm_i = k [ m_j / r^3 - 3 c r / r^5 ],   dU/dm_j = k [ m_i / r^3 - 3 b r / r^5 ]
 *
 * Lengths in any unit (omm-magnets: mm), the energy and forces without the prefactor k.
 */
#ifndef MAGNET_DIPOLE_PAIRS_H_
#define MAGNET_DIPOLE_PAIRS_H_

#include "simd_path.h"

#include <cstddef>
#include <vector>

namespace MagnetPlugin {

/** Structure-of-arrays copy of the centres and dipoles (filled once per evaluation) and one thread's force sums:
 *  six columns of `stride` doubles in one block, so clearing them is one fill (six were 4 % of a 20-sphere step). */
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

/** The arrays' length for n spheres on `path`: n for the portable rows; for the tiles of width W, full blocks of W
 *  and a half block of W/2 where the last spheres fit one (n = 20, W = 8: 8 + 8 + 4). */
int dipolePaddedLength(int n, SimdPath path);

/** Fills the padding spheres n..stride-1: dipole zero (so every pair term with a real sphere is exactly zero) and
 *  centres on the x axis beyond every real centre, 3 apart (so no pair distance is zero or tiny). */
void fillDipolePadding(DipoleArrays& spheres, int n);

/** The units of work the threads are dealt: rows i (portable) or tile rows of W spheres. */
int dipoleWorkRows(int n, int stride, SimdPath path);

/** Energy (without k) of share `thread` of `numThreads`; forces (without k) added into `sums` (its columns x, y, z:
 *  the centres; mx, my, mz: the dipoles). `spheres` filled for n spheres and padded (dipolePaddedLength,
 *  fillDipolePadding). The rows are dealt out boustrophedon (0, 1, ..., T-1, T-1, ..., 0, ...), so the triangle's
 *  work is balanced and every share is fixed: the sums are the same from call to call. */
double accumulateDipolePairs(const DipoleArrays& spheres, int n, int thread, int numThreads, DipoleArrays& sums,
                             SimdPath path);

/** The whole sum on one thread, plain arrays in and out: `centres` and `dipoles` 3 n doubles (x0 y0 z0 x1 ...),
 *  the forces on the centres into `force` and on the dipoles into `dipoleForce` (3 n each, overwritten); returns
 *  U / k. */
double dipoleEnergyAndForces(int n, const double* centres, const double* dipoles, double* force, double* dipoleForce,
                             SimdPath path);

}  // namespace MagnetPlugin

#endif  // MAGNET_DIPOLE_PAIRS_H_
