/* The registration functions of the plugin's two Forces and its Integrator, one pair each: its kernel factory on
 * a platform and its serialization proxy. Defined in magnet_dipole_force.cpp, magnet_contact_force.cpp and
 * magnet_integrator.cpp; called only by magnet_plugin.cpp, the library's hooks. So the units form no circle:
 * magnet_plugin.cpp depends on the forces, the forces on plugin_support.h and the kernels' arithmetic
 * (dipole_pairs, contact_pairs, neighbour_list.h, simd.h), none of those on anything above them.
 */
#ifndef MAGNET_FORCES_H_
#define MAGNET_FORCES_H_

namespace OpenMM {
class Platform;
}

namespace MagnetPlugin {
void registerDipoleKernelFactory(OpenMM::Platform& platform);
void registerDipoleSerializationProxy();
void registerContactKernelFactory(OpenMM::Platform& platform);
void registerContactSerializationProxy();
void registerIntegratorKernelFactory(OpenMM::Platform& platform);
void registerIntegratorSerializationProxy();
}  // namespace MagnetPlugin

#endif  // MAGNET_FORCES_H_
