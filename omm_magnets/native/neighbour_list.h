/* NeighbourList: a Verlet list with a skin, the contact searches' one source of candidate pairs.
 *
 * Every pair (i < j) of centres 0..n-1 closer than `cutoff` is in pairs(), in increasing (i, j) order: the order
 * of the plain double loop, so a caller that tests each listed pair exactly visits the same pairs in the same
 * order as that loop and makes the same sums to the bit. The list holds the pairs closer than cutoff + skin when
 * it was built (skin = SKIN_FRACTION cutoff) and is rebuilt only when a centre has moved more than skin / 2 since
 * then, or the cutoff or n changed: a pair left out was at least cutoff + skin apart, and two centres that each
 * moved at most skin / 2 are still at least cutoff apart (LAMMPS's `neighbor skin` with `neigh_modify check yes`).
 * A non-finite position makes every check stale and the build test all pairs (a NaN distance lists no pair).
 *
 * The build bins the centres into cells at least cutoff + skin wide (made wider while the box would need more than
 * ~2n cells, so spheres spread far apart cost O(n) cells) and tests each centre against the 27 cells around it;
 * below `allPairsBelow` centres, or with a non-finite position, it tests all pairs.
 */
#ifndef MAGNET_NEIGHBOUR_LIST_H_
#define MAGNET_NEIGHBOUR_LIST_H_

#include "openmm/Vec3.h"

#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

namespace MagnetPlugin {

class NeighbourList {
public:
    /** The skin as a fraction of the cutoff. 0.1: a dense packing lists (1.1)^3 = 1.33x the pairs in contact, and a
     *  sphere must travel 5 % of the contact distance before the next build. */
    static constexpr double SKIN_FRACTION = 0.1;
    explicit NeighbourList(int allPairsBelow = 200) : allPairsBelow(allPairsBelow) {}

    /** The candidate pairs for these positions (rebuilt first if stale). */
    const std::vector<std::pair<int, int>>& update(const std::vector<OpenMM::Vec3>& pos, int n, double cutoff) {
        if (stale(pos, n, cutoff))
            build(pos, n, cutoff);
        return list;
    }

private:
    bool stale(const std::vector<OpenMM::Vec3>& pos, int n, double cutoff) const {
        if (n != builtN || cutoff != builtCutoff)
            return true;
        const double limit = 0.25 * skin * skin;       // (skin / 2)^2
        for (int i = 0; i < n; i++) {
            const OpenMM::Vec3 d = pos[i] - reference[i];
            if (!(d.dot(d) <= limit))                  // NaN is stale too
                return true;
        }
        return false;
    }

    void build(const std::vector<OpenMM::Vec3>& pos, int n, double cutoff) {
        builtN = n;
        builtCutoff = cutoff;
        skin = SKIN_FRACTION * cutoff;
        reference.assign(pos.begin(), pos.begin() + n);
        list.clear();
        if (n < 2 || !(cutoff > 0.0))
            return;
        const double reach = cutoff + skin;
        const double reach2 = reach * reach * (1.0 + 1e-12);
        if (n < allPairsBelow || !binCentres(pos, n, reach)) {
            for (int i = 0; i < n - 1; i++)
                for (int j = i + 1; j < n; j++)
                    addIfClose(pos, i, j, reach2);
            return;
        }
        for (int i = 0; i < n; i++) {
            const int cx = cellOf[i] / (dims[1] * dims[2]), cy = (cellOf[i] / dims[2]) % dims[1],
                      cz = cellOf[i] % dims[2];
            candidates.clear();
            for (int x = std::max(0, cx - 1); x <= std::min(dims[0] - 1, cx + 1); x++)
                for (int y = std::max(0, cy - 1); y <= std::min(dims[1] - 1, cy + 1); y++)
                    for (int z = std::max(0, cz - 1); z <= std::min(dims[2] - 1, cz + 1); z++) {
                        const int c = (x * dims[1] + y) * dims[2] + z;
                        for (int k = cellStart[c]; k < cellStart[c + 1]; k++)
                            if (sorted[k] > i)
                                candidates.push_back(sorted[k]);
                    }
            std::sort(candidates.begin(), candidates.end());
            for (int j : candidates)
                addIfClose(pos, i, j, reach2);
        }
    }

    inline void addIfClose(const std::vector<OpenMM::Vec3>& pos, int i, int j, double reach2) {
        const OpenMM::Vec3 r = pos[j] - pos[i];
        if (r.dot(r) < reach2)
            list.emplace_back(i, j);
    }

    /** Counting-sorts the centres into cells at least `width` wide; false if a position is not finite. */
    bool binCentres(const std::vector<OpenMM::Vec3>& pos, int n, double width) {
        OpenMM::Vec3 lo = pos[0], hi = pos[0];
        for (int i = 0; i < n; i++)
            for (int a = 0; a < 3; a++) {
                if (!std::isfinite(pos[i][a]))
                    return false;
                lo[a] = std::min(lo[a], pos[i][a]);
                hi[a] = std::max(hi[a], pos[i][a]);
            }
        // 1e-9 wider: the binning's rounding cannot put two centres closer than `width` two cells apart.
        width *= 1.0 + 1e-9;
        const double maxCells = 2.0 * n + 64;
        for (;;) {
            double total = 1.0;
            for (int a = 0; a < 3; a++)
                total *= std::floor((hi[a] - lo[a]) / width) + 1.0;
            if (total <= maxCells)
                break;
            width *= std::max(1.001, std::cbrt(total / maxCells));   // wider cells: still every pair, fewer cells
        }
        for (int a = 0; a < 3; a++)
            dims[a] = (int) (std::floor((hi[a] - lo[a]) / width) + 1.0);
        const int numCells = dims[0] * dims[1] * dims[2];
        cellOf.resize(n);
        cellStart.assign(numCells + 1, 0);
        for (int i = 0; i < n; i++) {
            int c[3];
            for (int a = 0; a < 3; a++)
                c[a] = std::min(dims[a] - 1, std::max(0, (int) std::floor((pos[i][a] - lo[a]) / width)));
            cellOf[i] = (c[0] * dims[1] + c[1]) * dims[2] + c[2];
            cellStart[cellOf[i] + 1]++;
        }
        for (int c = 0; c < numCells; c++)
            cellStart[c + 1] += cellStart[c];
        sorted.resize(n);
        std::vector<int> fill(cellStart.begin(), cellStart.end() - 1);
        for (int i = 0; i < n; i++)
            sorted[fill[cellOf[i]]++] = i;
        return true;
    }

    int allPairsBelow;
    int builtN = -1;
    double builtCutoff = 0.0, skin = 0.0;
    std::vector<OpenMM::Vec3> reference;
    std::vector<std::pair<int, int>> list;
    int dims[3] = {1, 1, 1};
    std::vector<int> cellOf, cellStart, sorted, candidates;
};

}  // namespace MagnetPlugin

#endif  // MAGNET_NEIGHBOUR_LIST_H_
