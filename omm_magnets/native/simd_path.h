/* The path a run's kernels take. The kernels are written once, as templates over a "lanes" type (simd.h: 8 or 4
 * doubles, SIMDe's types, native or emulated); only the arithmetic units (dipole_pairs.cpp, contact_pairs.cpp)
 * include simd.h and SIMDe, which is heavy to compile, and nothing here is x86-only.
 *
 * The path, from $OMM_MAGNETS_SIMD (read once, when a kernel first asks; the Python side refuses unknown values):
 *   unset     the fastest for this build: Lanes8 where AVX-512 is native, Lanes4 otherwise (measured on an
 *             AVX2-only CPU: the 4-lane tiles 3x the emulated 8-lane ones; docs/native_integrator.md)
 *   avx512    Lanes8 (native AVX-512, or SIMDe's emulation of it: so an AVX2-only CPU runs and tests this path)
 *   avx2      Lanes4
 *   portable  plain C++, one pair at a time (the reference the vector paths are tested against)
 * OMM_MAGNETS_NO_AVX512 set (any value) is the older spelling of portable.
 */
#ifndef MAGNET_SIMD_PATH_H_
#define MAGNET_SIMD_PATH_H_

#include <cstdlib>
#include <cstring>

namespace MagnetPlugin {

enum class SimdPath { Portable = 0, Lanes4 = 1, Lanes8 = 2 };

/** Whether the 8-lane and the 4-lane tiles run as native instructions in this build (AVX-512; AVX2 + FMA), else
 *  SIMDe emulates them; and a sentence saying so (defined in dipole_pairs.cpp, which sees SIMDe's macros). */
bool lanes8Native();
bool lanes4Native();
const char* simdBuildDescription();

inline SimdPath defaultSimdPath() { return lanes8Native() ? SimdPath::Lanes8 : SimdPath::Lanes4; }

/** The path of $OMM_MAGNETS_SIMD (see the top of this file); `level` null or empty: the default. */
inline SimdPath parseSimdPath(const char* level) {
    if (level == nullptr || level[0] == '\0')
        return defaultSimdPath();
    if (std::strcmp(level, "avx512") == 0)
        return SimdPath::Lanes8;
    if (std::strcmp(level, "avx2") == 0)
        return SimdPath::Lanes4;
    return SimdPath::Portable;
}

inline SimdPath simdPath() {
    static const SimdPath value = std::getenv("OMM_MAGNETS_NO_AVX512") != nullptr
                                      ? SimdPath::Portable : parseSimdPath(std::getenv("OMM_MAGNETS_SIMD"));
    return value;
}

}  // namespace MagnetPlugin

#endif  // MAGNET_SIMD_PATH_H_
