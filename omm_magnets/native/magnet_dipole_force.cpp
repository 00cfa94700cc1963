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
 * positions and accumulates into the forces of the ReferencePlatform::PlatformData that both platforms share, and
 * splits the pairs over that data's ThreadPool (the CPU platform's "Threads").
 *
 * There is no SWIG wrapper: Python creates the Force by deserialising its XML (a SerializationProxy registered
 * when the library is loaded) after openmm.Platform.loadPluginLibrary has run registerKernelFactories().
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

#include <cmath>
#include <cstdlib>
#include <map>
#include <string>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

using OpenMM::ContextImpl;
using OpenMM::Vec3;

/** The Force: n spheres, the prefactor k (mJ mm^3 in omm-magnets units) and the name of its global parameter. */
class MagnetDipoleForce : public OpenMM::Force {
public:
    MagnetDipoleForce(int numSpheres, double prefactor, const std::string& parameterName = "k_dip")
        : numSpheres(numSpheres), prefactor(prefactor), parameterName(parameterName) {
        if (numSpheres < 0)
            throw OpenMM::OpenMMException("MagnetDipoleForce: numSpheres must be >= 0");
        setName("MagnetDipoleForce");
    }
    int getNumSpheres() const { return numSpheres; }
    double getPrefactor() const { return prefactor; }
    void setPrefactor(double value) { prefactor = value; }
    const std::string& getParameterName() const { return parameterName; }
    bool usesPeriodicBoundaryConditions() const override { return false; }
protected:
    OpenMM::ForceImpl* createImpl() const override;
private:
    int numSpheres;
    double prefactor;
    std::string parameterName;
};

/** The platform-independent interface of the kernel. */
class CalcMagnetDipoleForceKernel : public OpenMM::KernelImpl {
public:
    static std::string Name() { return "CalcMagnetDipoleForce"; }
    CalcMagnetDipoleForceKernel(std::string name, const OpenMM::Platform& platform) : KernelImpl(name, platform) {}
    virtual void initialize(const OpenMM::System& system, const MagnetDipoleForce& force) = 0;
    virtual double execute(ContextImpl& context, bool includeForces, bool includeEnergy) = 0;
};

class MagnetDipoleForceImpl : public OpenMM::ForceImpl {
public:
    explicit MagnetDipoleForceImpl(const MagnetDipoleForce& owner) : owner(owner) {}
    void initialize(ContextImpl& context) override {
        const OpenMM::System& system = context.getSystem();
        if (system.getNumParticles() < 2 * owner.getNumSpheres())
            throw OpenMM::OpenMMException("MagnetDipoleForce: the System needs at least 2 n particles "
                                          "(centres 0..n-1, orientation particles n..2n-1)");
        kernel = context.getPlatform().createKernel(CalcMagnetDipoleForceKernel::Name(), context);
        kernel.getAs<CalcMagnetDipoleForceKernel>().initialize(system, owner);
    }
    const OpenMM::Force& getOwner() const override { return owner; }
    void updateContextState(ContextImpl& context, bool& forcesInvalid) override {}
    double calcForcesAndEnergy(ContextImpl& context, bool includeForces, bool includeEnergy, int groups) override {
        if ((groups & (1 << owner.getForceGroup())) == 0)
            return 0.0;
        return kernel.getAs<CalcMagnetDipoleForceKernel>().execute(context, includeForces, includeEnergy);
    }
    std::map<std::string, double> getDefaultParameters() override {
        return {{owner.getParameterName(), owner.getPrefactor()}};
    }
    std::vector<std::string> getKernelNames() override { return {CalcMagnetDipoleForceKernel::Name()}; }
private:
    const MagnetDipoleForce& owner;
    OpenMM::Kernel kernel;
};

OpenMM::ForceImpl* MagnetDipoleForce::createImpl() const { return new MagnetDipoleForceImpl(*this); }

/** Structure-of-arrays copy of the centres and dipoles (filled once per evaluation) and one thread's force sums. */
struct DipoleArrays {
    std::vector<double> x, y, z, mx, my, mz;
    void reset(int n) {   // n zeros in each array (no allocation once the capacity is there)
        for (auto* v : {&x, &y, &z, &mx, &my, &mz})
            v->assign(n, 0.0);
    }
};

/** Energy of the pairs (i, j) for j = i+1 .. n-1, forces (without k) added into f: one row of the triangle.
 *  The j loop is a SIMD loop (OpenMP simd reductions: vectorised without -ffast-math; the build compiles it for
 *  AVX2+FMA and plain x86-64 and picks the widest the CPU has at load time); used where AVX-512 is missing. */
