/* MagnetRigidDipoleIntegrator: the rigid-dipole step of omm_magnets.integrators.rigid_dipole_integrator as a native
 * OpenMM Integrator (CPU and Reference platforms), with table friction and normal contact damping computed in the
 * kernel from the velocities (no slot particles, no Rayleigh-function force groups).
 *
 * Particle layout (omm_magnets.forces): centres 0..n-1 (mass m_i), orientation particles n..2n-1 whose position is
 * the unit dipole m_hat, whose velocity slot holds the angular velocity omega and whose mass is the moment of
 * inertia I. Particles 2n.. (slot particles of the custom dissipative path) are never moved.
 *
 * One step of size h (OpenMM's stepSize), F the forces of the integration force groups, f_m the force on m_hat:
 *
 *   v     += K (h/2) F / m                  (centres)     omega += K (h/2) (m_hat x f_m) / I   (orientations)
 *   x     += (h/2) v                        (centres)     m_hat  = R(omega, h/2) m_hat          (exact Rodrigues)
 *   v     += K h F_d / m,  omega += K h T_d / I            (dissipative kick; only with friction or damping)
 *   v, omega *= exp(-drag h)                                (global drag)
 *   x     += (h/2) v                                      m_hat  = R(omega, h/2) m_hat
 *   F <- forces at the new positions
 *   v     += K (h/2) F / m,  omega += K (h/2) (m_hat x f_m) / I
 *
 * Without dissipation the two half drifts are one full drift (as in the CustomIntegrator). With distance
 * constraints |x_j - x_i| = d between centres (optional; e.g. ring neighbours whose contacts never open) each drift
 * is followed by SHAKE along the pre-drift pair axes (velocities corrected alike) and the step ends with the RATTLE
 * velocity projection: still symplectic and second order, the contact no longer sets the time step.
 * Multiple time stepping (optional, impulse r-RESPA): the forces of the "slow" groups (e.g. the all-pairs dipoles)
 * give a kick of (K h/2) F_slow at the start and the end of every cycle of K steps, the other groups drive each
 * step as above; a step whose forces were invalidated (positions set) restarts the cycle. K is the per-component
 * kick mask: 0 for clamped spheres; with the planar lock centres move in x, y and omega turns about z only.
 * R(omega, t) m = m cos(w t) + (omega x m) sin(w t)/w + omega (omega.m)(1 - cos(w t))/w^2, w = |omega|.
 *
 * Dissipation, evaluated at the mid-step positions with the velocities after the first half kick, exactly the
 * forces -dR/dv of the Rayleigh functions of omm_magnets.forces:
 *   table friction (forces.table_friction_dissipation): slip s = (v_x - a w_y, v_y + a w_x) of the contact point,
 *     N = k_t max(0, a - z)^{3/2}, s* = kappa mu N h, kappa = 7/(2 m) (= 3.5/m); F = -s/(kappa h) if |s| <= s*
 *     (sticking exactly) else -mu N s/|s|; the torque is (-a z_hat) x F.
 *   contact damping (forces.contact_damping_dissipation): for r = |x_j - x_i| < d0, n = (x_j - x_i)/r,
 *     v_n = (v_j - v_i).n, F_j = -F_i = -c (d0 - r)^{1/4} v_n n (all pairs, or a listed set: pair damping).
 *   the granular terms of omm_magnets.granular (the cylinder scene's), each -dR/dv, -dR/domega of its Rayleigh
 *   function: table friction with kappa_e = zeta 7/(2m) (the kappa above); sphere-sphere stick-slip friction on
 *   listed pairs (contact point at the midpoint, see pairFrictionKick); table normal damping
 *   F_z = -c (a - z)^{1/4} v_z; rolling resistance, stick-slip in (omega_x, omega_y) with mobility zeta/I and
 *   load mu_r a k_t max(0, a - z)^{3/2}. All are summed from the same state, then applied as one kick.
 *
 * The integrator keeps the forces of its last evaluation, so a step costs one force evaluation (the positions or
 * parameters changing through the Context invalidates them). Python creates it by deserialising its XML (the
 * serialization proxy below); there is no SWIG wrapper.
 */
#include "openmm/Integrator.h"
#include "openmm/KernelImpl.h"
#include "openmm/KernelFactory.h"
#include "openmm/OpenMMException.h"
#include "openmm/Platform.h"
#include "openmm/System.h"
#include "openmm/Vec3.h"
#include "openmm/internal/ContextImpl.h"
#include "openmm/reference/ReferencePlatform.h"
#include "openmm/serialization/SerializationNode.h"
#include "openmm/serialization/SerializationProxy.h"

#include <immintrin.h>

#include <cmath>
#include <cstdlib>
#include <string>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

using OpenMM::ContextImpl;
using OpenMM::Vec3;

