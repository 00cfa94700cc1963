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
 * Without dissipation and drag the two half drifts are one full drift (as in the CustomIntegrator). With distance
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
#include "magnet_forces.h"
#include "neighbour_list.h"
#include "plugin_support.h"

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

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <istream>
#include <map>
#include <memory>
#include <ostream>
#include <sstream>
#include <string>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

using OpenMM::ContextImpl;
using OpenMM::Vec3;

/* ---------------------------------------------------------------------------------------------------------------
 * Dissipative terms (issue 19's shape): each velocity-dependent law is one node of the integrator's XML
 * (<Dissipation><TableFriction .../><GranularContact .../></Dissipation>), parsed into a DissipationSpec (its type
 * and properties) and, when the kernel is initialised, into a DissipativeTerm with its own kick() and state. A new
 * law is one class here and one entry in makeTerm(); the Python side is one node class in native/integrator.py.
 *
 * Energy accounting: every term writes its forces and torques per mechanism into its own arrays; the kernel sums
 * them into one kick v2 = v1 + K h F/m and credits each mechanism with its exact share of the kick's kinetic energy
 * change, W_k = h sum K F_k . (v1 + v2)/2 (the shares add up to the change exactly). A term that stores energy (the
 * tangential spring of GranularContact) reports it, and its dissipation is -W_k - U_k. The ledger (dissipated and
 * stored energy per mechanism) is read through ommMagnetsIntegratorLedger() and is part of the checkpoint, with
 * each term's per-contact state.
 * ------------------------------------------------------------------------------------------------------------- */

/** The context parameter of a time-dependent force (omm_magnets.forces.FIELD_TIME), in the step's time unit. */
static const char* const FIELD_TIME = "field_time";

/** One dissipative term as written in the XML: its node name and its properties (as strings, as OpenMM keeps them). */
struct DissipationSpec {
    std::string type;
    std::map<std::string, std::string> properties;
    double number(const std::string& key) const {
        auto it = properties.find(key);
        if (it == properties.end())
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: " + type + " needs the property " + key);
        return std::stod(it->second);
    }
    /** A per-sphere list written as space-separated numbers, or an empty one where the property is absent. */
    std::vector<double> numbers(const std::string& key) const {
        std::vector<double> values;
        auto it = properties.find(key);
        if (it == properties.end())
            return values;
        std::istringstream stream(it->second);
        std::string word;
        while (stream >> word)
            values.push_back(std::stod(word));
        return values;
    }
};

/** What a term's kick reads: mid-step positions, velocities after the first half kick, the step, the layout. */
struct KickInput {
    const std::vector<Vec3>& pos;
    const std::vector<Vec3>& vel;
    double dt;
    int n;
    const std::vector<char>& isClamped;
    bool update;          // advance the per-contact history (false: a force evaluation at a (re)start)
};

static void writeDoubles(std::ostream& stream, const double* values, size_t count) {
    stream.write(reinterpret_cast<const char*>(values), sizeof(double) * count);
}

static void readDoubles(std::istream& stream, double* values, size_t count) {
    stream.read(reinterpret_cast<char*>(values), sizeof(double) * count);
}

static void writeInt(std::ostream& stream, long long value) {
    stream.write(reinterpret_cast<const char*>(&value), sizeof(value));
}

static long long readInt(std::istream& stream) {
    long long value = 0;
    stream.read(reinterpret_cast<char*>(&value), sizeof(value));
    return value;
}

class DissipativeTerm {
public:
    DissipativeTerm(int numMechanisms, int numParticles)
        : forces(numMechanisms, std::vector<Vec3>(numParticles)), work(numMechanisms, 0.0) {}
    virtual ~DissipativeTerm() = default;
    /** Adds this term's force (centres) and torque (orientation particles) per mechanism to forces[k]. */
    virtual void kick(const KickInput& input) = 0;
    /** True: a contact force evaluated with the conservative forces (end-of-step positions, half-step velocities,
     *  as LAMMPS's velocity Verlet) and applied in both half kicks; false: the mid-step dissipative kick. */
    virtual bool verlet() const { return false; }
    /** Energy stored by mechanism k now (a spring), internal units. */
    virtual double stored(int /*k*/) const { return 0.0; }
    virtual void writeState(std::ostream& /*stream*/) const {}
    virtual void readState(std::istream& /*stream*/) {}
    int numMechanisms() const { return (int) forces.size(); }
    /** Dissipated energy of mechanism k so far (>= 0 for a dissipative law): minus its work, minus what it stores. */
    double dissipated(int k) const { return -work[k] - stored(k); }
    std::vector<std::vector<Vec3>> forces;   // [mechanism][particle]
    std::vector<double> work;                // cumulative work of each mechanism's kicks
};

/** forces.table_friction_dissipation: the exact single-contact stick-slip impulse at the table, load
 *  N = k_t max(0, a - z)^{3/2}, slip s = (v_x - a w_y, v_y + a w_x), s* = kappa mu N h: F = -s/(kappa h) when
 *  |s| <= s* (the slip stops in the step) else -mu N s/|s|; torque (-a z) x F. One contact per sphere only. */
class TableFrictionTerm : public DissipativeTerm {
public:
    TableFrictionTerm(const DissipationSpec& s, int numParticles)
        : DissipativeTerm(1, numParticles), mu(s.number("coefficient")), stiffness(s.number("stiffness")),
          radius(s.number("radius")), kappa(s.number("kappa")) {}
    void kick(const KickInput& in) override {
        std::vector<Vec3>& f = forces[0];
        const int n = in.n;
        const double a = radius;
        for (int i = 0; i < n; i++) {
            if (in.isClamped[i])
                continue;
            const double depth = a - in.pos[i][2];
            if (!(depth > 0))
                continue;
            const double normal = stiffness * depth * std::sqrt(depth);
            const Vec3& v = in.vel[i];
            const Vec3& w = in.vel[n + i];
            const double sx = v[0] - a * w[1], sy = v[1] + a * w[0];
            const double slip = std::sqrt(sx * sx + sy * sy + 1e-300);
            const double sStar = kappa * mu * normal * in.dt;
            const double g = slip <= sStar ? 1.0 / (kappa * in.dt) : mu * normal / slip;
            const double gx = g * sx, gy = g * sy;
            f[i] += Vec3(-gx, -gy, 0.0);
            f[n + i] += Vec3(-a * gy, a * gx, 0.0);
        }
    }
private:
    double mu, stiffness, radius, kappa;
};