__attribute__((target_clones("arch=x86-64-v3", "default")))
static double dipoleRowGeneric(int i, int n, const double* __restrict x, const double* __restrict y,
                        const double* __restrict z, const double* __restrict mx, const double* __restrict my,
                        const double* __restrict mz, double* __restrict fx, double* __restrict fy,
                        double* __restrict fz, double* __restrict gx, double* __restrict gy, double* __restrict gz) {
    const double xi = x[i], yi = y[i], zi = z[i], mxi = mx[i], myi = my[i], mzi = mz[i];
    double energy = 0.0, fxi = 0.0, fyi = 0.0, fzi = 0.0, gxi = 0.0, gyi = 0.0, gzi = 0.0;
#pragma omp simd reduction(+ : energy, fxi, fyi, fzi, gxi, gyi, gzi)
    for (int j = i + 1; j < n; j++) {
        const double rx = x[j] - xi, ry = y[j] - yi, rz = z[j] - zi;
        const double r2 = rx * rx + ry * ry + rz * rz;
        const double invR = 1.0 / std::sqrt(r2);
        const double invR2 = invR * invR;
        const double invR3 = invR2 * invR;
        const double invR5 = invR3 * invR2;
        const double a = mxi * mx[j] + myi * my[j] + mzi * mz[j];
        const double b = mxi * rx + myi * ry + mzi * rz;
        const double c = mx[j] * rx + my[j] * ry + mz[j] * rz;
        energy += a * invR3 - 3.0 * b * c * invR5;
        // dU/dr / k (force on j is -dU/dr, on i +dU/dr)
        const double s = (-3.0 * a + 15.0 * b * c * invR2) * invR5, t = 3.0 * invR5;
        const double dx = rx * s - (mxi * c + mx[j] * b) * t;
        const double dy = ry * s - (myi * c + my[j] * b) * t;
        const double dz = rz * s - (mzi * c + mz[j] * b) * t;
        fxi += dx;
        fyi += dy;
        fzi += dz;
        fx[j] -= dx;
        fy[j] -= dy;
        fz[j] -= dz;
        // dU/dm_i / k = m_j/r^3 - 3 c r/r^5, dU/dm_j / k = m_i/r^3 - 3 b r/r^5
        const double tc = 3.0 * c * invR5, tb = 3.0 * b * invR5;
        gxi -= mx[j] * invR3 - rx * tc;
        gyi -= my[j] * invR3 - ry * tc;
        gzi -= mz[j] * invR3 - rz * tc;
        gx[j] -= mxi * invR3 - rx * tb;
        gy[j] -= myi * invR3 - ry * tb;
        gz[j] -= mzi * invR3 - rz * tb;
    }
    fx[i] += fxi;
    fy[i] += fyi;
    fz[i] += fzi;
    gx[i] += gxi;
    gy[i] += gyi;
    gz[i] += gzi;
    return energy;
}

/** The same row with AVX-512 intrinsics, 8 pairs at a time (masked tail). 1/r comes from the 14-bit estimate
 *  vrsqrt14pd refined by two Newton steps (relative error ~1e-16, like 1/sqrt): on this project's machines the
 *  double-precision sqrt and division cost ~3/4 of the pair, and this is 4x faster than the compiled loop.
 *  Lanes past the end load zeros (r2 set to 1), so they add exactly nothing. */
