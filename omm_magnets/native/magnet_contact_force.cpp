/* MagnetHertzContactForce: the Hertz sphere-sphere contact of omm-magnets as an OpenMM plugin Force.
 *
 * For the centres 0..n-1 (orientation particles n..2n-1 are not touched), with r = |x_j - x_i|:
 *
 *     U = sum_{i<j, not both clamped} (2/5) k delta^{5/2},   delta = max(0, d0 - r)
 *     F_j = -F_i = k delta^{3/2} (x_j - x_i) / r                (zero when r = 0, as OpenMM's bonds do)
 *
 * exactly the energy and forces of forces.hertz_contact_force (a CustomBondForce over all pairs), in double precision.
 * k and d0 are context global parameters (default names "k_hertz" and "d0", the custom force's), so
 * Context.setParameter changes them; the pair search is redone at every evaluation with the current d0.
 *
 * Pair search: only pairs closer than d0 contribute, so the centres are binned into a cell list whose cells are at
 * least d0 wide (slightly wider, so that rounding in the binning can never separate a contact pair by two cells);
 * each pair in the same or adjacent cells is visited once (own cell plus the 13 "forward" neighbours) and tested
 * exactly. When the bounding box would need more than ~2n cells (spheres spread far apart) the cells are made
 * wider: fewer cells, more candidates, still every pair closer than d0. Below `allPairsBelow` spheres, or if a
 * position is not finite, all pairs are tested. Above `threadsAbove` spheres the work is split over the Force's
 * own threads (`threads`, 0 = every core; KernelThreads in magnet_plugin.h): the rows of the all-pairs triangle
 * boustrophedon, the cells in fixed blocks, each thread with its own force buffer, summed in thread order, so a
 * given configuration and thread count always give the same sums.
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

/** Spheres above which the search is split over the threads, unless the Force says otherwise (Python's
 *  THREADS_ABOVE, which writes it: measured, a second thread did not gain below; docs/native_integrator.md). */
constexpr int DEFAULT_THREADS_ABOVE = 20000;

/** The Force: n spheres, k (N/mm^1.5), d0 (mm), the clamped spheres, the parameter names and search settings. */
class MagnetHertzContactForce : public OpenMM::Force {
public:
    MagnetHertzContactForce(int numSpheres, double stiffness, double contactDistance, std::vector<int> clamped,
                            const std::string& stiffnessParameter = "k_hertz",
                            const std::string& distanceParameter = "d0")
        : numSpheres(numSpheres), stiffness(stiffness), contactDistance(contactDistance), clamped(clamped),
          stiffnessParameter(stiffnessParameter), distanceParameter(distanceParameter) {
        if (numSpheres < 0)
            throw OpenMM::OpenMMException("MagnetHertzContactForce: numSpheres must be >= 0");
        for (int i : clamped)
            if (i < 0 || i >= numSpheres)
                throw OpenMM::OpenMMException("MagnetHertzContactForce: clamped sphere index out of range");
        setName("MagnetHertzContactForce");
    }
    static std::string kernelName() { return "CalcMagnetHertzContactForce"; }
    int getNumSpheres() const { return numSpheres; }
    double getStiffness() const { return stiffness; }
    double getContactDistance() const { return contactDistance; }
    const std::vector<int>& getClamped() const { return clamped; }
    const std::string& getStiffnessParameter() const { return stiffnessParameter; }
    const std::string& getDistanceParameter() const { return distanceParameter; }
    int allPairsBelow = 200;    // fewer spheres than this: test all pairs (cheaper than binning)
    int threadsAbove = DEFAULT_THREADS_ABOVE;   // more spheres than this: split the search over the threads
    int getThreads() const { return threads; }
    void setThreads(int value) {
        if (value < 0)
            throw OpenMM::OpenMMException("MagnetHertzContactForce: threads must be >= 0 (0 = every core)");
        threads = value;
    }
    std::map<std::string, double> defaultParameters() const {
        return {{stiffnessParameter, stiffness}, {distanceParameter, contactDistance}};
    }
    bool usesPeriodicBoundaryConditions() const override { return false; }
protected:
    OpenMM::ForceImpl* createImpl() const override {
        return new PluginForceImpl<MagnetHertzContactForce>(*this, numSpheres, "n particles (centres 0..n-1)");
    }
private:
    int threads = 0;
    int numSpheres;
    double stiffness, contactDistance;
    std::vector<int> clamped;
    std::string stiffnessParameter, distanceParameter;
};

