#ifndef RTAS_VULKAN_HOLE_BLAS_HPP
#define RTAS_VULKAN_HOLE_BLAS_HPP

// Internal: the retained TLAS's hole BLAS (rtas/vulkan/retained_tlas.hpp), one empty bottom-level structure whose
// address every hole record carries. It is one opaque triangle geometry with primitiveCount 0: a BLAS with no active
// primitive, so an instance of it is degenerate, not inactive, and may turn into a live instance (and back) within
// a TLAS update (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03663, -03664). Named "rtas retained tlas hole
// blas" when debug names are on.
//
// create() sizes and creates it; record_build() records its build (after an AS build -> AS build barrier against
// earlier builds' use of the shared scratch); release() destroys it (the GPU no longer uses it). Plain data, freed
// only by release(). Not thread-safe.

#include <algorithm>
#include <cstdint>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk::detail {

struct hole_blas {
    created_structure blas{};
    VkDeviceSize scratch_size = 0; // its build's scratch bytes

    // `what` prefixes an error ("retained_tlas hole BLAS"); `debug_name` names the structure (debug utils).
    template <allocator Allocator>
    static result<hole_blas> create(const dispatch& d, Allocator& alloc, const char* what, const char* debug_name) {
        auto geom = geometry(0);
        auto bi = build_info(&geom);
        auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        const std::uint32_t zero = 0;
        d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi, &zero,
                                                &sizes);
        auto c = create_structure(d, alloc, std::max<VkDeviceSize>(sizes.accelerationStructureSize, 256),
                                  VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR, what, debug_name);
        if (!c) return std::move(c).error();
        return hole_blas{*c, sizes.buildScratchSize};
    }

    // `vertices`: a valid device address of a build-input buffer (nothing is read with no primitive); `scratch`:
    // at least scratch_size bytes.
    void record_build(const dispatch& d, VkCommandBuffer cmd, VkDeviceAddress vertices, VkDeviceAddress scratch) const {
        auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
        mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
        d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                             VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &mb, 0, nullptr, 0, nullptr);
        auto geom = geometry(vertices);
        auto bi = build_info(&geom);
        bi.dstAccelerationStructure = blas.handle;
        bi.scratchData.deviceAddress = scratch;
        VkAccelerationStructureBuildRangeInfoKHR range{};
        const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
        d.CmdBuildAccelerationStructuresKHR(cmd, 1, &bi, &ranges);
    }

    template <allocator Allocator>
    void release(const dispatch& d, Allocator& alloc) {
        if (blas.handle != VK_NULL_HANDLE) d.DestroyAccelerationStructureKHR(d.device, blas.handle, d.allocation_callbacks);
        if (blas.storage) alloc.free(blas.storage);
        *this = hole_blas{};
    }

private:
    static VkAccelerationStructureGeometryKHR geometry(VkDeviceAddress vertices) noexcept {
        auto g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
        g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
        g.flags = VK_GEOMETRY_OPAQUE_BIT_KHR;
        g.geometry.triangles = make_info<VkAccelerationStructureGeometryTrianglesDataKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR);
        g.geometry.triangles.vertexFormat = VK_FORMAT_R32G32B32_SFLOAT;
        g.geometry.triangles.vertexData.deviceAddress = vertices;
        g.geometry.triangles.vertexStride = 12;
        g.geometry.triangles.indexType = VK_INDEX_TYPE_NONE_KHR;
        return g;
    }
    // One geometry, MODE_BUILD, the fast-trace preference (nothing to trace: the cheapest valid choice).
    static VkAccelerationStructureBuildGeometryInfoKHR build_info(const VkAccelerationStructureGeometryKHR* g) noexcept {
        VkAccelerationStructureBuildGeometryInfoKHR bi{};
        bi.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR;
        bi.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
        bi.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
        bi.geometryCount = 1;
        bi.pGeometries = g;
        return bi;
    }
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_HOLE_BLAS_HPP