/** Settings of the integrator (everything but the step size and force groups, which the base class keeps). */
struct RigidDipoleSettings {
    int numSpheres = 0;
    bool planar = false;
    double dragRate = 0.0;               // 1/time
    std::vector<int> clamped;
    // Table friction (mu <= 0: none).
    double frictionCoefficient = 0.0, tableStiffness = 0.0, radius = 0.0, kappa = 0.0;
    // Normal damping at sphere contacts (coefficient <= 0: none).
    double dampingCoefficient = 0.0, contactDistance = 0.0;
    // Sphere-sphere stick-slip friction on listed pairs (omm_magnets.granular.pair_friction_dissipation; mu <= 0:
    // none): Coulomb mu, Hertz constant, radius a, contact distance d0, zeta/m.
    double pairFrictionCoefficient = 0.0, pairFrictionStiffness = 0.0, pairFrictionRadius = 0.0,
           pairFrictionDistance = 0.0, pairFrictionInverseMass = 0.0;
    std::vector<int> frictionFirst, frictionSecond;
    // Normal damping on listed pairs (granular.band_contact_damping_dissipation; coefficient <= 0: none).
    double pairDampingCoefficient = 0.0, pairDampingDistance = 0.0;
    std::vector<int> dampingFirst, dampingSecond;
    // Table normal damping (granular.table_damping_dissipation; coefficient <= 0: none).
    double tableDampingCoefficient = 0.0, tableDampingRadius = 0.0;
    // Rolling resistance at the table (granular.rolling_resistance_dissipation; mu_r <= 0: none): kappa = zeta/I.
    double rollingCoefficient = 0.0, rollingStiffness = 0.0, rollingRadius = 0.0, rollingKappa = 0.0;
    // Rigid distance constraints |x_j - x_i| = d between centres (RATTLE), e.g. ring neighbours.
    std::vector<int> constraintFirst, constraintSecond;
    std::vector<double> constraintDistance;
    // Multiple time stepping (impulse r-RESPA): the forces of these groups kick every slowInterval steps.
    int slowGroups = 0, slowInterval = 1;
};

class MagnetRigidDipoleIntegrator;

class IntegrateMagnetRigidDipoleStepKernel : public OpenMM::KernelImpl {
public:
    static std::string Name() { return "IntegrateMagnetRigidDipoleStep"; }
    IntegrateMagnetRigidDipoleStepKernel(std::string name, const OpenMM::Platform& platform)
        : KernelImpl(name, platform) {}
    virtual void initialize(const OpenMM::System& system, const RigidDipoleSettings& settings) = 0;
    virtual void execute(ContextImpl& context, double stepSize, int groups, int steps, double tolerance) = 0;
    virtual void invalidateForces() = 0;
    virtual double computeKineticEnergy(ContextImpl& context) = 0;
};

class MagnetRigidDipoleIntegrator : public OpenMM::Integrator {
public:
    MagnetRigidDipoleIntegrator(double stepSize, const RigidDipoleSettings& settings) : settings(settings) {
        if (settings.numSpheres < 0)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: numSpheres must be >= 0");
        for (int i : settings.clamped)
            if (i < 0 || i >= settings.numSpheres)
                throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: clamped sphere index out of range");
        for (size_t c = 0; c < settings.constraintFirst.size(); c++) {
            const int i = settings.constraintFirst[c], j = settings.constraintSecond[c];
            if (i < 0 || j < 0 || i >= settings.numSpheres || j >= settings.numSpheres || i == j ||
                !(settings.constraintDistance[c] > 0))
                throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: a distance constraint needs two "
                                              "different sphere indices and a distance > 0");
        }
        for (const std::vector<int>* list : {&settings.frictionFirst, &settings.frictionSecond,
                                             &settings.dampingFirst, &settings.dampingSecond})
            for (int i : *list)
                if (i < 0 || i >= settings.numSpheres)
                    throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: a friction or damping pair index is "
                                                  "out of range");
        if (settings.frictionFirst.size() != settings.frictionSecond.size() ||
            settings.dampingFirst.size() != settings.dampingSecond.size())
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: incomplete friction or damping pairs");
        setStepSize(stepSize);
        setConstraintTolerance(1e-5);
    }
    const RigidDipoleSettings& getSettings() const { return settings; }
    void step(int steps) override {
        if (context == nullptr)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: not bound to a Context");
        if (steps > 0)
            kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().execute(
                *context, getStepSize(), getIntegrationForceGroups(), steps, getConstraintTolerance());
    }
protected:
    void initialize(ContextImpl& contextRef) override {
        const OpenMM::System& system = contextRef.getSystem();
        if (system.getNumParticles() < 2 * settings.numSpheres)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the System needs at least 2 n particles");
        if (system.getNumConstraints() > 0)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the System must have no constraints");
        for (int i = 0; i < system.getNumParticles(); i++)
            if (system.isVirtualSite(i))
                throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the System must have no virtual sites");
        for (int i = 0; i < 2 * settings.numSpheres; i++)
            if (system.getParticleMass(i) <= 0)
                throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: centres and orientation particles "
                                              "need mass > 0");
        if (owner != nullptr && &contextRef.getOwner() != owner)
            throw OpenMM::OpenMMException("This Integrator is already bound to a context");
        context = &contextRef;
        owner = &contextRef.getOwner();
        kernel = contextRef.getPlatform().createKernel(IntegrateMagnetRigidDipoleStepKernel::Name(), contextRef);
        kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().initialize(system, settings);
        hasKernel = true;
    }
    void cleanup() override {
        kernel = OpenMM::Kernel();
        hasKernel = false;
    }
    std::vector<std::string> getKernelNames() override { return {IntegrateMagnetRigidDipoleStepKernel::Name()}; }
    void stateChanged(OpenMM::State::DataType changed) override {
        if (changed != OpenMM::State::Velocities && hasKernel)
            kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().invalidateForces();
    }
    double computeKineticEnergy() override {
        return kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().computeKineticEnergy(*context);
    }
    bool kineticEnergyRequiresForce() const override { return false; }
private:
    RigidDipoleSettings settings;
    OpenMM::Kernel kernel;
    bool hasKernel = false;
};

/** Rotate m about omega by the angle |omega| h (the CustomIntegrator's expression, same operation order). */
static inline Vec3 rotate(const Vec3& m, const Vec3& w, double h) {
    const double wn = std::sqrt(w.dot(w));
    double c, s1, s2;
    if (wn != 0.0) {
        const double angle = wn * h;
        c = std::cos(angle);
        s1 = std::sin(angle) / wn;
        s2 = (1.0 - c) / (wn * wn);
    } else {
        c = 1.0;
        s1 = h;
        s2 = 0.5 * h * h;
    }
    return m * c + w.cross(m) * s1 + w * w.dot(m) * s2;
}

