/* MagnetDipoleForce: an OpenMM plugin Force for the all-pairs point-dipole interaction of omm-magnets.
 *
 * Particle layout (omm_magnets.forces): centres are particles 0..n-1, orientation particles n..2n-1, whose
 * position is the dipole direction m_i. With r = x_j - x_i, a = m_i.m_j, b = m_i.r, c = m_j.r:
 *
 *     U = k sum_{i<j} [ a / r^3 - 3 b c / r^5 ]
 *
 *     dU/dr   = k [ -3 a r / r^5 - 3 (c m_i + b m_j) / r^5 + 15 b c r / r^7 ]   (force on j is -dU/dr, on i +dU/dr)
 *     dU/dm_i = k [ m_j / r^3 - 3 c r / r^5 ],   dU/dm_j = k [ m_i / r^3 - 3 b r / r^5 ]
 *
 * exactly the energy and forces of forces.dipole_force (a CustomCompoundBondForce), in double precision, with no
 * cutoff and no periodic images. The prefactor k is a context global parameter (default name "k_dip"), so
 * Context.setParameter changes it. The kernel is registered for the CPU and Reference platforms; it reads the
 * positions and accumulates into the forces of the ReferencePlatform::PlatformData that both platforms share. It
 * computes the pairs in 8 x 8 or 4 x 4 tiles or in rows i (dipole_pairs.cpp; which one: simd.h), and
 * splits the rows (tile rows) of the pair triangle over its own threads (the Force's `threads`, 0 = every core; see
 * KernelThreads in plugin_support.h), each with its own force buffers summed in a fixed order: a run is
 * bit-identical for a given thread count, and equal to the one-thread sums to round-off.
 *
 * There is no SWIG wrapper: Python creates the Force by deserialising its XML (a SerializationProxy registered
 * when the library is loaded) after openmm.Platform.loadPluginLibrary has run registerKernelFactories().
 */
#include "dipole_pairs.h"
#include "magnet_forces.h"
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

/** The Force: n spheres, the prefactor k (mJ mm^3 in omm-magnets units), the name of its global parameter and the
 *  threads of its kernel (0 = every core this process may use). */
class MagnetDipoleForce : public OpenMM::Force {
public:
    MagnetDipoleForce(int numSpheres, double prefactor, const std::string& parameterName = "k_dip")
        : numSpheres(numSpheres), prefactor(prefactor), parameterName(parameterName) {
        if (numSpheres < 0)
            throw OpenMM::OpenMMException("MagnetDipoleForce: numSpheres must be >= 0");
        setName("MagnetDipoleForce");
    }
    static std::string kernelName() { return "CalcMagnetDipoleForce"; }
    int getNumSpheres() const { return numSpheres; }
    double getPrefactor() const { return prefactor; }
    void setPrefactor(double value) { prefactor = value; }
    const std::string& getParameterName() const { return parameterName; }
    int getThreads() const { return threads; }
    void setThreads(int value) {
        if (value < 0)
            throw OpenMM::OpenMMException("MagnetDipoleForce: threads must be >= 0 (0 = every core)");
        threads = value;
    }
    std::map<std::string, double> defaultParameters() const { return {{parameterName, prefactor}}; }
    bool usesPeriodicBoundaryConditions() const override { return false; }
protected:
    OpenMM::ForceImpl* createImpl() const override {
        return new PluginForceImpl<MagnetDipoleForce>(*this, 2 * numSpheres,
                                                      "2 n particles (centres 0..n-1, orientation particles n..2n-1)");
    }
private:
    int numSpheres;
    double prefactor;
    std::string parameterName;
    int threads = 0;
};

