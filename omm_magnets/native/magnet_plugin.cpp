/* The library's hooks, the top of the plugin's units: OpenMM's Platform::loadPluginLibrary calls
 * registerPlatforms() and then registerKernelFactories() of a plugin; the serialization proxies are registered when
 * the library is loaded (the way OpenMM's own plugins do it). One library holds the dipole force, the Hertz contact
 * force and the rigid-dipole integrator, each registered through its functions in magnet_forces.h. Nothing else
 * calls into this unit (the Python side looks up its C functions by name).
 */
#include "magnet_forces.h"
#include "simd_path.h"

#include "openmm/Platform.h"

#include <exception>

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

/* What the loaded build runs on this machine, for `omm-magnets doctor`: the native or emulated instruction sets of
 * the two tile widths (simd.h, dipole_pairs.cpp), and the path $OMM_MAGNETS_SIMD selects. */
extern "C" __attribute__((visibility("default"))) const char* ommMagnetsSimdDescription() {
    return MagnetPlugin::simdBuildDescription();
}

extern "C" __attribute__((visibility("default"))) const char* ommMagnetsSimdPath() {
    switch (MagnetPlugin::simdPath()) {
    case MagnetPlugin::SimdPath::Lanes8: return "avx512";
    case MagnetPlugin::SimdPath::Lanes4: return "avx2";
    default: return "portable";
    }
}

/* Lets Python check that the loaded library is the one it built. */
extern "C" __attribute__((visibility("default"))) int magnetDipolePluginAbiVersion() { return 4; }
