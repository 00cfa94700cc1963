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
 * position is not finite, all pairs are tested. Above `threadsAbove` spheres the cells are dealt out in fixed
 * blocks to the ReferencePlatform::PlatformData ThreadPool (the CPU platform's "Threads"), each thread with its own
 * force buffer, so a given configuration always gives the same sums.
 */
#include "openmm/Force.h"
#include "openmm/KernelImpl.h"
#include "openmm/KernelFactory.h"
#include "openmm/OpenMMException.h"
#include "openmm/Platform.h"
#include "openmm/System.h"
#include "openmm/Vec3.h"
#include "openmm/internal/ContextImpl.h"
#include "openmm/internal/ForceImpl.h"
#include "openmm/internal/ThreadPool.h"
#include "openmm/reference/ReferencePlatform.h"
#include "openmm/serialization/SerializationNode.h"
#include "openmm/serialization/SerializationProxy.h"

#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <string>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

using OpenMM::ContextImpl;
using OpenMM::Vec3;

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
    int getNumSpheres() const { return numSpheres; }
    double getStiffness() const { return stiffness; }
    double getContactDistance() const { return contactDistance; }
    const std::vector<int>& getClamped() const { return clamped; }
    const std::string& getStiffnessParameter() const { return stiffnessParameter; }
    const std::string& getDistanceParameter() const { return distanceParameter; }
    int allPairsBelow = 200;    // fewer spheres than this: test all pairs (cheaper than binning)
    int threadsAbove = 4096;    // more spheres than this: split the search over the thread pool
    bool usesPeriodicBoundaryConditions() const override { return false; }
protected:
    OpenMM::ForceImpl* createImpl() const override;
private:
    int numSpheres;
    double stiffness, contactDistance;
    std::vector<int> clamped;
    std::string stiffnessParameter, distanceParameter;
};

class CalcMagnetHertzContactForceKernel : public OpenMM::KernelImpl {
public:
    static std::string Name() { return "CalcMagnetHertzContactForce"; }
    CalcMagnetHertzContactForceKernel(std::string name, const OpenMM::Platform& platform)
        : KernelImpl(name, platform) {}
    virtual void initialize(const OpenMM::System& system, const MagnetHertzContactForce& force) = 0;
    virtual double execute(ContextImpl& context, bool includeForces, bool includeEnergy) = 0;
};

class MagnetHertzContactForceImpl : public OpenMM::ForceImpl {
public:
    explicit MagnetHertzContactForceImpl(const MagnetHertzContactForce& owner) : owner(owner) {}
    void initialize(ContextImpl& context) override {
        const OpenMM::System& system = context.getSystem();
        if (system.getNumParticles() < owner.getNumSpheres())
            throw OpenMM::OpenMMException("MagnetHertzContactForce: the System needs at least n particles "
                                          "(centres 0..n-1)");
        kernel = context.getPlatform().createKernel(CalcMagnetHertzContactForceKernel::Name(), context);
        kernel.getAs<CalcMagnetHertzContactForceKernel>().initialize(system, owner);
    }
    const OpenMM::Force& getOwner() const override { return owner; }
    void updateContextState(ContextImpl& context, bool& forcesInvalid) override {}
    double calcForcesAndEnergy(ContextImpl& context, bool includeForces, bool includeEnergy, int groups) override {
        if ((groups & (1 << owner.getForceGroup())) == 0)
            return 0.0;
        return kernel.getAs<CalcMagnetHertzContactForceKernel>().execute(context, includeForces, includeEnergy);
    }
    std::map<std::string, double> getDefaultParameters() override {
        return {{owner.getStiffnessParameter(), owner.getStiffness()},
                {owner.getDistanceParameter(), owner.getContactDistance()}};
    }
    std::vector<std::string> getKernelNames() override { return {CalcMagnetHertzContactForceKernel::Name()}; }
private:
    const MagnetHertzContactForce& owner;
    OpenMM::Kernel kernel;
};

