/* The library's hooks: OpenMM's Platform::loadPluginLibrary calls registerPlatforms() and then
 * registerKernelFactories() of a plugin; the serialization proxies are registered when the library is loaded (the
 * way OpenMM's own plugins do it). One library holds the dipole force, the Hertz contact force and the rigid-dipole
 * integrator, each registering itself through the functions declared here.
 */
#include "openmm/Platform.h"

#include <exception>

namespace MagnetPlugin {
// magnet_dipole_force.cpp
void registerDipoleKernelFactory(OpenMM::Platform& platform);
void registerDipoleSerializationProxy();
// magnet_contact_force.cpp
void registerContactKernelFactory(OpenMM::Platform& platform);
void registerContactSerializationProxy();
// magnet_integrator.cpp
void registerIntegratorKernelFactory(OpenMM::Platform& platform);
void registerIntegratorSerializationProxy();
}  // namespace MagnetPlugin

extern "C" __attribute__((visibility("default"))) void registerPlatforms() {}

extern "C" __attribute__((visibility("default"))) void registerKernelFactories() {
    for (const char* name : {"CPU", "Reference"}) {
        try {
            OpenMM::Platform& platform = OpenMM::Platform::getPlatformByName(name);
            MagnetPlugin::registerDipoleKernelFactory(platform);
            MagnetPlugin::registerContactKernelFactory(platform);
            MagnetPlugin::registerIntegratorKernelFactory(platform);
        } catch (const std::exception&) {
            // This platform is not installed: nothing to register for it.
        }
    }
}

extern "C" __attribute__((visibility("default"), constructor)) void registerMagnetSerializationProxies() {
    MagnetPlugin::registerDipoleSerializationProxy();
    MagnetPlugin::registerContactSerializationProxy();
    MagnetPlugin::registerIntegratorSerializationProxy();
}

/* Lets Python check that the loaded library is the one it built. */
extern "C" __attribute__((visibility("default"))) int magnetDipolePluginAbiVersion() { return 4; }