__attribute__((target("avx512f")))
static double dipoleRowAvx512(int i, int n, const double* __restrict x, const double* __restrict y, const double* __restrict z,
  const double* __restrict mx, const double* __restrict my, const double* __restrict mz,
  double* __restrict fx, double* __restrict fy, double* __restrict fz, double* __restrict gx, double* __restrict gy, double* __restrict gz) {
    const __m512d xi = _mm512_set1_pd(x[i]), yi = _mm512_set1_pd(y[i]), zi = _mm512_set1_pd(z[i]);
    const __m512d mxi = _mm512_set1_pd(mx[i]), myi = _mm512_set1_pd(my[i]), mzi = _mm512_set1_pd(mz[i]);
    const __m512d one = _mm512_set1_pd(1.0), half = _mm512_set1_pd(0.5), three = _mm512_set1_pd(3.0), onehalf = _mm512_set1_pd(1.5), fifteen = _mm512_set1_pd(15.0);
    __m512d energy = _mm512_setzero_pd(), fxi = energy, fyi = energy, fzi = energy, gxi = energy, gyi = energy, gzi = energy;
    for (int j = i + 1; j < n; j += 8) {
        const int rem = n - j;
        const __mmask8 m = rem >= 8 ? 0xFF : (__mmask8) ((1u << rem) - 1);
        const __m512d xj = _mm512_maskz_loadu_pd(m, x + j), yj = _mm512_maskz_loadu_pd(m, y + j), zj = _mm512_maskz_loadu_pd(m, z + j);
        const __m512d mxj = _mm512_maskz_loadu_pd(m, mx + j), myj = _mm512_maskz_loadu_pd(m, my + j), mzj = _mm512_maskz_loadu_pd(m, mz + j);
        const __m512d rx = _mm512_sub_pd(xj, xi), ry = _mm512_sub_pd(yj, yi), rz = _mm512_sub_pd(zj, zi);
        __m512d r2 = _mm512_fmadd_pd(rz, rz, _mm512_fmadd_pd(ry, ry, _mm512_mul_pd(rx, rx)));
        r2 = _mm512_mask_blend_pd(m, one, r2);
        // 1/sqrt(r2): 14-bit estimate and two Newton steps (relative error ~1e-16)
        __m512d invR = _mm512_rsqrt14_pd(r2);
        const __m512d hr2 = _mm512_mul_pd(half, r2);
        invR = _mm512_mul_pd(invR, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(invR, invR), onehalf));
        invR = _mm512_mul_pd(invR, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(invR, invR), onehalf));
        const __m512d invR2 = _mm512_mul_pd(invR, invR), invR3 = _mm512_mul_pd(invR2, invR), invR5 = _mm512_mul_pd(invR3, invR2);
        const __m512d a = _mm512_fmadd_pd(mzi, mzj, _mm512_fmadd_pd(myi, myj, _mm512_mul_pd(mxi, mxj)));
        const __m512d b = _mm512_fmadd_pd(mzi, rz, _mm512_fmadd_pd(myi, ry, _mm512_mul_pd(mxi, rx)));
        const __m512d c = _mm512_fmadd_pd(mzj, rz, _mm512_fmadd_pd(myj, ry, _mm512_mul_pd(mxj, rx)));
        const __m512d bc = _mm512_mul_pd(b, c);
        energy = _mm512_add_pd(energy, _mm512_fnmadd_pd(_mm512_mul_pd(three, bc), invR5, _mm512_mul_pd(a, invR3)));
        const __m512d s = _mm512_mul_pd(_mm512_fmsub_pd(fifteen, _mm512_mul_pd(bc, invR2), _mm512_mul_pd(three, a)), invR5);
        const __m512d t = _mm512_mul_pd(three, invR5);
        const __m512d dx = _mm512_fnmadd_pd(_mm512_fmadd_pd(mxi, c, _mm512_mul_pd(mxj, b)), t, _mm512_mul_pd(rx, s));
        const __m512d dy = _mm512_fnmadd_pd(_mm512_fmadd_pd(myi, c, _mm512_mul_pd(myj, b)), t, _mm512_mul_pd(ry, s));
        const __m512d dz = _mm512_fnmadd_pd(_mm512_fmadd_pd(mzi, c, _mm512_mul_pd(mzj, b)), t, _mm512_mul_pd(rz, s));
        fxi = _mm512_add_pd(fxi, dx); fyi = _mm512_add_pd(fyi, dy); fzi = _mm512_add_pd(fzi, dz);
        _mm512_mask_storeu_pd(fx + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, fx + j), dx));
        _mm512_mask_storeu_pd(fy + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, fy + j), dy));
        _mm512_mask_storeu_pd(fz + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, fz + j), dz));
        const __m512d tc = _mm512_mul_pd(_mm512_mul_pd(three, c), invR5), tb = _mm512_mul_pd(_mm512_mul_pd(three, b), invR5);
        gxi = _mm512_sub_pd(gxi, _mm512_fnmadd_pd(rx, tc, _mm512_mul_pd(mxj, invR3)));
        gyi = _mm512_sub_pd(gyi, _mm512_fnmadd_pd(ry, tc, _mm512_mul_pd(myj, invR3)));
        gzi = _mm512_sub_pd(gzi, _mm512_fnmadd_pd(rz, tc, _mm512_mul_pd(mzj, invR3)));
        _mm512_mask_storeu_pd(gx + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, gx + j), _mm512_fnmadd_pd(rx, tb, _mm512_mul_pd(mxi, invR3))));
        _mm512_mask_storeu_pd(gy + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, gy + j), _mm512_fnmadd_pd(ry, tb, _mm512_mul_pd(myi, invR3))));
        _mm512_mask_storeu_pd(gz + j, m, _mm512_sub_pd(_mm512_maskz_loadu_pd(m, gz + j), _mm512_fnmadd_pd(rz, tb, _mm512_mul_pd(mzi, invR3))));
    }
    fx[i] += _mm512_reduce_add_pd(fxi); fy[i] += _mm512_reduce_add_pd(fyi); fz[i] += _mm512_reduce_add_pd(fzi);
    gx[i] += _mm512_reduce_add_pd(gxi); gy[i] += _mm512_reduce_add_pd(gyi); gz[i] += _mm512_reduce_add_pd(gzi);
    return _mm512_reduce_add_pd(energy);
}
// OMM_MAGNETS_NO_AVX512 set (any value) forces the portable paths, so that they can be tested on an AVX-512 machine.
static const bool HAS_AVX512 = __builtin_cpu_supports("avx512f") && std::getenv("OMM_MAGNETS_NO_AVX512") == nullptr;