static const bool HAS_AVX512_INTEGRATOR = __builtin_cpu_supports("avx512f") && std::getenv("OMM_MAGNETS_NO_AVX512") == nullptr;

/** The kernel for the CPU and Reference platforms (both keep positions, velocities and forces in
 *  ReferencePlatform::PlatformData, in double precision). */
class CpuIntegrateMagnetRigidDipoleStepKernel : public IntegrateMagnetRigidDipoleStepKernel {
public:
    CpuIntegrateMagnetRigidDipoleStepKernel(std::string name, const OpenMM::Platform& platform)
        : IntegrateMagnetRigidDipoleStepKernel(name, platform) {}

    void initialize(const OpenMM::System& system, const RigidDipoleSettings& s) override {
        settings = s;
        const int n = s.numSpheres;
        numParticles = system.getNumParticles();
        mass.resize(2 * n);
        for (int i = 0; i < 2 * n; i++)
            mass[i] = system.getParticleMass(i);
        kick.assign(2 * n, Vec3(1, 1, 1));
        if (s.planar)
            for (int i = 0; i < n; i++) {
                kick[i] = Vec3(1, 1, 0);
                kick[n + i] = Vec3(0, 0, 1);
            }
        isClamped.assign(n, 0);
        for (int i : s.clamped) {
            isClamped[i] = 1;
            kick[i] = Vec3(0, 0, 0);
            kick[n + i] = Vec3(0, 0, 0);
        }
        friction = s.frictionCoefficient > 0;
        damping = s.dampingCoefficient > 0;
        pairFriction = s.pairFrictionCoefficient > 0 && !s.frictionFirst.empty();
        pairDamping = s.pairDampingCoefficient > 0 && !s.dampingFirst.empty();
        tableDamping = s.tableDampingCoefficient > 0;
        rolling = s.rollingCoefficient > 0;
        dissipation.assign(2 * n, Vec3());
        sx.assign(n, 0.0);
        sy.assign(n, 0.0);
        sz.assign(n, 0.0);
        savedForces.assign(numParticles, Vec3());
        reference.assign(n, Vec3());
        inverseMass.assign(n, 0.0);
        for (int i = 0; i < n; i++)
            inverseMass[i] = isClamped[i] ? 0.0 : 1.0 / mass[i];
        detectChain();
        forcesValid = false;
    }

    /** Whether constraint c couples (shares a sphere) only with c - 1 and c + 1 (cyclically when closed): a chain
     *  or a ring of links in order, whose Newton systems are (cyclic) tridiagonal and solved directly. */
    void detectChain() {
        const std::vector<int>& a = settings.constraintFirst;
        const std::vector<int>& b = settings.constraintSecond;
        const int m = (int) a.size();
        chain = m >= 3;
        closed = false;
        auto shares = [&](int c, int d) { return a[c] == a[d] || a[c] == b[d] || b[c] == a[d] || b[c] == b[d]; };
        for (int c = 0; c < m && chain; c++)
            for (int d = 0; d < m && chain; d++) {
                if (d == c || !shares(c, d))
                    continue;
                const bool adjacent = d == c - 1 || d == c + 1 || (c == 0 && d == m - 1) || (c == m - 1 && d == 0);
                if (!adjacent)
                    chain = false;
                if ((c == 0 && d == m - 1) || (c == m - 1 && d == 0))
                    closed = true;
            }
        sub.assign(m, 0.0);
        diag.assign(m, 0.0);
        sup.assign(m, 0.0);
        rhs.assign(m, 0.0);
        work.assign(m, 0.0);
        z.assign(m, 0.0);
    }

    /** d(s_c . (x_j - x_i))/d lambda_d: the coupling of constraint d's impulse along `q_d` to constraint c's axis
     *  `s_c` (zero unless they share a sphere). */
    double coupling(int c, int d, const Vec3& sc, const Vec3& qd) const {
        const int ic = settings.constraintFirst[c], jc = settings.constraintSecond[c];
        const int id = settings.constraintFirst[d], jd = settings.constraintSecond[d];
        auto sigma = [&](int k) { return k == jd ? 1.0 : (k == id ? -1.0 : 0.0); };
        return sc.dot(qd) * (sigma(jc) * inverseMass[jc] - sigma(ic) * inverseMass[ic]);
    }

    /** Solves the (cyclic) tridiagonal system in sub/diag/sup (corners sub[0] = A[0][m-1], sup[m-1] = A[m-1][0]
     *  when closed) for rhs, in place (Thomas algorithm; Sherman-Morrison for the corners). */
    void solveTridiagonal(std::vector<double>& x) {
        const int m = (int) diag.size();
        auto thomas = [&](const std::vector<double>& d, std::vector<double>& r) {
            // r is overwritten by the solution; work holds the modified super-diagonal
            double beta = d[0];
            r[0] /= beta;
            for (int c = 1; c < m; c++) {
                work[c] = sup[c - 1] / beta;
                beta = d[c] - sub[c] * work[c];
                r[c] = (r[c] - sub[c] * r[c - 1]) / beta;
            }
            for (int c = m - 2; c >= 0; c--)
                r[c] -= work[c + 1] * r[c + 1];
        };
        if (!closed) {
            thomas(diag, x);
            return;
        }
        const double alpha = sup[m - 1], beta = sub[0];     // A[m-1][0], A[0][m-1]
        const double gamma = -diag[0];
        modified = diag;
        modified[0] -= gamma;
        modified[m - 1] -= alpha * beta / gamma;
        const double s0 = sub[0], sm = sup[m - 1];
        sub[0] = 0.0;
        sup[m - 1] = 0.0;
        thomas(modified, x);
        std::fill(z.begin(), z.end(), 0.0);
        z[0] = gamma;
        z[m - 1] = alpha;
        thomas(modified, z);
        const double factor = (x[0] + beta * x[m - 1] / gamma) / (1.0 + z[0] + beta * z[m - 1] / gamma);
        for (int c = 0; c < m; c++)
            x[c] -= factor * z[c];
        sub[0] = s0;
        sup[m - 1] = sm;
    }

