#ifndef RTAS_TLAS_UPDATE_HPP
#define RTAS_TLAS_UPDATE_HPP

// Whether this frame's TLAS may be an update (refit, VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR) of the
// previous build, or must be a full build. Pure and Vulkan-free: the same answer on the CPU as in the builder.
//
// An update is chosen only when it is legal and wise:
//   - a previous build exists and can be read as the update's source (not abandoned, not destroyed);
//   - no rebuild was requested;
//   - both builds carry the allow-update flag (VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR: the source
//     must have been built with it, VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03667) and the same flags;
//   - the same instance count (VUID-vkCmdBuildAccelerationStructuresKHR-primitiveCount-03769: updating with another
//     count is invalid and loses the device);
//   - the same order_key: the same BLAS in the same instance slots (the packer's pack_stats::order_key); moved
//     transforms alone keep the key;
//   - fewer than rebuild_every consecutive updates since the last full build (0: no limit), since refit quality
//     degrades with each update.

#include <cstdint>

namespace rtas {

// VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR, spelled here without Vulkan's header (checked against it
// in rtas/vulkan/tlas_builder.hpp).
inline constexpr std::uint32_t tlas_allow_update_flag = 0x00000001u;

// What a TLAS build was built from, as far as updating it goes.
struct tlas_build_state {
    std::uint32_t count = 0;        // instances
    std::uint64_t order_key = 0;    // the BLAS addresses in instance order (pack_stats::order_key)
    std::uint32_t flags = 0;        // VkBuildAccelerationStructureFlagsKHR
};

// The previous build: its state, whether it can serve as the source, and the updates chained on it so far.
struct tlas_previous_build {
    bool valid = false;             // a build exists that this frame's update may read
    tlas_build_state state{};
    std::uint32_t update_chain = 0; // consecutive updates since the last full build (0: it was a full build)
};

// This frame's build.
struct tlas_next_build {
    tlas_build_state state{};
    std::uint32_t rebuild_every = 0;  // a full build after this many consecutive updates; 0: no limit
    bool rebuild_requested = false;   // a full build whatever else holds
};

// Why can_update said no (or yes: update). First failing rule in the order of the header comment.
enum class tlas_update_verdict : std::uint8_t {
    update,            // refit the previous build
    no_previous,       // no build to refit (first frame, abandoned, destroyed)
    rebuild_requested,
    not_updatable,     // a build lacks the allow-update flag, or the flags differ
    count_changed,
    order_changed,
    chain_limit,       // rebuild_every consecutive updates reached
};

constexpr tlas_update_verdict update_verdict(const tlas_previous_build& previous, const tlas_next_build& now) noexcept {
    if (!previous.valid) return tlas_update_verdict::no_previous;
    if (now.rebuild_requested) return tlas_update_verdict::rebuild_requested;
    if ((now.state.flags & tlas_allow_update_flag) == 0 || previous.state.flags != now.state.flags)
        return tlas_update_verdict::not_updatable;
    if (previous.state.count != now.state.count) return tlas_update_verdict::count_changed;
    if (previous.state.order_key != now.state.order_key) return tlas_update_verdict::order_changed;
    if (now.rebuild_every != 0 && previous.update_chain >= now.rebuild_every) return tlas_update_verdict::chain_limit;
    return tlas_update_verdict::update;
}

constexpr bool can_update(const tlas_previous_build& previous, const tlas_next_build& now) noexcept {
    return update_verdict(previous, now) == tlas_update_verdict::update;
}

// The previous-build record after a build with `now`'s state: the chain grows by one on an update and restarts at
// 0 on a full build.
constexpr tlas_previous_build after_build(const tlas_previous_build& previous, const tlas_next_build& now,
                                          bool updated) noexcept {
    return {true, now.state, updated ? previous.update_chain + 1 : 0u};
}

} // namespace rtas

#endif // RTAS_TLAS_UPDATE_HPP