/** forces.contact_damping_dissipation: for every pair (not both clamped) at r = |x_j - x_i| < d0,
 *  F_j = -F_i = -c (d0 - r)^{1/4} v_n n, n = (x_j - x_i)/r, v_n = (v_j - v_i).n. */
class ContactDampingTerm : public DissipativeTerm {
public:
    ContactDampingTerm(const DissipationSpec& s, int numParticles)
        : DissipativeTerm(1, numParticles), coefficient(s.number("coefficient")),
          contactDistance(s.number("contactDistance")) {}
    void kick(const KickInput& in) override {
        const double d0Squared = contactDistance * contactDistance;
        for (const auto& p : neighbours.update(in.pos, in.n, contactDistance))
            dampPair(in, p.first, p.second, d0Squared);
    }
private:
    inline void dampPair(const KickInput& in, int i, int j, double d0Squared) {
        const Vec3 r = in.pos[j] - in.pos[i];
        const double r2 = r.dot(r);
        if (!(r2 < d0Squared) || (in.isClamped[i] && in.isClamped[j]))
            return;
        const double dist = std::sqrt(r2);
        if (dist == 0.0)
            return;
        const double vn = (in.vel[j] - in.vel[i]).dot(r) / dist;
        const double delta = contactDistance - dist;
        if (!(delta > 0))
            return;
        const Vec3 f = r * (coefficient * std::sqrt(std::sqrt(delta)) * vn / dist);
        forces[0][i] += f;
        forces[0][j] -= f;
    }
    double coefficient, contactDistance;
    NeighbourList neighbours;
};

/** The standard DEM contact of LAMMPS's `pair granular hertz/material E e nu damping coeff_restitution tangential
 *  mindlin NULL 1.0 mu` (every touching sphere pair) and `fix wall/gran granular ... zplane 0 NULL` (the table at
 *  z = 0), term by term (src/GRANULAR: granular_model.cpp, gran_sub_mod_{normal,damping,tangential}.cpp):
 *
 *   delta = 2a - r (pair; a - z at the table), n = (x_i - x_j)/r (pair; +z at the table), R* = a/2 (a),
 *   m* = m/2 (m), contact radius a_c = sqrt(R* delta);
 *   elastic normal force F_ne = (4/3) E* a_c delta, E* = E/(2(1 - nu^2)) for both: NOT applied here, it is the
 *     conservative Hertz contact (terms.HertzContact, terms.Table: k delta^{3/2}, k = (4/3) E* sqrt(R*)) whose
 *     energy is reported; this term recomputes it for the damping and the Coulomb limit;
 *   normal damping F_nd = -eta v_n n, v_n = (v_i - v_j).n, eta = d sqrt(m* F_ne/delta),
 *     d = -sqrt(5) ln e / sqrt(pi^2 + ln^2 e) (coeff_restitution for a Hertz law: exact for e, restitution.py);
 *   tangential (Mindlin, k_t = 8 G* a_c, G* = E/(4 (2 - nu)(1 + nu)) for both, "NULL"): relative tangential
 *     velocity v_tr = v_t - (a w_i + a w_j) x n (pair; a w_i x n at the table); the history xi is rotated onto the
 *     tangent plane keeping its length when |xi.n| k_t > 1e-10 F_sc, then xi += h v_tr; F_s = -k_t xi - x_t eta
 *     v_tr (x_t = 1.0); Coulomb: F_sc = mu |F_ne + F_nd|; if |F_s| > F_sc: F_s *= F_sc/|F_s| and xi = -(F_s +
 *     x_t eta v_tr)/k_t (the spring rescaled on slip), or F_s = 0 when xi = 0;
 *   force on i: F_nd n + F_s, on j its opposite; torques T_i = -(n x F_s)(a - delta/2), T_j the same vector
 *     times (a - delta/2) (pair); T_i = -(n x F_s) a at the table.
 *  Spheres of different radii and masses (the optional per-sphere lists `radii` and `masses`): delta = a_i + a_j - r,
 *  R* = a_i a_j/(a_i + a_j), m* = m_i m_j/(m_i + m_j), v_tr = v_t - (a_i w_i + a_j w_j) x n, torque arms a_i - delta/2
 *  and a_j - delta/2 (pair); at the table delta = a_i - z, R* = a_i, m* = m_i (LAMMPS's GranularModel with radi,
 *  radj and its meff). Without the lists every sphere is (radius, mass) and the identical-sphere expressions run.
 *  A pair with a clamped sphere has the other's mass as m* (LAMMPS's meff of a frozen atom, fix freeze).
 *  The history of a contact is created at zero when it closes and deleted when it opens (r >= 2a, z >= a).
 *  Mechanisms: 0 sphere normal damping, 1 sphere tangential, 2 table normal damping, 3 table tangential; the
 *  springs' energy (1/2) k_t |xi|^2 is the stored energy of 1 and 3. */
class GranularContactTerm : public DissipativeTerm {
public:
    GranularContactTerm(const DissipationSpec& s, int numParticles)
        : DissipativeTerm(4, numParticles), radius(s.number("radius")), mass(s.number("mass")),
          normalPair(s.number("normalPair")), normalTable(s.number("normalTable")),
          shearPair(s.number("shearPair")), shearTable(s.number("shearTable")), damp(s.number("damping")),
          tangentialDamping(s.number("tangentialDamping")), muPair(s.number("frictionPair")),
          muTable(s.number("frictionTable")), table(s.number("table") != 0.0), radii(s.numbers("radii")),
          masses(s.numbers("masses")), walls(s.numbers("walls")) {
        if (radii.size() != masses.size())
            throw OpenMM::OpenMMException("GranularContact: radii and masses must be given together, one per sphere");
        if (walls.size() % 7 != 0)
            throw OpenMM::OpenMMException("GranularContact: walls are 7 numbers each (point, unit normal, mu)");
        cutoff = 2.0 * radius;
        for (double a : radii)
            cutoff = std::max(cutoff, 2.0 * a);
    }