/** The kernel for the CPU and Reference platforms. No allocation after the first call. */
class CpuCalcMagnetDipoleForceKernel : public ForceKernel<MagnetDipoleForce> {
public:
    CpuCalcMagnetDipoleForceKernel(std::string name, const OpenMM::Platform& platform)
        : ForceKernel<MagnetDipoleForce>(name, platform), numSpheres(0) {}
    void initialize(const OpenMM::System& system, const MagnetDipoleForce& force) override {
        numSpheres = force.getNumSpheres();
        prefactor = ParameterReader(force.getParameterName());
        threads.setRequested(force.getThreads());
        path = simdPath();
        arrays.reset(dipolePaddedLength(numSpheres, path));
    }
    double execute(ContextImpl& context, bool includeForces, bool includeEnergy) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& pos = *data->positions;
        std::vector<Vec3>& forces = *data->forces;
        const double k = prefactor(context);
        const int n = numSpheres;
        const long long pairs = (long long) n * (n - 1) / 2;
        // Below THREAD_PAIRS pairs one thread is faster (handing the arrays and force buffers from core to core
        // costs more than half the rows). Each thread gets at least two rows (tile rows) of the boustrophedon.
        const int rows = dipoleWorkRows(n, arrays.stride, path);
        const int numThreads = pairs < THREAD_PAIRS ? 1 : std::max(1, std::min(threads.size(), rows / 2));
        if ((int) threadSums.size() < numThreads)
            threadSums.resize(numThreads);
        threadEnergy.assign(numThreads, 0.0);
        double *x = arrays.x(), *y = arrays.y(), *z = arrays.z(), *mx = arrays.mx(), *my = arrays.my(),
               *mz = arrays.mz();
        for (int i = 0; i < n; i++) {
            x[i] = pos[i][0];
            y[i] = pos[i][1];
            z[i] = pos[i][2];
            mx[i] = pos[n + i][0];
            my[i] = pos[n + i][1];
            mz[i] = pos[n + i][2];
        }
        fillDipolePadding(arrays, n);
        threads.run(numThreads, [&](int thread) {
            threadSums[thread].reset(arrays.stride);     // each thread clears its own buffer (first touch on its core)
            threadEnergy[thread] = accumulateDipolePairs(arrays, n, thread, numThreads, threadSums[thread],
                                                          path);
        });
        double energy = 0.0;
        for (int t = 0; t < numThreads; t++) {   // fixed order: the same sums for a given thread count
            energy += threadEnergy[t];
            if (includeForces) {
                const DipoleArrays& f = threadSums[t];
                const double *fx = f.x(), *fy = f.y(), *fz = f.z(), *gx = f.mx(), *gy = f.my(), *gz = f.mz();
                for (int i = 0; i < n; i++) {
                    forces[i] += Vec3(fx[i], fy[i], fz[i]) * k;
                    forces[n + i] += Vec3(gx[i], gy[i], gz[i]) * k;
                }
            }
        }
        return includeEnergy ? k * energy : 0.0;
    }
    /** Pairs below which the pair loop runs on the calling thread only: measured on the ring (docs/native_integrator.md,
     *  "Threads"), two threads lost at N = 64-100 (4950 pairs: 0.74-0.92x) and gained from N = 150 (11175 pairs). */
    static constexpr long long THREAD_PAIRS = 10000;
private:
    int numSpheres;
    SimdPath path = SimdPath::Portable;
    ParameterReader prefactor;
    KernelThreads threads;
    DipoleArrays arrays;
    std::vector<DipoleArrays> threadSums;   // per thread: forces on the centres (x, y, z) and dipoles (mx, my, mz)
    std::vector<double> threadEnergy;
};

class MagnetDipoleForceProxy : public OpenMM::SerializationProxy {
public:
    MagnetDipoleForceProxy() : SerializationProxy("MagnetDipoleForce") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const MagnetDipoleForce& force = *reinterpret_cast<const MagnetDipoleForce*>(object);
        serializeForceHeader(force, node);
        node.setDoubleProperty("prefactor", force.getPrefactor());
        node.setStringProperty("parameter", force.getParameterName());
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        checkSerializationVersion(node, "MagnetDipoleForce");
        return deserializedForce(new MagnetDipoleForce(node.getIntProperty("numSpheres"),
                                                       node.getDoubleProperty("prefactor"),
                                                       node.getStringProperty("parameter", "k_dip")),
                                 node, "MagnetDipoleForce");
    }
};

void registerDipoleKernelFactory(OpenMM::Platform& platform) {
    registerSingleKernel<MagnetDipoleForce, CpuCalcMagnetDipoleForceKernel>(platform);
}

void registerDipoleSerializationProxy() {
    registerForceProxy<MagnetDipoleForce, MagnetDipoleForceProxy>();
}

}  // namespace MagnetPlugin