/** What one thread sums: delta^{5/2} (times 0.4 k later) and delta^{3/2} r_hat (times k later) per centre.
 *  A cache line of its own: the threads add to `energy` pair by pair, and two sums sharing a line made two threads
 *  slower than one (N = 400 ring: 0.69x). */
struct alignas(64) ContactSums {
    double energy = 0.0;
    std::vector<Vec3> force;
};

/** Adds the pair (i, j) if it overlaps and is not a clamped-clamped pair. `d0Squared` rejects cheaply, with a
 *  margin so that the exact test `delta > 0` decides every pair near the contact distance. */
static inline void addPair(const std::vector<Vec3>& pos, const std::vector<char>& clamped, int i, int j,
                           double d0, double d0Squared, ContactSums& sums) {
    const Vec3 r = pos[j] - pos[i];
    const double r2 = r.dot(r);
    if (!(r2 < d0Squared) || (clamped[i] && clamped[j]))
        return;
    const double distance = std::sqrt(r2);
    const double delta = d0 - distance;
    if (!(delta > 0.0))
        return;
    const double root = std::sqrt(delta);
    sums.energy += delta * delta * root;
    if (distance > 0.0) {
        const Vec3 f = r * (delta * root / distance);
        sums.force[j] += f;
        sums.force[i] -= f;
    }
}

/** The kernel for the CPU and Reference platforms (positions and forces of ReferencePlatform::PlatformData). */
class CpuCalcMagnetHertzContactForceKernel : public ForceKernel<MagnetHertzContactForce> {
public:
    CpuCalcMagnetHertzContactForceKernel(std::string name, const OpenMM::Platform& platform)
        : ForceKernel<MagnetHertzContactForce>(name, platform) {}

    void initialize(const OpenMM::System& system, const MagnetHertzContactForce& force) override {
        n = force.getNumSpheres();
        stiffnessParameter = force.getStiffnessParameter();
        distanceParameter = force.getDistanceParameter();
        allPairsBelow = force.allPairsBelow;
        threadsAbove = force.threadsAbove;
        threads.setRequested(force.getThreads());
        clamped.assign(n, 0);
        for (int i : force.getClamped())
            clamped[i] = 1;
    }

    double execute(ContextImpl& context, bool includeForces, bool includeEnergy) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& pos = *data->positions;
        const double k = context.getParameter(stiffnessParameter);
        const double d0 = context.getParameter(distanceParameter);
        if (n < 2 || !(d0 > 0.0))
            return 0.0;       // no pair can overlap (r >= 0 >= d0)
        const int numThreads = n > threadsAbove ? std::max(1, std::min(threads.size(), n / 2)) : 1;
        sums.resize(numThreads);          // the same count at every call (n is fixed): no allocation after the first
        const double d0Squared = d0 * d0 * (1.0 + 1e-12);
        const bool cells = n >= allPairsBelow && binCentres(pos, d0);
        if (!cells)
            copyCentres(pos);
        threads.run(numThreads, [&](int thread) {
            ContactSums& out = sums[thread];
            out.energy = 0.0;
            out.force.assign(n, Vec3());
            if (cells)
                searchCells(pos, d0, d0Squared, thread, numThreads, out);
            else
                allPairs(pos, d0, d0Squared, thread, numThreads, out);
        });
        double energy = 0.0;
        std::vector<Vec3>& forces = *data->forces;
        for (const auto& s : sums) {
            energy += s.energy;
            if (includeForces)
                for (int i = 0; i < n; i++)
                    forces[i] += s.force[i] * k;
        }
        return includeEnergy ? 0.4 * k * energy : 0.0;
    }

