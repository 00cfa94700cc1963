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
 * blocks over the Force's own threads (`threads`, 0 = every core; KernelThreads in magnet_plugin.h), each thread
 * with its own force buffer, summed in thread order, so a given configuration and thread count always give the
 * same sums.
 */
#include "magnet_plugin.h"
#include "neighbour_list.h"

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

/** addPair for the listed pairs first..last-1, with the square roots and the division of 8 pairs in one AVX-512
 *  instruction each (they are correctly rounded, as the scalar ones, and every other operation is the scalar
 *  code's in its order, without fused multiply-adds), then the sums pair by pair in list order: the same sums as
 *  addPair's to the bit. At N = 20 the scalar pairs waited on the divider: 14 % of a step. */
__attribute__((target("avx512f"), optimize("fp-contract=off")))     // no fused multiply-adds: addPair has none
static void addPairsAvx512(const std::vector<Vec3>& pos, const std::vector<char>& clamped,
                           const std::vector<std::pair<int, int>>& pairs, size_t first, size_t last, double d0,
                           double d0Squared, ContactSums& out) {
    alignas(64) double rx[8], ry[8], rz[8], energy[8], scale[8];
    const __m512d limit = _mm512_set1_pd(d0Squared), contact = _mm512_set1_pd(d0), zero = _mm512_setzero_pd();
    for (size_t start = first; start < last; start += 8) {
        const int lanes = (int) std::min<size_t>(8, last - start);
        __mmask8 keep = 0;
        for (int l = 0; l < lanes; l++) {
            const int i = pairs[start + l].first, j = pairs[start + l].second;
            const Vec3 r = pos[j] - pos[i];
            rx[l] = r[0];
            ry[l] = r[1];
            rz[l] = r[2];
            if (!(clamped[i] && clamped[j]))
                keep |= (__mmask8) (1u << l);
        }
        const __m512d x = _mm512_maskz_load_pd(keep, rx), y = _mm512_maskz_load_pd(keep, ry),
                      z = _mm512_maskz_load_pd(keep, rz);
        const __m512d r2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(x, x), _mm512_mul_pd(y, y)), _mm512_mul_pd(z, z));
        keep &= _mm512_cmp_pd_mask(r2, limit, _CMP_LT_OQ);
        const __m512d distance = _mm512_sqrt_pd(r2);
        const __m512d delta = _mm512_sub_pd(contact, distance);
        keep &= _mm512_cmp_pd_mask(delta, zero, _CMP_GT_OQ);
        if (!keep)
            continue;
        const __m512d root = _mm512_maskz_sqrt_pd(keep, delta);
        const __m512d deltaRoot = _mm512_mul_pd(delta, root);
        _mm512_store_pd(energy, _mm512_mul_pd(_mm512_mul_pd(delta, delta), root));
        const __mmask8 apart = keep & _mm512_cmp_pd_mask(distance, zero, _CMP_GT_OQ);
        _mm512_store_pd(scale, _mm512_maskz_div_pd(apart, deltaRoot, distance));
        for (unsigned bits = keep; bits; bits &= bits - 1) {
            const int l = __builtin_ctz(bits);
            out.energy += energy[l];
            if ((apart >> l) & 1) {
                const int i = pairs[start + l].first, j = pairs[start + l].second;
                const Vec3 f = Vec3(rx[l], ry[l], rz[l]) * scale[l];
                out.force[j] += f;
                out.force[i] -= f;
            }
        }
    }
}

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
            if (useAvx512())
                addPairsAvx512(pos, clamped, candidates, first, last, d0, d0Squared, out);
            else
                for (size_t p = first; p < last; p++)
                    addPair(pos, clamped, candidates[p].first, candidates[p].second, d0, d0Squared, out);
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

/** Called by the library's hooks in magnet_dipole_force.cpp. */
void registerContactKernelFactory(OpenMM::Platform& platform) {
    registerSingleKernel<MagnetHertzContactForce, CpuCalcMagnetHertzContactForceKernel>(platform);
}

void registerContactSerializationProxy() {
    registerForceProxy<MagnetHertzContactForce, MagnetHertzContactForceProxy>();
}

}  // namespace MagnetPlugin