    void kick(const KickInput& in) override {
        const int n = in.n;
        // sphere-sphere contacts: merge the new (sorted) pair list with the old one to carry each history over
        newPairs.clear();
        size_t old = 0;
        storedPair = 0.0;
        const bool each = !radii.empty();
        if (each && (int) radii.size() != n)
            throw OpenMM::OpenMMException("GranularContact: radii and masses need one value per sphere");
        for (const auto& p : neighbours.update(in.pos, n, cutoff)) {
            const int i = p.first, j = p.second;
            if (in.isClamped[i] && in.isClamped[j])
                continue;
            while (old < pairContacts.size() && key(pairContacts[old]) < key(i, j))
                old++;
            Vec3 history;
            if (old < pairContacts.size() && key(pairContacts[old]) == key(i, j))
                history = pairContacts[old].history;
            const Vec3 dx = in.pos[i] - in.pos[j];
            const double r = std::sqrt(dx.dot(dx));
            const double ai = each ? radii[i] : radius, aj = each ? radii[j] : radius;
            const double delta = (each ? ai + aj : 2.0 * radius) - r;
            if (!(delta > 0) || r == 0.0)
                continue;
            const Vec3 nx = dx / r;
            const Vec3 vr = in.vel[i] - in.vel[j];
            const Vec3 wr = each ? in.vel[n + i] * ai + in.vel[n + j] * aj : (in.vel[n + i] + in.vel[n + j]) * radius;
            const double reff = each ? ai * aj / (ai + aj) : 0.5 * radius;
            double meff = each ? masses[i] * masses[j] / (masses[i] + masses[j]) : 0.5 * mass;
            // A clamped sphere is an infinite mass: the reduced mass is the other sphere's, so the damping gives
            // the requested restitution against it too (LAMMPS's pair granular does the same for a frozen atom,
            // fix freeze; with m/2 an e = 0.5 asked came out 0.616, tests/test_truth_contacts.py)
            if (in.isClamped[i])
                meff = each ? masses[j] : mass;
            else if (in.isClamped[j])
                meff = each ? masses[i] : mass;
            double k = 0.0;
            const Vec3 fs = contact(nx, vr, wr, delta, reff, meff, normalPair, shearPair, muPair,
                                    in.dt, in.update, history, 0, 1, i, j, k);
            const Vec3 torque = nx.cross(fs);
            forces[1][n + i] += torque * -(ai - 0.5 * delta);
            forces[1][n + j] += torque * -(aj - 0.5 * delta);
            newPairs.push_back({i, j, history});
            storedPair += 0.5 * k * history.dot(history);
        }
        pairContacts.swap(newPairs);
        wallKick(in, each);
        if (!table)
            return;
        newTable.clear();
        old = 0;
        storedTable = 0.0;
        for (int i = 0; i < n; i++) {
            if (in.isClamped[i])
                continue;
            const double z = in.pos[i][2];
            const double ai = each ? radii[i] : radius, mi = each ? masses[i] : mass;
            const double delta = ai - z;
            if (!(delta > 0) || !(z > 0))
                continue;
            while (old < tableContacts.size() && tableContacts[old].i < i)
                old++;
            Vec3 history;
            if (old < tableContacts.size() && tableContacts[old].i == i)
                history = tableContacts[old].history;
            const Vec3 nx(0.0, 0.0, 1.0);
            const Vec3 wr = in.vel[n + i] * ai;
            double k = 0.0;
            const Vec3 fs = contact(nx, in.vel[i], wr, delta, ai, mi, normalTable, shearTable, muTable,
                                    in.dt, in.update, history, 2, 3, i, -1, k);
            forces[3][n + i] += nx.cross(fs) * -ai;
            newTable.push_back({i, -1, history});
            storedTable += 0.5 * k * history.dot(history);
        }
        tableContacts.swap(newTable);
    }

    /** The walls: planes through p with unit normal n (the side the spheres are on), each with its own Coulomb mu;
     *  sphere i touches wall w where its distance d = (x_i - p).n is below a_i: the table's law with n for +z and d
     *  for z (R* = a_i, m* = m_i, torque arm a_i), its history kept per (wall, sphere) and credited to the table's
     *  mechanisms (2, 3). */
    void wallKick(const KickInput& in, bool each) {
        const int n = in.n;
        newWalls.clear();
        size_t old = 0;
        storedWalls = 0.0;
        for (int w = 0; 7 * w < (int) walls.size(); w++) {
            const Vec3 point(walls[7 * w], walls[7 * w + 1], walls[7 * w + 2]);
            const Vec3 nx(walls[7 * w + 3], walls[7 * w + 4], walls[7 * w + 5]);
            const double mu = walls[7 * w + 6];
            for (int i = 0; i < n; i++) {
                if (in.isClamped[i])
                    continue;
                const double ai = each ? radii[i] : radius, mi = each ? masses[i] : mass;
                const double d = (in.pos[i] - point).dot(nx);
                const double delta = ai - d;
                if (!(delta > 0) || !(d > 0))
                    continue;
                while (old < wallContacts.size() && key(wallContacts[old]) < key(w, i))
                    old++;
                Vec3 history;
                if (old < wallContacts.size() && key(wallContacts[old]) == key(w, i))
                    history = wallContacts[old].history;
                const Vec3 wr = in.vel[n + i] * ai;
                double k = 0.0;
                const Vec3 fs = contact(nx, in.vel[i], wr, delta, ai, mi, normalTable, shearTable, mu, in.dt,
                                        in.update, history, 2, 3, i, -1, k);
                forces[3][n + i] += nx.cross(fs) * -ai;
                newWalls.push_back({w, i, history});
                storedWalls += 0.5 * k * history.dot(history);
            }
        }
        wallContacts.swap(newWalls);
    }

