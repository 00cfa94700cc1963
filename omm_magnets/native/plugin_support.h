/* What the plugin's forces share (below them; magnet_plugin.cpp, which registers them, is above them): the
 * kernel/ForceImpl/factory plumbing of a Force with one CPU kernel, the serialization header of every plugin Force,
 * and the worker threads of a kernel. The SIMD path the kernels take is in simd.h, their arithmetic (no OpenMM) in
 * dipole_pairs.h and contact_pairs.h.
 *
 * A plugin Force `F` provides
 *     static std::string kernelName();                         the name its kernel is registered under
 *     std::map<std::string, double> defaultParameters() const;  its context global parameters
 *     int getThreads() const;                                   worker threads of its kernel (0 = every core)
 * and a kernel class `K : ForceKernel<F>` with initialize(system, force) and execute(context, forces, energy);
 * `PluginForceImpl<F>` and `SingleKernelFactory<K>` are then all it needs.
 */
#ifndef MAGNET_PLUGIN_SUPPORT_H_
#define MAGNET_PLUGIN_SUPPORT_H_

#include "openmm/Force.h"
#include "openmm/KernelFactory.h"
#include "openmm/KernelImpl.h"
#include "openmm/OpenMMException.h"
#include "openmm/Platform.h"
#include "openmm/System.h"
#include "openmm/internal/ContextImpl.h"
#include "openmm/internal/ForceImpl.h"
#include "openmm/serialization/SerializationNode.h"
#include "openmm/serialization/SerializationProxy.h"

#include <pthread.h>
#if defined(__linux__)
#include <sched.h>
#endif

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <typeinfo>
#include <vector>