OpenMM::ForceImpl* MagnetHertzContactForce::createImpl() const { return new MagnetHertzContactForceImpl(*this); }

/** What one thread sums: delta^{5/2} (times 0.4 k later) and delta^{3/2} r_hat (times k later) per centre. */
struct ContactSums {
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

static const bool HAS_AVX512_CONTACT = __builtin_cpu_supports("avx512f") && std::getenv("OMM_MAGNETS_NO_AVX512") == nullptr;

/** The kernel for the CPU and Reference platforms (positions and forces of ReferencePlatform::PlatformData). */
class CpuCalcMagnetHertzContactForceKernel : public CalcMagnetHertzContactForceKernel {
public:
    CpuCalcMagnetHertzContactForceKernel(std::string name, const OpenMM::Platform& platform)
        : CalcMagnetHertzContactForceKernel(name, platform) {}

    void initialize(const OpenMM::System& system, const MagnetHertzContactForce& force) override {
        n = force.getNumSpheres();
        stiffnessParameter = force.getStiffnessParameter();
        distanceParameter = force.getDistanceParameter();
        allPairsBelow = force.allPairsBelow;
        threadsAbove = force.threadsAbove;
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
        const int numThreads = n > threadsAbove ? std::max(1, data->threads.getNumThreads()) : 1;
        sums.resize(numThreads);
        for (auto& s : sums) {
            s.energy = 0.0;
            s.force.assign(n, Vec3());
        }
        const double d0Squared = d0 * d0 * (1.0 + 1e-12);
        if (n < allPairsBelow || !binCentres(pos, d0)) {
            allPairs(pos, d0, d0Squared, sums[0]);
        } else if (numThreads == 1) {
            searchCells(pos, d0, d0Squared, 0, 1, sums[0]);
        } else {
            data->threads.execute([&](OpenMM::ThreadPool& pool, int thread) {
                searchCells(pos, d0, d0Squared, thread, numThreads, sums[thread]);
            });
            data->threads.waitForThreads();
        }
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
    /** Every pair (i < j) in order; with AVX-512 a vector test of 8 distances at a time finds the candidates, which
     *  addPair then decides exactly (the filter's threshold is wider, so it never drops a contact): the same pairs
     *  in the same order as the plain double loop, hence the same sums to the bit. */
    void allPairs(const std::vector<Vec3>& pos, double d0, double d0Squared, ContactSums& out) {
        if (!HAS_AVX512_CONTACT) {
            for (int i = 0; i < n - 1; i++)
                for (int j = i + 1; j < n; j++)
                    addPair(pos, clamped, i, j, d0, d0Squared, out);
            return;
        }
        sx.resize(n);
        sy.resize(n);
        sz.resize(n);
        for (int i = 0; i < n; i++) {
            sx[i] = pos[i][0];
            sy[i] = pos[i][1];
            sz[i] = pos[i][2];
        }
        for (int i = 0; i < n - 1; i++)
            candidatesAvx512(pos, i, d0, d0Squared, out);
    }

    __attribute__((target("avx512f")))
    void candidatesAvx512(const std::vector<Vec3>& pos, int i, double d0, double d0Squared, ContactSums& out) {
        const __m512d xi = _mm512_set1_pd(sx[i]), yi = _mm512_set1_pd(sy[i]), zi = _mm512_set1_pd(sz[i]);
        const __m512d limit = _mm512_set1_pd(d0Squared * (1.0 + 1e-6));
        for (int j = i + 1; j < n; j += 8) {
            const int rem = n - j;
            const __mmask8 valid = rem >= 8 ? 0xFF : (__mmask8) ((1u << rem) - 1);
            const __m512d rx = _mm512_sub_pd(_mm512_maskz_loadu_pd(valid, sx.data() + j), xi);
            const __m512d ry = _mm512_sub_pd(_mm512_maskz_loadu_pd(valid, sy.data() + j), yi);
            const __m512d rz = _mm512_sub_pd(_mm512_maskz_loadu_pd(valid, sz.data() + j), zi);
            const __m512d r2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(rx, rx), _mm512_mul_pd(ry, ry)),
                                             _mm512_mul_pd(rz, rz));
            unsigned hits = _mm512_mask_cmp_pd_mask(valid, r2, limit, _CMP_LT_OQ);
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

    int n = 0, allPairsBelow = 200, threadsAbove = 4096;
    std::string stiffnessParameter, distanceParameter;
    std::vector<char> clamped;
    std::vector<ContactSums> sums;
    int dims[3] = {1, 1, 1};
    Vec3 origin;
    double cellWidth = 1.0;
    std::vector<int> cellOf, cellStart, sorted;
    std::vector<double> sx, sy, sz;      // structure-of-arrays centres for the vector all-pairs filter
};

class MagnetContactKernelFactory : public OpenMM::KernelFactory {
public:
    OpenMM::KernelImpl* createKernelImpl(std::string name, const OpenMM::Platform& platform,
                                         ContextImpl& context) const override {
        if (name == CalcMagnetHertzContactForceKernel::Name())
            return new CpuCalcMagnetHertzContactForceKernel(name, platform);
        throw OpenMM::OpenMMException("MagnetContactKernelFactory: unknown kernel " + name);
    }
};

class MagnetHertzContactForceProxy : public OpenMM::SerializationProxy {
public:
    MagnetHertzContactForceProxy() : SerializationProxy("MagnetHertzContactForce") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const auto& force = *reinterpret_cast<const MagnetHertzContactForce*>(object);
        node.setIntProperty("version", 1);
        node.setIntProperty("forceGroup", force.getForceGroup());
        node.setStringProperty("name", force.getName());
        node.setIntProperty("numSpheres", force.getNumSpheres());
        node.setDoubleProperty("stiffness", force.getStiffness());
        node.setDoubleProperty("contactDistance", force.getContactDistance());
        node.setStringProperty("stiffnessParameter", force.getStiffnessParameter());
        node.setStringProperty("distanceParameter", force.getDistanceParameter());
        node.setIntProperty("allPairsBelow", force.allPairsBelow);
        node.setIntProperty("threadsAbove", force.threadsAbove);
        OpenMM::SerializationNode& clamped = node.createChildNode("Clamped");
        for (int i : force.getClamped())
            clamped.createChildNode("Sphere").setIntProperty("index", i);
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        if (node.getIntProperty("version") != 1)
            throw OpenMM::OpenMMException("MagnetHertzContactForce: unsupported serialization version");
        std::vector<int> clamped;
        for (const auto& child : node.getChildren())
            if (child.getName() == "Clamped")
                for (const auto& sphere : child.getChildren())
                    clamped.push_back(sphere.getIntProperty("index"));
        auto* force = new MagnetHertzContactForce(
            node.getIntProperty("numSpheres"), node.getDoubleProperty("stiffness"),
            node.getDoubleProperty("contactDistance"), clamped, node.getStringProperty("stiffnessParameter", "k_hertz"),
            node.getStringProperty("distanceParameter", "d0"));
        force->allPairsBelow = node.getIntProperty("allPairsBelow", 32);
        force->threadsAbove = node.getIntProperty("threadsAbove", 4096);
        force->setForceGroup(node.getIntProperty("forceGroup", 0));
        force->setName(node.getStringProperty("name", "MagnetHertzContactForce"));
        return force;
    }
};

/** Called by the library's hooks in magnet_dipole_force.cpp. */
void registerContactKernelFactory(OpenMM::Platform& platform) {
    platform.registerKernelFactory(CalcMagnetHertzContactForceKernel::Name(), new MagnetContactKernelFactory());
}

void registerContactSerializationProxy() {
    OpenMM::SerializationProxy::registerProxy(typeid(MagnetHertzContactForce), new MagnetHertzContactForceProxy());
}

}  // namespace MagnetPlugin