    /** Fills sub/diag/sup with coupling(c, d) of axes s (rows) and impulse directions q (columns). */
    void assemble(const std::vector<Vec3>& s, const std::vector<Vec3>& q) {
        const int m = (int) diag.size();
        for (int c = 0; c < m; c++) {
            const int prev = c == 0 ? m - 1 : c - 1, next = c == m - 1 ? 0 : c + 1;
            diag[c] = coupling(c, c, s[c], q[c]);
            sub[c] = (c > 0 || closed) ? coupling(c, prev, s[c], q[prev]) : 0.0;
            sup[c] = (c < m - 1 || closed) ? coupling(c, next, s[c], q[next]) : 0.0;
        }
    }

    /** Adds w_k sum_d lambda_d q_d sigma_dk to x (and the same over h to v when h > 0). */
    void applyImpulses(const std::vector<double>& lambda, const std::vector<Vec3>& q, std::vector<Vec3>& x,
                       std::vector<Vec3>* v, double h) {
        for (size_t c = 0; c < lambda.size(); c++) {
            const int i = settings.constraintFirst[c], j = settings.constraintSecond[c];
            const Vec3 dq = q[c] * lambda[c];
            x[i] -= dq * inverseMass[i];
            x[j] += dq * inverseMass[j];
            if (v != nullptr) {
                (*v)[i] -= dq * (inverseMass[i] / h);
                (*v)[j] += dq * (inverseMass[j] / h);
            }
        }
    }

    void invalidateForces() override { forcesValid = false; }

    double computeKineticEnergy(ContextImpl& context) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        const std::vector<Vec3>& vel = *data->velocities;
        double energy = 0.0;
        for (size_t i = 0; i < mass.size(); i++)
            energy += mass[i] * vel[i].dot(vel[i]);
        return 0.5 * energy;
    }

    void execute(ContextImpl& context, double dt, int groups, int steps, double tolerance) override {
        auto* data = reinterpret_cast<OpenMM::ReferencePlatform::PlatformData*>(context.getPlatformData());
        std::vector<Vec3>& pos = *data->positions;
        std::vector<Vec3>& vel = *data->velocities;
        std::vector<Vec3>& force = *data->forces;
        const int n = settings.numSpheres;
        const bool dissipative = friction || damping || pairFriction || pairDamping || tableDamping || rolling;
        const double dragFactor = settings.dragRate != 0.0 ? std::exp(-settings.dragRate * dt) : 1.0;
        const int slow = groups & settings.slowGroups, fast = groups & ~settings.slowGroups;
        const bool mts = slow != 0;
        const int interval = settings.slowInterval;
        for (int step = 0; step < steps; step++) {
            if (context.updateContextState())
                forcesValid = false;
            if (mts) {
                if (!forcesValid || groups != forceGroups) {
                    context.calcForcesAndEnergy(true, false, slow);
                    slowForces = force;
                    context.calcForcesAndEnergy(true, false, fast);
                    savedForces = force;
                    forceGroups = groups;
                    forcesValid = true;
                    phase = 0;                         // (re)start a cycle of slow kicks
                }
                if (phase == 0)
                    halfKick(pos, vel, interval * dt, slowForces);
            } else if (!forcesValid || groups != forceGroups) {
                context.calcForcesAndEnergy(true, false, groups);
                savedForces = force;
                forceGroups = groups;
            }
            halfKick(pos, vel, dt);
            if (dissipative) {
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
                dissipativeKick(pos, vel, dt);
                if (dragFactor != 1.0)
                    applyDrag(vel, dragFactor);
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
            } else {
                constrainedDrift(pos, vel, 1.0 * dt, tolerance);
                if (dragFactor != 1.0)
                    applyDrag(vel, dragFactor);
            }
            context.calcForcesAndEnergy(true, false, mts ? fast : groups);
            savedForces = force;
            forceGroups = groups;
            forcesValid = true;
            halfKick(pos, vel, dt);
            if (mts && ++phase == interval) {
                context.calcForcesAndEnergy(true, false, slow);
                slowForces = force;
                halfKick(pos, vel, interval * dt, slowForces);
                phase = 0;
            }
            if (!settings.constraintFirst.empty())
                projectVelocities(pos, vel, tolerance);
            data->time += dt;
            data->stepCount++;
        }
    }