namespace MagnetPlugin {

/** The platform-independent kernel interface of the plugin Force `F`. */
template <class F>
class ForceKernel : public OpenMM::KernelImpl {
public:
    static std::string Name() { return F::kernelName(); }
    ForceKernel(std::string name, const OpenMM::Platform& platform) : KernelImpl(name, platform) {}
    virtual void initialize(const OpenMM::System& system, const F& force) = 0;
    virtual double execute(OpenMM::ContextImpl& context, bool includeForces, bool includeEnergy) = 0;
};

/** The ForceImpl of a plugin Force: creates its kernel, evaluates it for the Force's group. */
template <class F>
class PluginForceImpl : public OpenMM::ForceImpl {
public:
    PluginForceImpl(const F& owner, int particlesNeeded, const char* layout)
        : owner(owner), particlesNeeded(particlesNeeded), layout(layout) {}
    void initialize(OpenMM::ContextImpl& context) override {
        const OpenMM::System& system = context.getSystem();
        if (system.getNumParticles() < particlesNeeded)
            throw OpenMM::OpenMMException(owner.getName() + ": the System needs at least " + layout);
        kernel = context.getPlatform().createKernel(F::kernelName(), context);
        impl = &kernel.getAs<ForceKernel<F>>();     // once: getAs's dynamic_cast was ~3 % of a 20-sphere step
        impl->initialize(system, owner);
    }
    const OpenMM::Force& getOwner() const override { return owner; }
    void updateContextState(OpenMM::ContextImpl& context, bool& forcesInvalid) override {}
    double calcForcesAndEnergy(OpenMM::ContextImpl& context, bool includeForces, bool includeEnergy,
                               int groups) override {
        if ((groups & (1 << owner.getForceGroup())) == 0)
            return 0.0;
        return impl->execute(context, includeForces, includeEnergy);
    }
    std::map<std::string, double> getDefaultParameters() override { return owner.defaultParameters(); }
    std::vector<std::string> getKernelNames() override { return {F::kernelName()}; }
private:
    const F& owner;
    int particlesNeeded;
    std::string layout;
    OpenMM::Kernel kernel;
    ForceKernel<F>* impl = nullptr;     // kernel's implementation, owned by `kernel`
};

/** A KernelFactory that makes the one kernel `K` (for the CPU and Reference platforms alike). */
template <class K>
class SingleKernelFactory : public OpenMM::KernelFactory {
public:
    OpenMM::KernelImpl* createKernelImpl(std::string name, const OpenMM::Platform& platform,
                                         OpenMM::ContextImpl& context) const override {
        if (name == K::Name())
            return new K(name, platform);
        throw OpenMM::OpenMMException("MagnetPlugin: no kernel " + name + " in this factory");
    }
};

/** What a plugin Force's registration functions (magnet_forces.h, called by magnet_plugin.cpp) do: register the one kernel `K` of Force `F` on a platform,
 *  and the serialization proxy `P` of `F` (a Force or the integrator). */
template <class F, class K>
void registerSingleKernel(OpenMM::Platform& platform) {
    platform.registerKernelFactory(F::kernelName(), new SingleKernelFactory<K>());
}

template <class F, class P>
void registerForceProxy() {
    OpenMM::SerializationProxy::registerProxy(typeid(F), new P());
}

/** Version, force group, name and thread count: the part every plugin Force's XML shares. */
template <class F>
void serializeForceHeader(const F& force, OpenMM::SerializationNode& node) {
    node.setIntProperty("version", 1);
    node.setIntProperty("forceGroup", force.getForceGroup());
    node.setStringProperty("name", force.getName());
    node.setIntProperty("numSpheres", force.getNumSpheres());
    node.setIntProperty("threads", force.getThreads());
}

inline void checkSerializationVersion(const OpenMM::SerializationNode& node, const std::string& type) {
    if (node.getIntProperty("version") != 1)
        throw OpenMM::OpenMMException(type + ": unsupported serialization version");
}

template <class F>
F* deserializedForce(F* force, const OpenMM::SerializationNode& node, const std::string& defaultName) {
    force->setForceGroup(node.getIntProperty("forceGroup", 0));
    force->setName(node.getStringProperty("name", defaultName));
    force->setThreads(node.getIntProperty("threads", 0));
    return force;
}

/** The "Clamped" child node: <Clamped><Sphere index="i"/>...</Clamped>. */
inline void serializeIndices(OpenMM::SerializationNode& node, const std::vector<int>& indices) {
    OpenMM::SerializationNode& clamped = node.createChildNode("Clamped");
    for (int i : indices)
        clamped.createChildNode("Sphere").setIntProperty("index", i);
}

inline std::vector<int> deserializeIndices(const OpenMM::SerializationNode& node) {
    std::vector<int> indices;
    for (const auto& child : node.getChildren())
        if (child.getName() == "Clamped")
            for (const auto& sphere : child.getChildren())
                indices.push_back(sphere.getIntProperty("index"));
    return indices;
}

/** A context global parameter, read through a pointer into the context's parameter map. ContextImpl::getParameter
 *  copies the name and searches the map at every call: with three parameters read per step that was 5 % of a step
 *  of a 20-sphere ring. The pointer stays valid: std::map nodes never move, a context never removes a parameter,
 *  and a kernel lives and dies with its one ContextImpl (the pointer is taken again should the context differ). */
class ParameterReader {
public:
    explicit ParameterReader(std::string name = "") : name(std::move(name)) {}
    double operator()(OpenMM::ContextImpl& context) {
        if (&context != owner) {
            const auto& parameters = context.getParameters();
            const auto found = parameters.find(name);
            if (found == parameters.end())
                throw OpenMM::OpenMMException("MagnetPlugin: the context has no global parameter " + name);
            value = &found->second;
            owner = &context;
        }
        return *value;
    }
private:
    std::string name;
    const OpenMM::ContextImpl* owner = nullptr;
    const double* value = nullptr;
};

/** Cores this process may run on (its CPU affinity; the machine's count if that cannot be read), or
 *  $OMM_MAGNETS_THREADS where it is set to an integer >= 1 (as platforms.available_cores on the Python side, which
 *  validates it: a sweep's local workers get their share of the cores that way). */
inline int availableCores() {
    if (const char* value = std::getenv("OMM_MAGNETS_THREADS")) {
        const int count = std::atoi(value);
        if (count >= 1)
            return count;
    }
#if defined(__linux__)     // the affinity mask: Linux only (macOS and Windows have no sched_getaffinity)
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0 && CPU_COUNT(&set) > 0)
        return CPU_COUNT(&set);
#endif
    const unsigned hardware = std::thread::hardware_concurrency();
    return hardware > 0 ? (int) hardware : 1;
}

/** Worker threads shared by every kernel of this process that asks for the same count: `workers` threads that
 *  take shares 1..workers of a job while the caller takes share 0.
 *
 *  Why not OpenMM's ThreadPool: its workers sleep on a condition variable between jobs, and waking a sleeping
 *  thread cost 60-80 us per job on this project's virtual machines (a ring of 100 spheres ran 3x slower on two
 *  threads than on one). Here a worker that has just finished spins (see relax()) for up to SPIN_US on the job
 *  counter before it sleeps: a run's kernels follow each other microseconds apart, so the next job finds it awake,
 *  and a process that stops stepping (reporting, Python) has its workers asleep within SPIN_US. One team per count
 *  (not one per kernel) keeps the spinning threads at count - 1 whatever the kernels. Jobs from two threads of the
 *  caller's process are run one after the other. */