    double stored(int k) const override {
        return k == 1 ? storedPair : (k == 3 ? storedTable + storedWalls : 0.0);
    }
    bool verlet() const override { return true; }

    void writeState(std::ostream& stream) const override {
        // the walls' contacts only where there are walls: a run without them keeps its checkpoint layout
        std::vector<const std::vector<Contact>*> lists = {&pairContacts, &tableContacts};
        if (!walls.empty())
            lists.push_back(&wallContacts);
        for (const std::vector<Contact>* list : lists) {
            writeInt(stream, (long long) list->size());
            for (const Contact& c : *list) {
                writeInt(stream, c.i);
                writeInt(stream, c.j);
                const double h[3] = {c.history[0], c.history[1], c.history[2]};
                writeDoubles(stream, h, 3);
            }
        }
        writeDoubles(stream, &storedPair, 1);
        writeDoubles(stream, &storedTable, 1);
        if (!walls.empty())
            writeDoubles(stream, &storedWalls, 1);
    }

    void readState(std::istream& stream) override {
        std::vector<std::vector<Contact>*> lists = {&pairContacts, &tableContacts};
        if (!walls.empty())
            lists.push_back(&wallContacts);
        for (std::vector<Contact>* list : lists) {
            list->resize((size_t) readInt(stream));
            for (Contact& c : *list) {
                c.i = (int) readInt(stream);
                c.j = (int) readInt(stream);
                double h[3];
                readDoubles(stream, h, 3);
                c.history = Vec3(h[0], h[1], h[2]);
            }
        }
        readDoubles(stream, &storedPair, 1);
        readDoubles(stream, &storedTable, 1);
        if (!walls.empty())
            readDoubles(stream, &storedWalls, 1);
    }

private:
    struct Contact {
        int i, j;
        Vec3 history;
    };
    static long long key(int i, int j) { return ((long long) i << 32) | (unsigned) j; }
    static long long key(const Contact& c) { return key(c.i, c.j); }

    /** One contact (LAMMPS's GranularModel::calculate_forces with hertz/material, coeff_restitution, mindlin):
     *  adds the normal damping force to forces[normal] and the tangential force to forces[tangential] on i (and
     *  their opposites on j >= 0); updates the history; returns the tangential force on i and k_t in `k`. */
    Vec3 contact(const Vec3& nx, const Vec3& vr, const Vec3& wr, double delta, double reff, double meff,
                 double normalModulus, double shearModulus, double mu, double dt, bool update, Vec3& history,
                 int normal, int tangential, int i, int j, double& k) {
        const double vnnr = vr.dot(nx);
        const Vec3 vt = vr - nx * vnnr;
        const Vec3 vtr = vt - wr.cross(nx);
        const double contactRadius = std::sqrt(reff * delta);
        const double fne = normalModulus * contactRadius * delta;
        const double eta = damp * std::sqrt(std::max(0.0, meff * fne / delta));
        const double fdamp = -eta * vnnr;
        const double fscrit = mu * std::fabs(fne + fdamp);
        k = shearModulus * contactRadius;
        if (update) {
            const double rsht = history.dot(nx);
            if (std::fabs(rsht) * k > 1e-10 * fscrit) {
                const double length = std::sqrt(history.dot(history));
                history -= nx * rsht;
                const double projected = std::sqrt(history.dot(history));
                history *= projected > 0 ? length / projected : 0.0;
            }
            history += vtr * dt;
        }
        const Vec3 damping = vtr * (-tangentialDamping * eta);
        Vec3 fs = history * -k + damping;
        const double magnitude = std::sqrt(fs.dot(fs));
        if (magnitude > fscrit) {
            if (history.dot(history) != 0.0) {
                fs *= fscrit / magnitude;
                history = (fs - damping) * (-1.0 / k);
            } else {
                fs = Vec3();
            }
        }
        forces[normal][i] += nx * fdamp;
        forces[tangential][i] += fs;
        if (j >= 0) {
            forces[normal][j] -= nx * fdamp;
            forces[tangential][j] -= fs;
        }
        return fs;
    }

    double radius, mass, normalPair, normalTable, shearPair, shearTable, damp, tangentialDamping, muPair, muTable;
    bool table;
    std::vector<double> radii, masses;   // per sphere (mm, g), or empty: every sphere (radius, mass)
    std::vector<double> walls;           // 7 numbers a wall: point (mm), unit normal, mu
    std::vector<Contact> wallContacts, newWalls;
    double storedWalls = 0.0;
    double cutoff;                       // the largest contact distance, 2 max a
    NeighbourList neighbours;
    std::vector<Contact> pairContacts, newPairs, tableContacts, newTable;
    double storedPair = 0.0, storedTable = 0.0;
};

static std::unique_ptr<DissipativeTerm> makeTerm(const DissipationSpec& spec, int numParticles) {
    if (spec.type == "TableFriction")
        return std::unique_ptr<DissipativeTerm>(new TableFrictionTerm(spec, numParticles));
    if (spec.type == "ContactDamping")
        return std::unique_ptr<DissipativeTerm>(new ContactDampingTerm(spec, numParticles));
    if (spec.type == "GranularContact")
        return std::unique_ptr<DissipativeTerm>(new GranularContactTerm(spec, numParticles));
    throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: unknown dissipative term " + spec.type);
}