private:
    void halfKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt) const {
        halfKick(pos, vel, dt, savedForces);
    }

    void halfKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt,
                  const std::vector<Vec3>& forces) const {
        const int n = settings.numSpheres;
        const double half = 0.5 * dt;
        for (int i = 0; i < n; i++) {
            const Vec3& k = kick[i];
            const Vec3& f = forces[i];
            for (int d = 0; d < 3; d++)
                vel[i][d] = vel[i][d] + k[d] * half * f[d] / mass[i];
        }
        for (int i = n; i < 2 * n; i++) {
            const Vec3& k = kick[i];
            const Vec3 torque = pos[i].cross(forces[i]);
            for (int d = 0; d < 3; d++)
                vel[i][d] = vel[i][d] + k[d] * half * torque[d] / mass[i];
        }
    }

    void drift(std::vector<Vec3>& pos, const std::vector<Vec3>& vel, double h) const {
        const int n = settings.numSpheres;
        for (int i = 0; i < n; i++)
            pos[i] = pos[i] + vel[i] * h;
        for (int i = n; i < 2 * n; i++)
            pos[i] = rotate(pos[i], vel[i], h);
    }

    /** Drift, then (with constraints) SHAKE: move the centres along the constraint directions of the positions
     *  before the drift until every |x_j - x_i| = d to the relative tolerance, and give the velocities the same
     *  correction over h (the position stage of RATTLE). */
    void constrainedDrift(std::vector<Vec3>& pos, std::vector<Vec3>& vel, double h, double tolerance) {
        const int n = settings.numSpheres;
        const size_t numConstraints = settings.constraintFirst.size();
        if (numConstraints == 0) {
            drift(pos, vel, h);
            return;
        }
        for (int i = 0; i < n; i++)
            reference[i] = pos[i];
        drift(pos, vel, h);
        if (chain) {
            // Newton on g_c = |s_c|^2 - d_c^2 with impulses along the pre-drift axes q_c: a direct solve per iteration
            const int m = (int) numConstraints;
            axes.resize(m);
            olds.resize(m);
            for (int c = 0; c < m; c++)
                olds[c] = reference[settings.constraintSecond[c]] - reference[settings.constraintFirst[c]];
            for (int iteration = 0; iteration < 100; iteration++) {
                bool converged = true;
                for (int c = 0; c < m; c++) {
                    axes[c] = pos[settings.constraintSecond[c]] - pos[settings.constraintFirst[c]];
                    const double d = settings.constraintDistance[c];
                    rhs[c] = 0.5 * (d * d - axes[c].dot(axes[c]));
                    if (std::fabs(rhs[c]) > tolerance * d * d)
                        converged = false;
                }
                if (converged)
                    return;
                assemble(axes, olds);
                solveTridiagonal(rhs);
                applyImpulses(rhs, olds, pos, &vel, h);
            }
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the distance constraints did not converge");
        }
        for (int iteration = 0; iteration < MAX_ITERATIONS; iteration++) {
            bool converged = true;
            for (size_t c = 0; c < numConstraints; c++) {
                const int i = settings.constraintFirst[c], j = settings.constraintSecond[c];
                const double wi = inverseMass[i], wj = inverseMass[j];
                if (wi + wj == 0.0)
                    continue;
                const double d = settings.constraintDistance[c];
                const Vec3 r = pos[j] - pos[i];
                const double diff = d * d - r.dot(r);
                if (std::fabs(diff) <= 2.0 * tolerance * d * d)
                    continue;
                converged = false;
                const Vec3 old = reference[j] - reference[i];
                const double g = OVER_RELAXATION * diff / (2.0 * (wi + wj) * old.dot(r));
                pos[i] -= old * (g * wi);
                pos[j] += old * (g * wj);
                vel[i] -= old * (g * wi / h);
                vel[j] += old * (g * wj / h);
            }
            if (converged)
                return;
        }
        throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the distance constraints did not converge");
    }

    /** The velocity stage of RATTLE: remove every constrained pair's relative velocity along its axis. */
    void projectVelocities(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double tolerance) {
        const size_t numConstraints = settings.constraintFirst.size();
        if (chain) {
            // linear in the multipliers: one direct solve, a second for the round-off
            const int m = (int) numConstraints;
            axes.resize(m);
            for (int c = 0; c < m; c++)
                axes[c] = pos[settings.constraintSecond[c]] - pos[settings.constraintFirst[c]];
            assemble(axes, axes);
            for (int iteration = 0; iteration < 2; iteration++) {
                for (int c = 0; c < m; c++)
                    rhs[c] = -axes[c].dot(vel[settings.constraintSecond[c]] - vel[settings.constraintFirst[c]]);
                solveTridiagonal(rhs);
                applyImpulses(rhs, axes, vel, nullptr, 0.0);
            }
            return;
        }
        for (int iteration = 0; iteration < MAX_ITERATIONS; iteration++) {
            bool converged = true;
            for (size_t c = 0; c < numConstraints; c++) {
                const int i = settings.constraintFirst[c], j = settings.constraintSecond[c];
                const double wi = inverseMass[i], wj = inverseMass[j];
                if (wi + wj == 0.0)
                    continue;
                const Vec3 r = pos[j] - pos[i];
                const Vec3 dv = vel[j] - vel[i];
                const double r2 = r.dot(r), rv = r.dot(dv);
                // |v_n| below tolerance x (the relative speed scale |dv| or 1e-300)
                if (std::fabs(rv) <= tolerance * std::sqrt(r2) * std::max(std::sqrt(dv.dot(dv)), 1e-300))
                    continue;
                converged = false;
                const double k = OVER_RELAXATION * rv / (r2 * (wi + wj));
                vel[i] += r * (k * wi);
                vel[j] -= r * (k * wj);
            }
            if (converged)
                return;
        }
        throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the velocity constraints did not converge");
    }

    static constexpr int MAX_ITERATIONS = 10000;
    /** Successive over-relaxation of the SHAKE/RATTLE sweeps (1 = plain Gauss-Seidel). A closed ring of stiff
     *  links converges slowly under plain sweeps; over-relaxation cuts the sweeps several-fold. */
    static constexpr double OVER_RELAXATION = 1.8;

    static void applyDrag(std::vector<Vec3>& vel, double factor) {
        // Every particle, as the CustomIntegrator's "v = v*exp(-rate*dt)" (slot particles have v = 0).
        for (Vec3& v : vel)
            v = v * factor;
    }

    void dissipativeKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt) {
        const int n = settings.numSpheres;
        for (int i = 0; i < 2 * n; i++)
            dissipation[i] = Vec3();
        if (friction) {
            const double a = settings.radius, mu = settings.frictionCoefficient, kappa = settings.kappa;
            for (int i = 0; i < n; i++) {
                if (isClamped[i])
                    continue;
                const double depth = a - pos[i][2];
                if (!(depth > 0))
                    continue;
                const double normal = settings.tableStiffness * depth * std::sqrt(depth);
                const Vec3& v = vel[i];
                const Vec3& w = vel[n + i];
                const double sx = v[0] - a * w[1], sy = v[1] + a * w[0];
                const double slip2 = sx * sx + sy * sy;
                const double slip = std::sqrt(slip2 + 1e-300);
                const double sStar = kappa * mu * normal * dt;
                // dR/ds: sticking (the impulse stops the slip exactly) or sliding (Coulomb).
                const double g = slip <= sStar ? 1.0 / (kappa * dt) : mu * normal / slip;
                const double gx = g * sx, gy = g * sy;
                dissipation[i] += Vec3(-gx, -gy, 0.0);
                dissipation[n + i] += Vec3(-a * gy, a * gx, 0.0);    // -dR/domega = (-a z) x F
            }
        }
        if (rolling) {
            // granular.rolling_resistance_dissipation: stick-slip in w = (omega_x, omega_y), mobility kappa = zeta/I,
            // load a k_t max(0, a - z)^{3/2}
            const double a = settings.rollingRadius, mu = settings.rollingCoefficient, kappa = settings.rollingKappa;
            for (int i = 0; i < n; i++) {
                if (isClamped[i])
                    continue;
                const double depth = a - pos[i][2];
                if (!(depth > 0))
                    continue;
                const double normal = a * settings.rollingStiffness * std::pow(depth, 1.5);
                const Vec3& w = vel[n + i];
                const double slip = std::sqrt(w[0] * w[0] + w[1] * w[1] + 1e-300);
                const double sStar = kappa * mu * normal * dt;
                const double g = slip <= sStar ? 1.0 / (kappa * dt) : mu * normal / slip;
                dissipation[n + i] += Vec3(-g * w[0], -g * w[1], 0.0);
            }
        }
        if (tableDamping) {
            // granular.table_damping_dissipation: F_z = -c (a - z)^{1/4} v_z
            const double a = settings.tableDampingRadius, c = settings.tableDampingCoefficient;
            for (int i = 0; i < n; i++) {
                if (isClamped[i])
                    continue;
                const double depth = a - pos[i][2];
                if (!(depth > 0))
                    continue;
                dissipation[i][2] -= c * std::pow(depth, 0.25) * vel[i][2];
            }
        }
        if (pairFriction)
            pairFrictionKick(pos, vel, dt);
        if (pairDamping) {
            const double d0 = settings.pairDampingDistance, d0Squared = d0 * d0, c = settings.pairDampingCoefficient;
            for (size_t p = 0; p < settings.dampingFirst.size(); p++)
                dampPair(pos, vel, settings.dampingFirst[p], settings.dampingSecond[p], d0Squared, d0, c);
        }
        if (damping) {
            const double d0Squared = settings.contactDistance * settings.contactDistance;
            if (HAS_AVX512_INTEGRATOR) {
                for (int i = 0; i < n; i++) {
                    sx[i] = pos[i][0];
                    sy[i] = pos[i][1];
                    sz[i] = pos[i][2];
                }
                for (int i = 0; i < n - 1; i++)
                    dampingCandidatesAvx512(pos, vel, i, d0Squared);
            } else {
                for (int i = 0; i < n - 1; i++)
                    for (int j = i + 1; j < n; j++)
                        dampPair(pos, vel, i, j, d0Squared);
            }
        }
        for (int i = 0; i < 2 * n; i++) {
            const Vec3& k = kick[i];
            for (int d = 0; d < 3; d++)
                if (k[d] != 0.0)
                    vel[i][d] = vel[i][d] + dt * dissipation[i][d] / mass[i];
        }
    }

    /** Normal damping of the pair (i, j) if it is in contact (r < d0) and not two clamped spheres. */
    inline void dampPair(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel, int i, int j,
                         double d0Squared) {
        dampPair(pos, vel, i, j, d0Squared, settings.contactDistance, settings.dampingCoefficient);
    }

    inline void dampPair(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel, int i, int j,
                         double d0Squared, double d0, double coefficient) {
        const Vec3 r = pos[j] - pos[i];
        const double r2 = r.dot(r);
        if (!(r2 < d0Squared) || (isClamped[i] && isClamped[j]))
            return;
        const double dist = std::sqrt(r2);
        if (dist == 0.0)
            return;
        const double vn = (vel[j] - vel[i]).dot(r) / dist;
        const double delta = d0 - dist;
        if (!(delta > 0))
            return;
        const Vec3 f = r * (coefficient * std::sqrt(std::sqrt(delta)) * vn / dist);
        dissipation[i] += f;
        dissipation[j] -= f;
    }

    /** granular.pair_friction_dissipation on the listed pairs: slip of the midpoint contact
     *  u_t = P (v_j - v_i - (r/2)(w_i + w_j) x n), load k max(0, d0 - r)^{3/2}, kappa_e = (zeta/m)(2 + 1.25 (r/a)^2);
     *  G = dR/du = u_t/(kappa_e h) (stick, |u_t| <= kappa_e mu F_n h) or mu F_n u_t/|u_t|; F_i = -F_j = G,
     *  T_i = T_j = -dR/dw = (r/2) n x G. */
    void pairFrictionKick(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel, double dt) {
        const int n = settings.numSpheres;
        const double mu = settings.pairFrictionCoefficient, k = settings.pairFrictionStiffness;
        const double a = settings.pairFrictionRadius, d0 = settings.pairFrictionDistance;
        const double inverseMass = settings.pairFrictionInverseMass, d0Squared = d0 * d0;
        for (size_t p = 0; p < settings.frictionFirst.size(); p++) {
            const int i = settings.frictionFirst[p], j = settings.frictionSecond[p];
            if (isClamped[i] && isClamped[j])
                continue;
            const Vec3 d = pos[j] - pos[i];
            const double r2 = d.dot(d);
            if (!(r2 < d0Squared))
                continue;
            const double r = std::sqrt(r2);
            const double depth = d0 - r;
            if (!(depth > 0) || r == 0.0)
                continue;
            const Vec3 normalDir = d / r;
            const Vec3 w = vel[n + i] + vel[n + j];
            const Vec3 u = vel[j] - vel[i] - w.cross(normalDir) * (0.5 * r);
            const Vec3 ut = u - normalDir * u.dot(normalDir);
            const double slip = std::sqrt(ut.dot(ut) + 1e-300);
            const double normal = k * std::pow(depth, 1.5);
            const double ratio = r / a;
            const double kappa = inverseMass * (2.0 + 1.25 * ratio * ratio);
            const double sStar = kappa * mu * normal * dt;
            const double g = slip <= sStar ? 1.0 / (kappa * dt) : mu * normal / slip;
            const Vec3 G = ut * g;
            dissipation[i] += G;
            dissipation[j] -= G;
            const Vec3 torque = normalDir.cross(G) * (0.5 * r);
            dissipation[n + i] += torque;
            dissipation[n + j] += torque;
        }
    }

    /** Row i of the pair search with an AVX-512 distance filter (a wider threshold, so no contact is dropped):
     *  the same pairs in the same order as the plain loop, so the same sums to the bit. */
    __attribute__((target("avx512f")))
    void dampingCandidatesAvx512(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel, int i,
                                 double d0Squared) {
        const int n = settings.numSpheres;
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
                dampPair(pos, vel, i, j + lane, d0Squared);
            }
        }
    }

    RigidDipoleSettings settings;
    std::vector<double> sx, sy, sz;     // structure-of-arrays centres for the vector contact filter
    int numParticles = 0;
    std::vector<double> mass;
    std::vector<Vec3> kick, dissipation, savedForces, reference;
    std::vector<double> inverseMass;     // 1/m of the centres, 0 for clamped spheres (constraints)
    bool chain = false, closed = false;  // constraints form a chain (ring when closed) of links in order
    std::vector<double> sub, diag, sup, rhs, work, z, modified;
    std::vector<Vec3> axes, olds;
    std::vector<char> isClamped;
    bool friction = false, damping = false, forcesValid = false;
    bool pairFriction = false, pairDamping = false, tableDamping = false, rolling = false;
    int forceGroups = 0;
    int phase = 0;                       // inner steps done in the current cycle of slow kicks
    std::vector<Vec3> slowForces;
};