class WorkerTeam {
public:
    static constexpr double SPIN_US = 200.0;
    explicit WorkerTeam(int workers) {
        for (int w = 0; w < workers; w++)
            threads.emplace_back([this, w] { work(w); });
    }
    ~WorkerTeam() {
        {
            std::lock_guard<std::mutex> lock(sleep);
            stopping.store(true);
            generation.fetch_add(1);
        }
        wake.notify_all();
        for (auto& t : threads)
            t.join();
    }
    int workers() const { return (int) threads.size(); }
    /** task(share) for share = 0 .. shares - 1 (shares <= workers() + 1), share 0 on the calling thread. */
    template <class Task>
    void run(int shares, Task& task) {
        std::lock_guard<std::mutex> one(caller);
        job = [](void* payload, int share) { (*static_cast<Task*>(payload))(share); };
        payload = &task;
        jobShares = shares;
        pending.store(workers());
        generation.fetch_add(1);              // seq_cst: pairs with the sleeper count (see work())
        if (sleepers.load() > 0) {
            std::lock_guard<std::mutex> lock(sleep);
            wake.notify_all();
        }
        task(0);
        while (pending.load(std::memory_order_acquire) > 0)
            relax();
    }
private:
    /** A short wait between two reads of a counter. Not the `pause` instruction: under KVM a run of pauses is taken
     *  for a spinning lock waiter and the virtual core is descheduled (pause-loop exiting), which made the spinning
     *  worker miss its next job by tens of microseconds. */
    static inline void relax() {
        for (int k = 0; k < 8; k++)
            asm volatile("" ::: "memory");
    }
    void work(int w) {
        unsigned long long seen = 0;
        for (;;) {
            unsigned long long now = generation.load(std::memory_order_acquire);
            const auto start = std::chrono::steady_clock::now();
            for (int spins = 0; now == seen; now = generation.load(std::memory_order_acquire)) {
                relax();
                if (++spins % 256 != 0)
                    continue;
                const double waited = std::chrono::duration<double, std::micro>(
                    std::chrono::steady_clock::now() - start).count();
                if (waited < SPIN_US)
                    continue;
                std::unique_lock<std::mutex> lock(sleep);
                sleepers.fetch_add(1);        // seq_cst: run() either sees this or we see its new generation
                wake.wait(lock, [&] { return generation.load() != seen; });
                sleepers.fetch_sub(1);
            }
            seen = now;
            if (stopping.load())
                return;
            if (w + 1 < jobShares)
                job(payload, w + 1);
            pending.fetch_sub(1, std::memory_order_release);
        }
    }
    std::vector<std::thread> threads;
    std::mutex caller, sleep;
    std::condition_variable wake;
    std::atomic<unsigned long long> generation{0};
    std::atomic<int> pending{0}, sleepers{0};
    std::atomic<bool> stopping{false};
    void (*job)(void*, int) = nullptr;
    void* payload = nullptr;
    int jobShares = 0;
};

/** Bumped in a child after fork(): the parent's worker threads do not exist there. */
inline std::atomic<int>& forkEpoch() {
    static std::atomic<int> epoch{0};
    static const bool registered = [] {
        pthread_atfork(nullptr, nullptr, [] { forkEpoch().fetch_add(1); });
        return true;
    }();
    (void) registered;
    return epoch;
}

/** The process's team of `workers` threads, made on first use and kept while a kernel holds it. */
inline std::shared_ptr<WorkerTeam> sharedWorkerTeam(int workers) {
    static std::mutex guard;
    static std::map<int, std::weak_ptr<WorkerTeam>> teams;
    static int epoch = forkEpoch().load();
    std::lock_guard<std::mutex> lock(guard);
    if (epoch != forkEpoch().load()) {        // a forked child: forget (never join) the parent's teams
        for (auto& entry : teams)
            if (auto team = entry.second.lock())
                new std::shared_ptr<WorkerTeam>(team);
        teams.clear();
        epoch = forkEpoch().load();
    }
    std::shared_ptr<WorkerTeam> team = teams[workers].lock();
    if (!team) {
        team = std::make_shared<WorkerTeam>(workers);
        teams[workers] = team;
    }
    return team;
}

/** The threads of one kernel: `size()` shares of work, share 0 on the calling thread, shares 1.. on the process's
 *  WorkerTeam of size() - 1 threads (taken on first use). Which share runs where never changes the result: each
 *  share writes only its own buffers, and the caller sums them in share order. */
class KernelThreads {
public:
    explicit KernelThreads(int requested = 0) { setRequested(requested); }
    ~KernelThreads() { release(); }
    void setRequested(int requested) {
        const int wanted = requested > 0 ? requested : availableCores();
        if (wanted != count) {
            count = wanted;
            release();
        }
    }
    int size() const { return count; }
    /** task(share) for share = 0 .. shares - 1 (shares <= size()), concurrently; returns when all are done. */
    template <class Task>
    void run(int shares, Task&& task) {
        if (shares <= 1) {
            task(0);
            return;
        }
        if (!team || epoch != forkEpoch().load()) {
            release();
            team = sharedWorkerTeam(count - 1);
            epoch = forkEpoch().load();
        }
        team->run(shares, task);
    }
private:
    void release() {
        if (team && epoch != forkEpoch().load())
            new std::shared_ptr<WorkerTeam>(std::move(team));   // a forked child: the threads are not ours to join
        team.reset();
    }
    int count = 0, epoch = 0;
    std::shared_ptr<WorkerTeam> team;
};

}  // namespace MagnetPlugin

#endif  // MAGNET_PLUGIN_SUPPORT_H_