/** Settings of the integrator (everything but the step size and force groups, which the base class keeps). */
struct RigidDipoleSettings {
    int numSpheres = 0;
    bool planar = false;
    double dragRate = 0.0;               // 1/time
    std::vector<int> clamped;
    // The dissipative terms, in the order they are summed (see DissipativeTerm).
    std::vector<DissipationSpec> dissipation;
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
    virtual void ledger(std::vector<double>& out) const = 0;
    virtual void createCheckpoint(std::ostream& stream) const = 0;
    virtual void loadCheckpoint(std::istream& stream) = 0;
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
    void createCheckpoint(std::ostream& stream) const override {
        if (hasKernel)
            kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().createCheckpoint(stream);
    }
    void loadCheckpoint(std::istream& stream) override {
        if (hasKernel)
            kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().loadCheckpoint(stream);
    }
public:
    /** The ledger of the dissipative terms (IntegrateMagnetRigidDipoleStepKernel::ledger); false if unbound. */
    bool ledger(std::vector<double>& out) const {
        if (!hasKernel)
            return false;
        kernel.getAs<IntegrateMagnetRigidDipoleStepKernel>().ledger(out);
        return true;
    }
private:
    RigidDipoleSettings settings;
    OpenMM::Kernel kernel;
    bool hasKernel = false;
};

/** Rotate m about omega by the angle theta = |omega| h (Rodrigues: the CustomIntegrator's expression):
 *  m cos(theta) + (omega x m) sin(theta)/|omega| + omega (omega.m) (1 - cos(theta))/|omega|^2.
 *  Below theta = 0.05 (a step's rotation is ~1e-4 rad in this package's scenes) the three factors come from their
 *  Taylor series to theta^8, whose first omitted terms are below 3e-20 relative: the same numbers as libm's
 *  sin and cos to the last bit or so, without the call (sincos was 8 % of a 20-sphere step). */
static inline Vec3 rotate(const Vec3& m, const Vec3& w, double h) {
    const double w2 = w.dot(w);
    const double t2 = w2 * h * h;
    double c, s1, s2;
    if (t2 < 0.0025) {
        // cos t, sin(t)/t, (1 - cos t)/t^2 by Horner in t^2
        c = 1.0 + t2 * (-1.0 / 2 + t2 * (1.0 / 24 + t2 * (-1.0 / 720 + t2 * (1.0 / 40320))));
        s1 = h * (1.0 + t2 * (-1.0 / 6 + t2 * (1.0 / 120 + t2 * (-1.0 / 5040 + t2 * (1.0 / 362880)))));
        s2 = h * h * (1.0 / 2 + t2 * (-1.0 / 24 + t2 * (1.0 / 720 + t2 * (-1.0 / 40320 + t2 * (1.0 / 3628800)))));
    } else {
        const double wn = std::sqrt(w2);
        const double angle = wn * h;
        c = std::cos(angle);
        s1 = std::sin(angle) / wn;
        s2 = (1.0 - c) / w2;
    }
    return m * c + w.cross(m) * s1 + w * w.dot(m) * s2;
}

/* Four spheres at a time (the drift's rotations and the half kick's torques, issue 28): the compiler's 4-double
 * vectors (GCC/Clang vector_size: AVX2 registers where the build targets them, two NEON or SSE registers elsewhere),
 * each lane doing exactly the scalar code's operations in its order (-ffp-contract=off: no fused multiply-add), so
 * the numbers are the scalar code's to the bit; the spheres are gathered from and scattered back into OpenMM's
 * x y z triples. On an AVX2-only EPYC at N = 20 the drift took 87 instead of 200 ns a step and a half kick 51
 * instead of 80 (kernel loops alone, one core): a tenth of the whole step. */
typedef double Double4 __attribute__((vector_size(32)));
typedef long long Long4 __attribute__((vector_size(32)));
static_assert(sizeof(Vec3) == 3 * sizeof(double), "the flat loops read a Vec3 array as 3 doubles a particle");

/** The x, y and z of four consecutive Vec3s, one vector each. */
struct Vec3x4 {
    Double4 x, y, z;
};

static inline Vec3x4 gather4(const Vec3* v) {
    return {Double4{v[0][0], v[1][0], v[2][0], v[3][0]}, Double4{v[0][1], v[1][1], v[2][1], v[3][1]},
            Double4{v[0][2], v[1][2], v[2][2], v[3][2]}};
}

static inline void scatter4(Vec3* v, const Vec3x4& a) {
    for (int l = 0; l < 4; l++)
        v[l] = Vec3(a.x[l], a.y[l], a.z[l]);
}

/** rotate() of the four dipoles m4[0..3] by w4[0..3], lane by lane the same operations (Vec3's dot, cross and
 *  products written out in their order); false, with nothing written, where a lane's angle needs sin and cos. */