class MagnetIntegratorKernelFactory : public OpenMM::KernelFactory {
public:
    OpenMM::KernelImpl* createKernelImpl(std::string name, const OpenMM::Platform& platform,
                                         ContextImpl& context) const override {
        if (name == IntegrateMagnetRigidDipoleStepKernel::Name())
            return new CpuIntegrateMagnetRigidDipoleStepKernel(name, platform);
        throw OpenMM::OpenMMException("MagnetIntegratorKernelFactory: unknown kernel " + name);
    }
};

class MagnetRigidDipoleIntegratorProxy : public OpenMM::SerializationProxy {
public:
    MagnetRigidDipoleIntegratorProxy() : SerializationProxy("MagnetRigidDipoleIntegrator") {}
    void serialize(const void* object, OpenMM::SerializationNode& node) const override {
        const auto& integrator = *reinterpret_cast<const MagnetRigidDipoleIntegrator*>(object);
        const RigidDipoleSettings& s = integrator.getSettings();
        node.setIntProperty("version", 1);
        node.setDoubleProperty("stepSize", integrator.getStepSize());
        node.setDoubleProperty("constraintTolerance", integrator.getConstraintTolerance());
        node.setIntProperty("integrationForceGroups", integrator.getIntegrationForceGroups());
        node.setIntProperty("numSpheres", s.numSpheres);
        node.setBoolProperty("planar", s.planar);
        node.setDoubleProperty("dragRate", s.dragRate);
        node.setDoubleProperty("frictionCoefficient", s.frictionCoefficient);
        node.setDoubleProperty("tableStiffness", s.tableStiffness);
        node.setDoubleProperty("radius", s.radius);
        node.setDoubleProperty("kappa", s.kappa);
        node.setDoubleProperty("dampingCoefficient", s.dampingCoefficient);
        node.setDoubleProperty("contactDistance", s.contactDistance);
        node.setDoubleProperty("pairFrictionCoefficient", s.pairFrictionCoefficient);
        node.setDoubleProperty("pairFrictionStiffness", s.pairFrictionStiffness);
        node.setDoubleProperty("pairFrictionRadius", s.pairFrictionRadius);
        node.setDoubleProperty("pairFrictionDistance", s.pairFrictionDistance);
        node.setDoubleProperty("pairFrictionInverseMass", s.pairFrictionInverseMass);
        node.setDoubleProperty("pairDampingCoefficient", s.pairDampingCoefficient);
        node.setDoubleProperty("pairDampingDistance", s.pairDampingDistance);
        node.setDoubleProperty("tableDampingCoefficient", s.tableDampingCoefficient);
        node.setDoubleProperty("tableDampingRadius", s.tableDampingRadius);
        node.setDoubleProperty("rollingCoefficient", s.rollingCoefficient);
        node.setDoubleProperty("rollingStiffness", s.rollingStiffness);
        node.setDoubleProperty("rollingRadius", s.rollingRadius);
        node.setDoubleProperty("rollingKappa", s.rollingKappa);
        node.setIntProperty("slowGroups", s.slowGroups);
        node.setIntProperty("slowInterval", s.slowInterval);
        OpenMM::SerializationNode& clamped = node.createChildNode("Clamped");
        for (int i : s.clamped)
            clamped.createChildNode("Sphere").setIntProperty("index", i);
        OpenMM::SerializationNode& constraints = node.createChildNode("Constraints");
        for (size_t c = 0; c < s.constraintFirst.size(); c++)
            constraints.createChildNode("Pair").setIntProperty("i", s.constraintFirst[c])
                .setIntProperty("j", s.constraintSecond[c]).setDoubleProperty("distance", s.constraintDistance[c]);
        OpenMM::SerializationNode& frictionPairs = node.createChildNode("FrictionPairs");
        for (size_t p = 0; p < s.frictionFirst.size(); p++)
            frictionPairs.createChildNode("Pair").setIntProperty("i", s.frictionFirst[p])
                .setIntProperty("j", s.frictionSecond[p]);
        OpenMM::SerializationNode& dampingPairs = node.createChildNode("DampingPairs");
        for (size_t p = 0; p < s.dampingFirst.size(); p++)
            dampingPairs.createChildNode("Pair").setIntProperty("i", s.dampingFirst[p])
                .setIntProperty("j", s.dampingSecond[p]);
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        if (node.getIntProperty("version") != 1)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: unsupported serialization version");
        RigidDipoleSettings s;
        s.numSpheres = node.getIntProperty("numSpheres");
        s.planar = node.getBoolProperty("planar", false);
        s.dragRate = node.getDoubleProperty("dragRate", 0.0);
        s.frictionCoefficient = node.getDoubleProperty("frictionCoefficient", 0.0);
        s.tableStiffness = node.getDoubleProperty("tableStiffness", 0.0);
        s.radius = node.getDoubleProperty("radius", 0.0);
        s.kappa = node.getDoubleProperty("kappa", 0.0);
        s.dampingCoefficient = node.getDoubleProperty("dampingCoefficient", 0.0);
        s.contactDistance = node.getDoubleProperty("contactDistance", 0.0);
        s.pairFrictionCoefficient = node.getDoubleProperty("pairFrictionCoefficient", 0.0);
        s.pairFrictionStiffness = node.getDoubleProperty("pairFrictionStiffness", 0.0);
        s.pairFrictionRadius = node.getDoubleProperty("pairFrictionRadius", 0.0);
        s.pairFrictionDistance = node.getDoubleProperty("pairFrictionDistance", 0.0);
        s.pairFrictionInverseMass = node.getDoubleProperty("pairFrictionInverseMass", 0.0);
        s.pairDampingCoefficient = node.getDoubleProperty("pairDampingCoefficient", 0.0);
        s.pairDampingDistance = node.getDoubleProperty("pairDampingDistance", 0.0);
        s.tableDampingCoefficient = node.getDoubleProperty("tableDampingCoefficient", 0.0);
        s.tableDampingRadius = node.getDoubleProperty("tableDampingRadius", 0.0);
        s.rollingCoefficient = node.getDoubleProperty("rollingCoefficient", 0.0);
        s.rollingStiffness = node.getDoubleProperty("rollingStiffness", 0.0);
        s.rollingRadius = node.getDoubleProperty("rollingRadius", 0.0);
        s.rollingKappa = node.getDoubleProperty("rollingKappa", 0.0);
        s.slowGroups = node.getIntProperty("slowGroups", 0);
        s.slowInterval = node.getIntProperty("slowInterval", 1);
        if (s.slowInterval < 1)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: slowInterval must be >= 1");
        if (node.hasProperty("numSpheres"))
            for (const auto& child : node.getChildren())
                if (child.getName() == "Clamped") {
                    for (const auto& sphere : child.getChildren())
                        s.clamped.push_back(sphere.getIntProperty("index"));
                } else if (child.getName() == "Constraints") {
                    for (const auto& pair : child.getChildren()) {
                        s.constraintFirst.push_back(pair.getIntProperty("i"));
                        s.constraintSecond.push_back(pair.getIntProperty("j"));
                        s.constraintDistance.push_back(pair.getDoubleProperty("distance"));
                    }
                } else if (child.getName() == "FrictionPairs") {
                    for (const auto& pair : child.getChildren()) {
                        s.frictionFirst.push_back(pair.getIntProperty("i"));
                        s.frictionSecond.push_back(pair.getIntProperty("j"));
                    }
                } else if (child.getName() == "DampingPairs") {
                    for (const auto& pair : child.getChildren()) {
                        s.dampingFirst.push_back(pair.getIntProperty("i"));
                        s.dampingSecond.push_back(pair.getIntProperty("j"));
                    }
                }
        auto* integrator = new MagnetRigidDipoleIntegrator(node.getDoubleProperty("stepSize"), s);
        integrator->setConstraintTolerance(node.getDoubleProperty("constraintTolerance", 1e-5));
        integrator->setIntegrationForceGroups(node.getIntProperty("integrationForceGroups", -1));
        return integrator;
    }
};

void registerIntegratorKernelFactory(OpenMM::Platform& platform) {
    platform.registerKernelFactory(IntegrateMagnetRigidDipoleStepKernel::Name(), new MagnetIntegratorKernelFactory());
}

void registerIntegratorSerializationProxy() {
    OpenMM::SerializationProxy::registerProxy(typeid(MagnetRigidDipoleIntegrator),
                                              new MagnetRigidDipoleIntegratorProxy());
}

}  // namespace MagnetPlugin
