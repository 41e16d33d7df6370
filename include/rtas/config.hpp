#ifndef RTAS_CONFIG_HPP
#define RTAS_CONFIG_HPP

// Compile-time knobs. The engine sets them in a config header that every rtas header reads first, wherever the
// engine includes rtas from, so no include order matters:
//   - RTAS_USER_CONFIG, if defined (e.g. -DRTAS_USER_CONFIG='"engine/rtas_config.hpp"'), names that header;
//   - otherwise a header named <rtas_config.hpp> on the include path is used when there is one.
// A knob may also be defined on the command line or before the first rtas include.

#if defined(RTAS_USER_CONFIG)
#  include RTAS_USER_CONFIG
#elif defined(__has_include)
#  if __has_include(<rtas_config.hpp>)
#    include <rtas_config.hpp>
#  endif
#endif

#include <cstdint>

// RTAS_ASSERT(cond, msg): checks programmer errors (misuse of the API), never bad runtime input, which gets an
// error code instead. Defaults to assert(); define it to route into the engine's own assert.
// Under NDEBUG the condition is still named (unevaluated), so variables used only in asserts raise no warnings.
#ifndef RTAS_ASSERT
#  ifdef NDEBUG
#    define RTAS_ASSERT(cond, msg) ((void)sizeof((cond) ? 1 : 0))
#  else
#    include <cassert>
#    define RTAS_ASSERT(cond, msg) assert((cond) && (msg))
#  endif
#endif

namespace rtas {

// Frames the engine may have in flight at once. A default for create-infos; every component takes its own value.
inline constexpr std::uint32_t default_frames_in_flight = 2;

// Acceleration structures must start at a 256-byte offset of their buffer (Vulkan spec,
// VUID-VkAccelerationStructureCreateInfoKHR-offset-03734).
inline constexpr std::uint64_t acceleration_structure_alignment = 256;

// One instance record of a TLAS (VkAccelerationStructureInstanceKHR, D3D12_RAYTRACING_INSTANCE_DESC).
inline constexpr std::uint64_t instance_record_size = 64;

// The instance buffer's device address must be 16-byte aligned (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715).
inline constexpr std::uint64_t instance_buffer_alignment = 16;

} // namespace rtas

#endif // RTAS_CONFIG_HPP