private:
    void copyCentres(const std::vector<Vec3>& pos) {
        sx.resize(n);
        sy.resize(n);
        sz.resize(n);
        for (int i = 0; i < n; i++) {
            sx[i] = pos[i][0];
            sy[i] = pos[i][1];
            sz[i] = pos[i][2];
        }
    }

    /** The pairs (i, j > i) of the rows i of one thread (boustrophedon, as the dipole force deals them), in order;
     *  with AVX-512 or AVX2 a vector test of 8 or 4 distances at a time finds the candidates, which addPair then
     *  decides exactly (the filter's threshold is wider, so it never drops a contact): the same pairs in the same
     *  order as the plain double loop, hence the same sums to the bit. */
    void allPairs(const std::vector<Vec3>& pos, double d0, double d0Squared, int thread, int numThreads,
                  ContactSums& out) const {
        const int period = 2 * numThreads;
        for (int i = 0; i < n - 1; i++) {
            const int slot = i % period;
            if (slot != thread && slot != period - 1 - thread)
                continue;
            if (useAvx512())
                candidatesAvx512(pos, i, d0, d0Squared, out);
            else if (useAvx2())
                candidatesAvx2(pos, i, d0, d0Squared, out);
            else
                for (int j = i + 1; j < n; j++)
                    addPair(pos, clamped, i, j, d0, d0Squared, out);
        }
    }

    __attribute__((target("avx512f")))
    void candidatesAvx512(const std::vector<Vec3>& pos, int i, double d0, double d0Squared, ContactSums& out) const {
        avx512ContactCandidates(sx.data(), sy.data(), sz.data(), n, i, d0Squared,
                                [&](int j) { addPair(pos, clamped, i, j, d0, d0Squared, out); });
    }

    __attribute__((target("avx2")))
    void candidatesAvx2(const std::vector<Vec3>& pos, int i, double d0, double d0Squared, ContactSums& out) const {
        const __m256d xi = _mm256_set1_pd(sx[i]), yi = _mm256_set1_pd(sy[i]), zi = _mm256_set1_pd(sz[i]);
        const __m256d limit = _mm256_set1_pd(d0Squared * (1.0 + 1e-6));
        const __m256i lane = _mm256_set_epi64x(3, 2, 1, 0);
        for (int j = i + 1; j < n; j += 4) {
            const __m256i valid = _mm256_cmpgt_epi64(_mm256_set1_epi64x(n - j), lane);
            const __m256d rx = _mm256_sub_pd(_mm256_maskload_pd(sx.data() + j, valid), xi);
            const __m256d ry = _mm256_sub_pd(_mm256_maskload_pd(sy.data() + j, valid), yi);
            const __m256d rz = _mm256_sub_pd(_mm256_maskload_pd(sz.data() + j, valid), zi);
            const __m256d r2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(rx, rx), _mm256_mul_pd(ry, ry)),
                                             _mm256_mul_pd(rz, rz));
            const __m256d close = _mm256_and_pd(_mm256_cmp_pd(r2, limit, _CMP_LT_OQ), _mm256_castsi256_pd(valid));
            unsigned hits = (unsigned) _mm256_movemask_pd(close);
            while (hits) {
                const int lane = __builtin_ctz(hits);
                hits &= hits - 1;
                addPair(pos, clamped, i, j + lane, d0, d0Squared, out);
            }
        }
    }

    /** Counting-sorts the centres into cells at least d0 wide; false (use all pairs) if a position is not finite. */
    bool binCentres(const std::vector<Vec3>& pos, double d0) {
        Vec3 lo = pos[0], hi = pos[0];
        for (int i = 0; i < n; i++)
            for (int a = 0; a < 3; a++) {
                if (!std::isfinite(pos[i][a]))
                    return false;
                lo[a] = std::min(lo[a], pos[i][a]);
                hi[a] = std::max(hi[a], pos[i][a]);
            }
        // 1e-9 wider than d0: binning rounding (~1e-16 per cell index) cannot put a contact pair two cells apart.
        double width = d0 * (1.0 + 1e-9);
        const double maxCells = 2.0 * n + 64;
        for (;;) {
            double total = 1.0;
            for (int a = 0; a < 3; a++)
                total *= std::floor((hi[a] - lo[a]) / width) + 1.0;
            if (total <= maxCells)
                break;
            width *= std::max(1.001, std::cbrt(total / maxCells));   // wider cells: still exact, fewer of them
        }
        for (int a = 0; a < 3; a++)
            dims[a] = (int) (std::floor((hi[a] - lo[a]) / width) + 1.0);
        origin = lo;
        cellWidth = width;
        const int numCells = dims[0] * dims[1] * dims[2];
        cellOf.resize(n);
        cellStart.assign(numCells + 1, 0);
        for (int i = 0; i < n; i++) {
            cellOf[i] = cellIndex(pos[i]);
            cellStart[cellOf[i] + 1]++;
        }
        for (int c = 0; c < numCells; c++)
            cellStart[c + 1] += cellStart[c];
        sorted.resize(n);
        std::vector<int> fill(cellStart.begin(), cellStart.end() - 1);
        for (int i = 0; i < n; i++)
            sorted[fill[cellOf[i]]++] = i;     // ascending sphere index within each cell
        return true;
    }

    int cellIndex(const Vec3& x) const {
        int c[3];
        for (int a = 0; a < 3; a++)
            c[a] = std::min(dims[a] - 1, std::max(0, (int) std::floor((x[a] - origin[a]) / cellWidth)));
        return (c[0] * dims[1] + c[1]) * dims[2] + c[2];
    }

    /** Pairs in the same cell and with the 13 forward neighbour cells, for the cells of blocks thread, thread+T, ... */
    void searchCells(const std::vector<Vec3>& pos, double d0, double d0Squared, int thread, int numThreads,
                     ContactSums& out) const {
        static const int forward[13][3] = {{0, 0, 1}, {0, 1, -1}, {0, 1, 0}, {0, 1, 1}, {1, -1, -1}, {1, -1, 0},
                                           {1, -1, 1}, {1, 0, -1}, {1, 0, 0}, {1, 0, 1}, {1, 1, -1}, {1, 1, 0},
                                           {1, 1, 1}};
        const int numCells = dims[0] * dims[1] * dims[2];
        const int block = 16;
        for (int first = thread * block; first < numCells; first += numThreads * block) {
            for (int c = first; c < std::min(numCells, first + block); c++) {
                const int begin = cellStart[c], end = cellStart[c + 1];
                if (begin == end)
                    continue;
                const int cx = c / (dims[1] * dims[2]), cy = (c / dims[2]) % dims[1], cz = c % dims[2];
                for (int p = begin; p < end; p++)
                    for (int q = p + 1; q < end; q++)
                        addPair(pos, clamped, sorted[p], sorted[q], d0, d0Squared, out);
                for (const auto& step : forward) {
                    const int x = cx + step[0], y = cy + step[1], z = cz + step[2];
                    if (x >= dims[0] || y < 0 || y >= dims[1] || z < 0 || z >= dims[2])
                        continue;
                    const int other = (x * dims[1] + y) * dims[2] + z;
                    for (int p = begin; p < end; p++)
                        for (int q = cellStart[other]; q < cellStart[other + 1]; q++)
                            addPair(pos, clamped, sorted[p], sorted[q], d0, d0Squared, out);
                }
            }
        }
    }

    int n = 0, allPairsBelow = 200, threadsAbove = DEFAULT_THREADS_ABOVE;
    KernelThreads threads;
    std::string stiffnessParameter, distanceParameter;
    std::vector<char> clamped;
    std::vector<ContactSums> sums;
    int dims[3] = {1, 1, 1};
    Vec3 origin;
    double cellWidth = 1.0;
    std::vector<int> cellOf, cellStart, sorted;
    std::vector<double> sx, sy, sz;      // structure-of-arrays centres for the vector all-pairs filter
};

