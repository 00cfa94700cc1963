/* MagnetHertzContactForce: the Hertz sphere-sphere contact of omm-magnets as an OpenMM plugin Force.
 *
 * For the centres 0..n-1 (orientation particles n..2n-1 are not touched), with r = |x_j - x_i|:
 *
 *     U = sum_{i<j, not both clamped} (2/5) k delta^{5/2},   delta = max(0, d0 - r)
 *     F_j = -F_i = k delta^{3/2} (x_j - x_i) / r                (zero when r = 0, as OpenMM's bonds do)
 *
 * exactly the energy and forces of forces.hertz_contact_force (a CustomBondForce over all pairs), in double precision.
 * k and d0 are context global parameters (default names "k_hertz" and "d0", the custom force's), so
 * Context.setParameter changes them (a new d0 rebuilds the pair list).
 *
 * Pair search: only pairs closer than d0 contribute. A Verlet list with a skin (NeighbourList, neighbour_list.h:
 * rebuilt only when a centre has moved more than 5 % of d0, or d0 changed) gives every such pair in increasing
 * (i, j) order, and each is tested exactly: the same pairs in the same order as the plain double loop, so the same
 * sums to the bit for any n. The build tests all pairs below `allPairsBelow` spheres (or if a position is not
 * finite) and uses a cell list above. Above `threadsAbove` spheres the listed pairs are split into contiguous
 * blocks over the Force's own threads (`threads`, 0 = every core; KernelThreads in plugin_support.h), each thread
 * with its own force buffer, summed in thread order, so a given configuration and thread count always give the
 * same sums. The pairs' arithmetic is contact_pairs.cpp (vector or scalar: simd.h; the same sums either way).
 */
#include "contact_pairs.h"
#include "magnet_forces.h"
#include "neighbour_list.h"
#include "plugin_support.h"

#include "openmm/Vec3.h"
#include "openmm/reference/ReferencePlatform.h"
#include "openmm/serialization/SerializationProxy.h"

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
    int allPairsBelow = 200;    // fewer spheres than this: build the pair list from all pairs (cheaper than binning)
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
    static_assert(sizeof(Vec3) == 3 * sizeof(double), "contact_pairs.cpp reads a Vec3 array as 3 doubles a centre");
    double energy = 0.0;
    std::vector<Vec3> force;
};

/** The kernel for the CPU and Reference platforms (positions and forces of ReferencePlatform::PlatformData). */
class CpuCalcMagnetHertzContactForceKernel : public ForceKernel<MagnetHertzContactForce> {
public:
    CpuCalcMagnetHertzContactForceKernel(std::string name, const OpenMM::Platform& platform)
        : ForceKernel<MagnetHertzContactForce>(name, platform) {}

    void initialize(const OpenMM::System& system, const MagnetHertzContactForce& force) override {
        n = force.getNumSpheres();
        stiffnessParameter = ParameterReader(force.getStiffnessParameter());
        distanceParameter = ParameterReader(force.getDistanceParameter());
        neighbours = NeighbourList(force.allPairsBelow);
        threadsAbove = force.threadsAbove;
        threads.setRequested(force.getThreads());
        path = simdPath();
        clamped.assign(n, 0);
        for (int i : force.getClamped())
            clamped[i] = 1;
    }

    double execute(ContextImpl& context, bool includeForces, bool includeEnergy) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& pos = *data->positions;
        const double k = stiffnessParameter(context);
        const double d0 = distanceParameter(context);
        if (n < 2 || !(d0 > 0.0))
            return 0.0;       // no pair can overlap (r >= 0 >= d0)
        const std::vector<std::pair<int, int>>& candidates = neighbours.update(pos, n, d0);
        const int numThreads = n > threadsAbove ? std::max(1, std::min(threads.size(), n / 2)) : 1;
        sums.resize(numThreads);          // the same count at every call (n is fixed): no allocation after the first
        const double d0Squared = d0 * d0 * (1.0 + 1e-12);
        const size_t count = candidates.size();
        threads.run(numThreads, [&](int thread) {
            ContactSums& out = sums[thread];
            out.energy = 0.0;
            out.force.assign(n, Vec3());
            const size_t first = count * thread / numThreads, last = count * (thread + 1) / numThreads;
            accumulateContactPairs(reinterpret_cast<const double*>(pos.data()), clamped.data(), candidates.data(),
                                   first, last, d0, d0Squared, &out.energy,
                                   reinterpret_cast<double*>(out.force.data()), path);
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
    int n = 0, threadsAbove = DEFAULT_THREADS_ABOVE;
    SimdPath path = SimdPath::Portable;
    KernelThreads threads;
    ParameterReader stiffnessParameter, distanceParameter;
    std::vector<char> clamped;
    std::vector<ContactSums> sums;
    NeighbourList neighbours;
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
        force->allPairsBelow = node.getIntProperty("allPairsBelow", 200);
        force->threadsAbove = node.getIntProperty("threadsAbove", DEFAULT_THREADS_ABOVE);
        return deserializedForce(force, node, "MagnetHertzContactForce");
    }
};

void registerContactKernelFactory(OpenMM::Platform& platform) {
    registerSingleKernel<MagnetHertzContactForce, CpuCalcMagnetHertzContactForceKernel>(platform);
}

void registerContactSerializationProxy() {
    registerForceProxy<MagnetHertzContactForce, MagnetHertzContactForceProxy>();
}

}  // namespace MagnetPlugin