static inline bool rotate4(Vec3* m4, const Vec3* w4, double h) {
    const Vec3x4 w = gather4(w4);
    const Double4 w2 = w.x * w.x + w.y * w.y + w.z * w.z;
    const Double4 t2 = w2 * h * h;
    const Long4 small = t2 < 0.0025;
    if (!(small[0] & small[1] & small[2] & small[3]))
        return false;
    const Double4 c = 1.0 + t2 * (-1.0 / 2 + t2 * (1.0 / 24 + t2 * (-1.0 / 720 + t2 * (1.0 / 40320))));
    const Double4 s1 = h * (1.0 + t2 * (-1.0 / 6 + t2 * (1.0 / 120 + t2 * (-1.0 / 5040 + t2 * (1.0 / 362880)))));
    const Double4 s2 = h * h * (1.0 / 2 + t2 * (-1.0 / 24 + t2 * (1.0 / 720 + t2 * (-1.0 / 40320 + t2 * (1.0 / 3628800)))));
    const Vec3x4 m = gather4(m4);
    const Double4 wm = w.x * m.x + w.y * m.y + w.z * m.z;
    const Double4 cx = w.y * m.z - w.z * m.y, cy = w.z * m.x - w.x * m.z, cz = w.x * m.y - w.y * m.x;   // w x m
    scatter4(m4, {m.x * c + cx * s1 + w.x * wm * s2, m.y * c + cy * s1 + w.y * wm * s2,
                  m.z * c + cz * s1 + w.z * wm * s2});
    return true;
}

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
        terms.clear();
        for (const DissipationSpec& spec : s.dissipation)
            terms.push_back(makeTerm(spec, 2 * n));
        dissipation.assign(2 * n, Vec3());
        before.assign(2 * n, Vec3());
        contactForces.assign(2 * n, Vec3());
        contactValid = false;
        hasContactTerms = hasMidstepTerms = false;
        for (const auto& term : terms)
            (term->verlet() ? hasContactTerms : hasMidstepTerms) = true;
        savedForces.assign(numParticles, Vec3());
        reference.assign(n, Vec3());
        inverseMass.assign(n, 0.0);
        for (int i = 0; i < n; i++)
            inverseMass[i] = isClamped[i] ? 0.0 : 1.0 / mass[i];
        // the half kick's K / m (K / I), one multiplication a component instead of a division (at 20 spheres the
        // divisions were a tenth of the integrator's time)
        kickOverMass.resize(2 * n);
        for (int i = 0; i < 2 * n; i++)
            kickOverMass[i] = mass[i] != 0.0 ? kick[i] * (1.0 / mass[i]) : Vec3();
        orientationKick.clear();           // the same factors, four orientation particles a vector (halfKick)
        for (int i = n; i + 4 <= 2 * n; i += 4)
            orientationKick.push_back(gather4(&kickOverMass[i]));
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

    void invalidateForces() override {
        if (settingFieldTime)        // the kernel's own change of the field's time: the step evaluates the forces next
            return;
        forcesValid = false;
        contactValid = false;
    }

    /** Sets the context parameter FIELD_TIME (ContextImpl::setParameter tells the integrator that the state changed,
     *  which must not drop the contact forces of the step in progress). */
    void setFieldTime(ContextImpl& context, double time) {
        settingFieldTime = true;
        context.setParameter(FIELD_TIME, time);
        settingFieldTime = false;
    }
    bool settingFieldTime = false;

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
        const bool dissipative = hasMidstepTerms;
        velocities = &vel;
        positions = &pos;
        const double dragFactor = settings.dragRate != 0.0 ? std::exp(-settings.dragRate * dt) : 1.0;
        const int slow = groups & settings.slowGroups, fast = groups & ~settings.slowGroups;
        const bool mts = slow != 0;
        const int interval = settings.slowInterval;
        // A time-dependent field (omm_magnets.forces.FIELD_TIME): its forces are evaluated at the time of the
        // positions, t at a (re)start and t + dt at the end of the step, as the CustomIntegrator does.
        const bool timed = context.getParameters().count(FIELD_TIME) != 0;
        for (int step = 0; step < steps; step++) {
            if (context.updateContextState())
                forcesValid = false;
            if (timed && (!forcesValid || groups != forceGroups))
                setFieldTime(context, data->time);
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
            if (hasContactTerms && !contactValid) {
                // Resuming from a checkpoint (Context::loadCheckpoint tells the integrator that the positions
                // changed, which drops the contact forces): reuse the saved ones when the state is exactly the
                // checkpointed state, since they were evaluated with half-step velocities that a restart lacks.
                if (restoredValid && sameState(pos, vel)) {
                    contactForces = restoredForces;
                    contactValid = true;
                } else {
                    computeContactForces(pos, vel, dt, false);
                }
                restoredValid = false;
            }
            halfKick(pos, vel, dt);
            if (dissipative) {
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
                dissipativeKick(pos, vel, dt);
                if (dragFactor != 1.0)
                    applyDrag(vel, dragFactor);
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
            } else if (dragFactor != 1.0) {
                // mid-step drag, as the CustomIntegrator: after the full drift it was first order in dt
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
                applyDrag(vel, dragFactor);
                constrainedDrift(pos, vel, 0.5 * dt, tolerance);
            } else {
                constrainedDrift(pos, vel, 1.0 * dt, tolerance);
            }
            if (timed)
                setFieldTime(context, data->time + dt);
            context.calcForcesAndEnergy(true, false, mts ? fast : groups);
            savedForces = force;
            forceGroups = groups;
            forcesValid = true;
            if (hasContactTerms)
                computeContactForces(pos, vel, dt, true);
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
    /** The half kick of the integration forces and, with contact terms, of their forces and torques too (each
     *  mechanism credited with its share of the kick's kinetic energy change). */
    void halfKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt) {
        if (!hasContactTerms) {
            halfKick(pos, vel, dt, savedForces);
            return;
        }
        const int n = settings.numSpheres;
        const double half = 0.5 * dt;
        for (int i = 0; i < 2 * n; i++)
            before[i] = vel[i];
        for (int i = 0; i < n; i++) {
            const Vec3& k = kickOverMass[i];
            const Vec3 f = savedForces[i] + contactForces[i];
            for (int d = 0; d < 3; d++)
                vel[i][d] += half * f[d] * k[d];
        }
        for (int i = n; i < 2 * n; i++) {
            const Vec3& k = kickOverMass[i];
            const Vec3 torque = pos[i].cross(savedForces[i]) + contactForces[i];
            for (int d = 0; d < 3; d++)
                vel[i][d] += half * torque[d] * k[d];
        }
        credit(half, true);
    }

    /** v += (h/2) K F / m (centres), omega += (h/2) K (m_hat x f_m) / I (orientations): the centres as one flat
     *  loop over their 3 n components, the orientations four at a time (rotate4's comment), the rest one by one. */
    void halfKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt,
                  const std::vector<Vec3>& forces) const {
        const int n = settings.numSpheres;
        const double half = 0.5 * dt;
        {
            double* v = reinterpret_cast<double*>(vel.data());
            const double* f = reinterpret_cast<const double*>(forces.data());
            const double* k = reinterpret_cast<const double*>(kickOverMass.data());
            for (int c = 0; c < 3 * n; c++)
                v[c] += half * f[c] * k[c];
        }
        int i = n;
        for (; i + 4 <= 2 * n; i += 4) {
            const Vec3x4 m = gather4(&pos[i]), f = gather4(&forces[i]);
            const Vec3x4& k = orientationKick[(i - n) / 4];
            Vec3x4 w = gather4(&vel[i]);
            w.x += half * (m.y * f.z - m.z * f.y) * k.x;        // the torque m x f as Vec3::cross
            w.y += half * (m.z * f.x - m.x * f.z) * k.y;
            w.z += half * (m.x * f.y - m.y * f.x) * k.z;
            scatter4(&vel[i], w);
        }
        for (; i < 2 * n; i++) {
            const Vec3& k = kickOverMass[i];
            const Vec3 torque = pos[i].cross(forces[i]);
            for (int d = 0; d < 3; d++)
                vel[i][d] += half * torque[d] * k[d];
        }
    }

    void drift(std::vector<Vec3>& pos, const std::vector<Vec3>& vel, double h) const {
        const int n = settings.numSpheres;
        {
            double* x = reinterpret_cast<double*>(pos.data());
            const double* v = reinterpret_cast<const double*>(vel.data());
            for (int c = 0; c < 3 * n; c++)
                x[c] = x[c] + v[c] * h;
        }
        int i = n;
        for (; i + 4 <= 2 * n; i += 4)
            if (!rotate4(&pos[i], &vel[i], h))
                for (int l = 0; l < 4; l++)
                    pos[i + l] = rotate(pos[i + l], vel[i + l], h);
        for (; i < 2 * n; i++)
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

    /** The dissipative kick: every term's forces from the same state, summed, applied as one kick; each
     *  mechanism credited with its share of the kick's kinetic energy change (DissipativeTerm). */
    void dissipativeKick(const std::vector<Vec3>& pos, std::vector<Vec3>& vel, double dt) {
        const int n = settings.numSpheres;
        sumTermForces(KickInput{pos, vel, dt, n, isClamped, true}, false, dissipation);
        for (int i = 0; i < 2 * n; i++)
            before[i] = vel[i];
        for (int i = 0; i < 2 * n; i++) {
            const Vec3& k = kick[i];
            for (int d = 0; d < 3; d++)
                if (k[d] != 0.0)
                    vel[i][d] = vel[i][d] + dt * dissipation[i][d] / mass[i];
        }
        credit(dt, false);
    }

    /** Adds to each mechanism's work its share h sum K F_k . (v_before + v_after)/2 of the last kick of size h
     *  (`before` holds the velocities before it), for the terms of one kind (verlet or mid-step). */
    void credit(double h, bool verletTerms) {
        const int n = settings.numSpheres;
        const std::vector<Vec3>& vel = *velocities;
        for (auto& term : terms) {
            if (term->verlet() != verletTerms)
                continue;
            for (int m = 0; m < term->numMechanisms(); m++) {
                const std::vector<Vec3>& f = term->forces[m];
                double w = 0.0;
                for (int i = 0; i < 2 * n; i++)
                    for (int d = 0; d < 3; d++)
                        if (kick[i][d] != 0.0)
                            w += f[i][d] * (before[i][d] + vel[i][d]);
                term->work[m] += 0.5 * h * w;
            }
        }
    }

    /** The contact forces (verlet terms) at the current positions and velocities, summed into contactForces
     *  (forces on the centres, torques on the orientation particles). `update`: advance the histories (a step's
     *  end, velocities at the half step); false at a (re)start, as LAMMPS's setup. */
    void computeContactForces(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel, double dt, bool update) {
        sumTermForces(KickInput{pos, vel, dt, settings.numSpheres, isClamped, update}, true, contactForces);
        contactValid = true;
    }

    /** The forces of the terms of one kind (`verletTerms`: the contact terms of the Verlet step, else the
     *  mid-step dissipative ones) from `input`, each term's cleared first, summed per particle into `total` in
     *  term order (the one order, so the sums are the same to the bit wherever they are taken). */
    void sumTermForces(const KickInput& input, bool verletTerms, std::vector<Vec3>& total) {
        for (auto& term : terms) {
            if (term->verlet() != verletTerms)
                continue;
            for (auto& f : term->forces)
                std::fill(f.begin(), f.end(), Vec3());
            term->kick(input);
        }
        for (int i = 0; i < 2 * input.n; i++) {
            Vec3 sum;
            for (const auto& term : terms)
                if (term->verlet() == verletTerms)
                    for (const auto& f : term->forces)
                        sum += f[i];
            total[i] = sum;
        }
    }

public:
    /** Dissipated and stored energy of every mechanism of every term, in order: for each term, its mechanisms'
     *  dissipated energies, then their stored energies (internal units). */
    void ledger(std::vector<double>& out) const override {
        out.clear();
        for (const auto& term : terms) {
            for (int m = 0; m < term->numMechanisms(); m++)
                out.push_back(term->dissipated(m));
            for (int m = 0; m < term->numMechanisms(); m++)
                out.push_back(term->stored(m));
        }
    }

    /** The terms' state (work done, per-contact history) for Context::createCheckpoint. */
    void createCheckpoint(std::ostream& stream) const override {
        const bool valid = contactValid && positions != nullptr && velocities != nullptr;
        writeInt(stream, valid ? 1 : 0);
        auto writeVectors = [&](const std::vector<Vec3>& vectors) {
            for (size_t i = 0; i < contactForces.size(); i++) {
                const double values[3] = {vectors[i][0], vectors[i][1], vectors[i][2]};
                writeDoubles(stream, values, 3);
            }
        };
        writeVectors(contactForces);
        // the state the contact forces belong to, so that a resume reuses them only on exactly that state
        writeVectors(valid ? *positions : contactForces);
        writeVectors(valid ? *velocities : contactForces);
        writeInt(stream, (long long) terms.size());
        for (const auto& term : terms) {
            writeInt(stream, term->numMechanisms());
            writeDoubles(stream, term->work.data(), term->work.size());
            term->writeState(stream);
            // each mechanism's forces of the last evaluation: the first half kick after a resume credits them
            for (const auto& f : term->forces)
                for (const Vec3& v : f) {
                    const double values[3] = {v[0], v[1], v[2]};
                    writeDoubles(stream, values, 3);
                }
        }
    }

    void loadCheckpoint(std::istream& stream) override {
        const bool valid = readInt(stream) != 0;
        auto readVectors = [&](std::vector<Vec3>& vectors) {
            vectors.resize(contactForces.size());
            for (Vec3& f : vectors) {
                double values[3];
                readDoubles(stream, values, 3);
                f = Vec3(values[0], values[1], values[2]);
            }
        };
        readVectors(restoredForces);
        readVectors(restoredPositions);
        readVectors(restoredVelocities);
        if (readInt(stream) != (long long) terms.size())
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the checkpoint has other dissipative terms");
        for (auto& term : terms) {
            if (readInt(stream) != term->numMechanisms())
                throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: the checkpoint has other dissipative "
                                              "terms");
            readDoubles(stream, term->work.data(), term->work.size());
            term->readState(stream);
            for (auto& f : term->forces)
                for (Vec3& v : f) {
                    double values[3];
                    readDoubles(stream, values, 3);
                    v = Vec3(values[0], values[1], values[2]);
                }
        }
        if (!stream)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: truncated checkpoint");
        forcesValid = false;
        contactValid = false;
        restoredValid = valid;      // the saved contact forces, not a restart's (a resumed run is bit-identical)
    }