static inline double dipoleRow(int i, int n, const double* x, const double* y, const double* z, const double* mx,
                               const double* my, const double* mz, double* fx, double* fy, double* fz, double* gx,
                               double* gy, double* gz) {
    if (HAS_AVX512)
        return dipoleRowAvx512(i, n, x, y, z, mx, my, mz, fx, fy, fz, gx, gy, gz);
    return dipoleRowGeneric(i, n, x, y, z, mx, my, mz, fx, fy, fz, gx, gy, gz);
}

/** Energy (without k) of the rows assigned to one thread; forces (without k) into `f` (centres) and `g` (dipoles). */
static double accumulateRows(const DipoleArrays& p, int n, int thread, int numThreads, DipoleArrays& f,
                             DipoleArrays& g) {
    double energy = 0.0;
    // Rows are dealt out boustrophedon (0, 1, ..., T-1, T-1, ..., 0, ...) so the triangle's work is balanced
    // and every thread's share is fixed: the sums are the same from one call to the next.
    const int period = 2 * numThreads;
    for (int i = 0; i < n - 1; i++) {
        const int slot = i % period;
        if (slot != thread && slot != period - 1 - thread)
            continue;
        energy += dipoleRow(i, n, p.x.data(), p.y.data(), p.z.data(), p.mx.data(), p.my.data(), p.mz.data(),
                            f.x.data(), f.y.data(), f.z.data(), g.x.data(), g.y.data(), g.z.data());
    }
    return energy;
}

/** The kernel for the CPU and Reference platforms. No allocation after the first call. */
class CpuCalcMagnetDipoleForceKernel : public CalcMagnetDipoleForceKernel {
public:
    CpuCalcMagnetDipoleForceKernel(std::string name, const OpenMM::Platform& platform)
        : CalcMagnetDipoleForceKernel(name, platform), numSpheres(0) {}
    void initialize(const OpenMM::System& system, const MagnetDipoleForce& force) override {
        numSpheres = force.getNumSpheres();
        parameterName = force.getParameterName();
        arrays.reset(numSpheres);
    }
    double execute(ContextImpl& context, bool includeForces, bool includeEnergy) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& pos = *data->positions;
        std::vector<Vec3>& forces = *data->forces;
        const double k = context.getParameter(parameterName);
        const int n = numSpheres;
        const long long pairs = (long long) n * (n - 1) / 2;
        // Waking the pool costs tens of microseconds: below this many pairs one thread is faster.
        int numThreads = pairs < THREAD_PAIRS ? 1 : data->threads.getNumThreads();
        if (numThreads > n / 2)
            numThreads = n / 2 > 0 ? n / 2 : 1;
        if ((int) threadCentre.size() < numThreads) {
            threadCentre.resize(numThreads);
            threadDipole.resize(numThreads);
        }
        threadEnergy.assign(numThreads, 0.0);
        for (int i = 0; i < n; i++) {
            arrays.x[i] = pos[i][0];
            arrays.y[i] = pos[i][1];
            arrays.z[i] = pos[i][2];
            arrays.mx[i] = pos[n + i][0];
            arrays.my[i] = pos[n + i][1];
            arrays.mz[i] = pos[n + i][2];
        }
        for (int t = 0; t < numThreads; t++) {
            threadCentre[t].reset(n);
            threadDipole[t].reset(n);
        }
        if (numThreads == 1) {
            threadEnergy[0] = accumulateRows(arrays, n, 0, 1, threadCentre[0], threadDipole[0]);
        } else {
            data->threads.execute([&](OpenMM::ThreadPool& pool, int thread) {
                if (thread < numThreads)
                    threadEnergy[thread] = accumulateRows(arrays, n, thread, numThreads, threadCentre[thread],
                                                          threadDipole[thread]);
            });
            data->threads.waitForThreads();
        }
        double energy = 0.0;
        for (int t = 0; t < numThreads; t++) {
            energy += threadEnergy[t];
            if (includeForces) {
                const DipoleArrays& f = threadCentre[t];
                const DipoleArrays& g = threadDipole[t];
                for (int i = 0; i < n; i++) {
                    forces[i] += Vec3(f.x[i], f.y[i], f.z[i]) * k;
                    forces[n + i] += Vec3(g.x[i], g.y[i], g.z[i]) * k;
                }
            }
        }
        return includeEnergy ? k * energy : 0.0;
    }
    /** Pairs below which the pair loop runs on the calling thread only. */
    static constexpr long long THREAD_PAIRS = 4000;
