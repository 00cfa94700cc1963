/* The plugin's kernel arithmetic without OpenMM, for a build on another CPU (tests/test_native_targets.py builds
 * it for x86-64 and for aarch64, the latter run under qemu-aarch64-static, and compares the two).
 *
 * stdin:  n, then n centres (x y z), n unit dipoles (x y z), the contact distance d0; numbers as C's %a or decimal.
 * stdout: for each path (portable, avx2, avx512: the rows and the 4- and 8-lane tiles, simd_path.h), one line
 *         "dipole <path> U f_0x f_0y ... g_(n-1)z" (the energy, forces on the centres, forces on the dipoles,
 *         without the prefactor) and one line "contact <path> U f_0x ... f_(n-1)z" (all pairs i < j listed,
 *         none clamped), every number in %a (exact).
 */
#include "contact_pairs.h"
#include "dipole_pairs.h"

#include <cstdio>
#include <utility>
#include <vector>

using namespace MagnetPlugin;

int main() {
    int n = 0;
    if (std::scanf("%d", &n) != 1 || n < 1)
        return 2;
    std::vector<double> centres(3 * n), dipoles(3 * n);
    for (double& v : centres)
        if (std::scanf("%la", &v) != 1)
            return 2;
    for (double& v : dipoles)
        if (std::scanf("%la", &v) != 1)
            return 2;
    double d0 = 0.0;
    if (std::scanf("%la", &d0) != 1)
        return 2;
    std::vector<std::pair<int, int>> pairs;
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++)
            pairs.emplace_back(i, j);
    const std::vector<char> clamped(n, 0);
    std::printf("simd %s\n", simdBuildDescription());
    for (const char* level : {"portable", "avx2", "avx512"}) {
        const SimdPath path = parseSimdPath(level);
        std::vector<double> force(3 * n), dipoleForce(3 * n);
        const double energy = dipoleEnergyAndForces(n, centres.data(), dipoles.data(), force.data(), dipoleForce.data(),
                                                    path);
        std::printf("dipole %s %a", level, energy);
        for (double v : force)
            std::printf(" %a", v);
        for (double v : dipoleForce)
            std::printf(" %a", v);
        std::printf("\n");
        std::vector<double> contact(3 * n, 0.0);
        double contactEnergy = 0.0;
        accumulateContactPairs(centres.data(), clamped.data(), pairs.data(), 0, pairs.size(), d0,
                               d0 * d0 * (1.0 + 1e-12), &contactEnergy, contact.data(), path);
        std::printf("contact %s %a", level, contactEnergy);
        for (double v : contact)
            std::printf(" %a", v);
        std::printf("\n");
    }
    return 0;
}