private:
    /** Whether the centres and orientation particles are exactly (bit for bit) at the checkpointed state. */
    bool sameState(const std::vector<Vec3>& pos, const std::vector<Vec3>& vel) const {
        for (size_t i = 0; i < restoredPositions.size(); i++)
            for (int d = 0; d < 3; d++)
                if (pos[i][d] != restoredPositions[i][d] || vel[i][d] != restoredVelocities[i][d])
                    return false;
        return true;
    }
public:

private:
    RigidDipoleSettings settings;
    std::vector<std::unique_ptr<DissipativeTerm>> terms;
    int numParticles = 0;
    std::vector<double> mass;
    std::vector<Vec3> kick, kickOverMass, dissipation, before, savedForces, reference;
    std::vector<Vec3x4> orientationKick;   // kickOverMass of orientation particles n + 4 g .. n + 4 g + 3
    std::vector<Vec3> contactForces;     // the verlet terms' forces and torques of the last evaluation
    // A loaded checkpoint's contact forces and the state they belong to (used once, on that exact state).
    std::vector<Vec3> restoredForces, restoredPositions, restoredVelocities;
    bool restoredValid = false;
    const std::vector<Vec3>* positions = nullptr;
    bool contactValid = false, hasContactTerms = false, hasMidstepTerms = false;
    const std::vector<Vec3>* velocities = nullptr;
    std::vector<double> inverseMass;     // 1/m of the centres, 0 for clamped spheres (constraints)
    bool chain = false, closed = false;  // constraints form a chain (ring when closed) of links in order
    std::vector<double> sub, diag, sup, rhs, work, z, modified;
    std::vector<Vec3> axes, olds;
    std::vector<char> isClamped;
    bool forcesValid = false;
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
        node.setIntProperty("version", 2);
        node.setDoubleProperty("stepSize", integrator.getStepSize());
        node.setDoubleProperty("constraintTolerance", integrator.getConstraintTolerance());
        node.setIntProperty("integrationForceGroups", integrator.getIntegrationForceGroups());
        node.setIntProperty("numSpheres", s.numSpheres);
        node.setBoolProperty("planar", s.planar);
        node.setDoubleProperty("dragRate", s.dragRate);
        node.setIntProperty("slowGroups", s.slowGroups);
        node.setIntProperty("slowInterval", s.slowInterval);
        OpenMM::SerializationNode& clamped = node.createChildNode("Clamped");
        for (int i : s.clamped)
            clamped.createChildNode("Sphere").setIntProperty("index", i);
        OpenMM::SerializationNode& constraints = node.createChildNode("Constraints");
        for (size_t c = 0; c < s.constraintFirst.size(); c++)
            constraints.createChildNode("Pair").setIntProperty("i", s.constraintFirst[c])
                .setIntProperty("j", s.constraintSecond[c]).setDoubleProperty("distance", s.constraintDistance[c]);
        OpenMM::SerializationNode& dissipation = node.createChildNode("Dissipation");
        for (const DissipationSpec& spec : s.dissipation) {
            OpenMM::SerializationNode& term = dissipation.createChildNode(spec.type);
            for (const auto& property : spec.properties)
                term.setStringProperty(property.first, property.second);
        }
    }
    void* deserialize(const OpenMM::SerializationNode& node) const override {
        if (node.getIntProperty("version") != 2)
            throw OpenMM::OpenMMException("MagnetRigidDipoleIntegrator: unsupported serialization version");
        RigidDipoleSettings s;
        s.numSpheres = node.getIntProperty("numSpheres");
        s.planar = node.getBoolProperty("planar", false);
        s.dragRate = node.getDoubleProperty("dragRate", 0.0);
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
                } else if (child.getName() == "Dissipation") {
                    for (const auto& term : child.getChildren()) {
                        DissipationSpec spec;
                        spec.type = term.getName();
                        spec.properties = term.getProperties();
                        makeTerm(spec, 0);               // an unknown term or a missing property fails here
                        s.dissipation.push_back(spec);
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
    registerForceProxy<MagnetRigidDipoleIntegrator, MagnetRigidDipoleIntegratorProxy>();
}

}  // namespace MagnetPlugin

/** The ledger of a MagnetRigidDipoleIntegrator for Python (ctypes; the plugin has no SWIG wrapper): `integrator` is
 *  the address of the OpenMM::Integrator (int(swig_object.this)); writes up to `capacity` values (the kernel's
 *  ledger: per term, the dissipated then the stored energy of each mechanism, internal units) and returns their
 *  number, or -1 when the object is not this integrator or is not bound to a Context. */
extern "C" __attribute__((visibility("default"))) int ommMagnetsIntegratorLedger(void* integrator, double* values,
                                                                                 int capacity) {
    auto* mine = dynamic_cast<MagnetPlugin::MagnetRigidDipoleIntegrator*>(static_cast<OpenMM::Integrator*>(integrator));
    std::vector<double> ledger;
    if (mine == nullptr || !mine->ledger(ledger))
        return -1;
    for (int k = 0; k < (int) ledger.size() && k < capacity; k++)
        values[k] = ledger[k];
    return (int) ledger.size();
}