class MagnetHertzContactForceProxy : public OpenMM::SerializationProxy {
public:
    MagnetHertzContactForceProxy() : SerializationProxy("MagnetHertzContactForce") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const auto& force = *reinterpret_cast<const MagnetHertzContactForce*>(object);
        serializeForceHeader(force, node);
        node.setDoubleProperty("stiffness", force.getStiffness());
        node.setDoubleProperty("contactDistance", force.getContactDistance());
        node.setStringProperty("stiffnessParameter", force.getStiffnessParameter());
        node.setStringProperty("distanceParameter", force.getDistanceParameter());
        node.setIntProperty("allPairsBelow", force.allPairsBelow);
        node.setIntProperty("threadsAbove", force.threadsAbove);
        serializeIndices(node, force.getClamped());
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        checkSerializationVersion(node, "MagnetHertzContactForce");
        const std::vector<int> clamped = deserializeIndices(node);
        auto* force = new MagnetHertzContactForce(
            node.getIntProperty("numSpheres"), node.getDoubleProperty("stiffness"),
            node.getDoubleProperty("contactDistance"), clamped, node.getStringProperty("stiffnessParameter", "k_hertz"),
            node.getStringProperty("distanceParameter", "d0"));
        force->allPairsBelow = node.getIntProperty("allPairsBelow", 32);
        force->threadsAbove = node.getIntProperty("threadsAbove", DEFAULT_THREADS_ABOVE);
        return deserializedForce(force, node, "MagnetHertzContactForce");
    }
};

/** Called by the library's hooks in magnet_dipole_force.cpp. */
void registerContactKernelFactory(OpenMM::Platform& platform) {
    registerSingleKernel<MagnetHertzContactForce, CpuCalcMagnetHertzContactForceKernel>(platform);
}

void registerContactSerializationProxy() {
    registerForceProxy<MagnetHertzContactForce, MagnetHertzContactForceProxy>();
}

}  // namespace MagnetPlugin
