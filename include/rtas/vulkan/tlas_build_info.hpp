#ifndef RTAS_VULKAN_TLAS_BUILD_INFO_HPP
#define RTAS_VULKAN_TLAS_BUILD_INFO_HPP

// Internal: the TLAS build description both TLAS paths use (the draw-list tlas_builder and the retained
// retained_tlas), so that their flags, geometry, size queries and checks cannot drift apart. One instances geometry
// (arrayOfPointers false: a packed array of VkAccelerationStructureInstanceKHR), type TOP_LEVEL, MODE_BUILD (the
// caller switches to MODE_UPDATE and sets src/dst/scratch).

#include <algorithm>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <string_view>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/device_limits.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/tlas_types.hpp"

namespace rtas::vk::detail {

inline VkBuildAccelerationStructureFlagsKHR tlas_build_flags(const tlas_options& o) noexcept {
    VkBuildAccelerationStructureFlagsKHR f = o.preference == tlas_build_preference::fast_trace
                                                 ? VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR
                                                 : VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_BUILD_BIT_KHR;
    // VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03667: an update's source was built with ALLOW_UPDATE.
    if (o.allow_update) f |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR;
    return f;
}

inline VkAccelerationStructureGeometryKHR tlas_instance_geometry(VkDeviceAddress instances) noexcept {
    auto g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
    g.geometryType = VK_GEOMETRY_TYPE_INSTANCES_KHR;
    g.geometry.instances = make_info<VkAccelerationStructureGeometryInstancesDataKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_INSTANCES_DATA_KHR);
    g.geometry.instances.arrayOfPointers = VK_FALSE;
    g.geometry.instances.data.deviceAddress = instances;
    return g;
}

inline VkAccelerationStructureBuildGeometryInfoKHR tlas_build_info(const tlas_options& o,
                                                                   const VkAccelerationStructureGeometryKHR* g) noexcept {
    auto bi = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
    bi.type = VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR;
    bi.flags = tlas_build_flags(o);
    bi.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
    bi.geometryCount = 1;
    bi.pGeometries = g;
    return bi;
}

// Sizes of a TLAS of `count` instances with these options (they depend on nothing else).
inline VkAccelerationStructureBuildSizesInfoKHR tlas_build_sizes(const dispatch& d, const tlas_options& o,
                                                                 std::uint32_t count) {
    auto geom = tlas_instance_geometry(0);
    auto bi = tlas_build_info(o, &geom);
    auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
    d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi, &count,
                                            &sizes);
    return sizes;
}

// The last size query, by instance count: with the options fixed, the sizes depend on the count alone.
struct tlas_size_cache {
    std::uint32_t count = std::numeric_limits<std::uint32_t>::max();
    VkAccelerationStructureBuildSizesInfoKHR sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);

    const VkAccelerationStructureBuildSizesInfoKHR& get(const dispatch& d, const tlas_options& o, std::uint32_t n) {
        if (n != count) {
            sizes = tlas_build_sizes(d, o, n);
            count = n;
        }
        return sizes;
    }
};

// The per-frame checks both TLAS paths share; `who` prefixes the message ("tlas_builder::record").
// errc::invalid_argument when a frame was recorded and `frame` is not after it.
inline std::optional<error> check_frame_after(std::string_view who, bool has_recorded, std::uint64_t frame,
                                              std::uint64_t last) {
    if (!has_recorded || frame > last) return std::nullopt;
    return make_error(errc::invalid_argument, std::string(who) + ": frame " + std::to_string(frame) +
                                                  " is not after the last recorded frame " + std::to_string(last));
}
// errc::capacity_exceeded past the device's maxInstanceCount.
inline std::optional<error> check_instance_count(std::string_view who, std::uint64_t count, std::uint64_t max) {
    if (count <= max) return std::nullopt;
    return make_error(errc::capacity_exceeded, std::string(who) + ": " + std::to_string(count) +
                                                   " instances exceed maxInstanceCount " + std::to_string(max));
}

// The create-info rules both TLAS paths share; `who` prefixes the message ("tlas_builder", "retained_tlas").
// `copies`: the path records vkCmdCopyBuffer itself.
inline std::optional<error> check_tlas_create_info(std::string_view who, const dispatch& d, bool copies,
                                                   std::uint32_t frames_in_flight, const tlas_options& o) {
    auto fail = [&](const std::string& what) { return make_error(errc::invalid_argument, std::string(who) + ": " + what); };
    if (d.device == VK_NULL_HANDLE || d.CmdBuildAccelerationStructuresKHR == nullptr ||
        d.CmdPipelineBarrier == nullptr || (copies && d.CmdCopyBuffer == nullptr))
        return fail("the dispatch table is not loaded");
    if (frames_in_flight == 0) return fail("frames_in_flight must be >= 1");
    if (o.initial_instance_capacity == 0) return fail("initial_instance_capacity must be >= 1");
    if (o.growth_factor < 2) return fail("growth_factor must be >= 2, got " + std::to_string(o.growth_factor));
    if (o.reader_stages == 0) return fail("reader_stages must name at least one stage");
    if (o.scratch_alignment & (o.scratch_alignment - 1)) return fail("scratch_alignment must be a power of two");
    return std::nullopt;
}

// What a TLAS path reads from the device: maxInstanceCount (unbounded when unknown) and the scratch alignment, never
// below the device's minimum (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03710), whatever was asked.
struct tlas_device_limits {
    std::uint64_t max_instances = std::numeric_limits<std::uint64_t>::max();
    std::uint32_t scratch_alignment = 1;
};
inline tlas_device_limits query_tlas_device_limits(const dispatch& d, const tlas_options& o) {
    const auto props = query_acceleration_structure_properties(d);
    tlas_device_limits l;
    if (props.maxInstanceCount != 0) l.max_instances = props.maxInstanceCount;
    l.scratch_alignment = std::max<std::uint32_t>({o.scratch_alignment, props.minAccelerationStructureScratchOffsetAlignment, 1u});
    return l;
}

} // namespace rtas::vk::detail

#endif