private:
    int numSpheres;
    std::string parameterName;
    DipoleArrays arrays;
    std::vector<DipoleArrays> threadCentre, threadDipole;   // per thread: forces on centres (x,y,z) and on dipoles
    std::vector<double> threadEnergy;
};

class MagnetKernelFactory : public OpenMM::KernelFactory {
public:
    OpenMM::KernelImpl* createKernelImpl(std::string name, const OpenMM::Platform& platform,
                                         ContextImpl& context) const override {
        if (name == CalcMagnetDipoleForceKernel::Name())
            return new CpuCalcMagnetDipoleForceKernel(name, platform);
        throw OpenMM::OpenMMException("MagnetKernelFactory: unknown kernel " + name);
    }
};

class MagnetDipoleForceProxy : public OpenMM::SerializationProxy {
public:
    MagnetDipoleForceProxy() : SerializationProxy("MagnetDipoleForce") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const MagnetDipoleForce& force = *reinterpret_cast<const MagnetDipoleForce*>(object);
        node.setIntProperty("version", 1);
        node.setIntProperty("forceGroup", force.getForceGroup());
        node.setStringProperty("name", force.getName());
        node.setIntProperty("numSpheres", force.getNumSpheres());
        node.setDoubleProperty("prefactor", force.getPrefactor());
        node.setStringProperty("parameter", force.getParameterName());
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        if (node.getIntProperty("version") != 1)
            throw OpenMM::OpenMMException("MagnetDipoleForce: unsupported serialization version");
        auto* force = new MagnetDipoleForce(node.getIntProperty("numSpheres"), node.getDoubleProperty("prefactor"),
                                            node.getStringProperty("parameter", "k_dip"));
        force->setForceGroup(node.getIntProperty("forceGroup", 0));
        force->setName(node.getStringProperty("name", "MagnetDipoleForce"));
        return force;
    }
};

// Defined in magnet_contact_force.cpp (the Hertz contact force, same library).
void registerContactKernelFactory(OpenMM::Platform& platform);
void registerContactSerializationProxy();
// Defined in magnet_integrator.cpp (the rigid-dipole Integrator, same library).
void registerIntegratorKernelFactory(OpenMM::Platform& platform);
void registerIntegratorSerializationProxy();

}  // namespace MagnetPlugin

/* Hooks of the whole library (both forces). OpenMM's Platform::loadPluginLibrary calls registerPlatforms() and then registerKernelFactories() of a
 * plugin; the serialization proxy is registered when the library is loaded (the way OpenMM's own plugins do it). */
extern "C" __attribute__((visibility("default"))) void registerPlatforms() {}

extern "C" __attribute__((visibility("default"))) void registerKernelFactories() {
    for (const char* name : {"CPU", "Reference"}) {
        try {
            OpenMM::Platform& platform = OpenMM::Platform::getPlatformByName(name);
            platform.registerKernelFactory(MagnetPlugin::CalcMagnetDipoleForceKernel::Name(),
                                           new MagnetPlugin::MagnetKernelFactory());
            MagnetPlugin::registerContactKernelFactory(platform);
            MagnetPlugin::registerIntegratorKernelFactory(platform);
        } catch (const std::exception&) {
            // This platform is not installed: nothing to register for it.
        }
    }
}

extern "C" __attribute__((visibility("default"), constructor)) void registerMagnetSerializationProxies() {
    OpenMM::SerializationProxy::registerProxy(typeid(MagnetPlugin::MagnetDipoleForce),
                                              new MagnetPlugin::MagnetDipoleForceProxy());
    MagnetPlugin::registerContactSerializationProxy();
    MagnetPlugin::registerIntegratorSerializationProxy();
}

/* Lets Python check that the loaded library is the one it built. */
extern "C" __attribute__((visibility("default"))) int magnetDipolePluginAbiVersion() { return 3; }
