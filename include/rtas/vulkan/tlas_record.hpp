#ifndef RTAS_VULKAN_TLAS_RECORD_HPP
#define RTAS_VULKAN_TLAS_RECORD_HPP

// Internal: what both TLAS paths (the draw-list tlas_builder and the retained retained_tlas) own and record,
// written once:
//   tlas_resources     the dispatch table and allocator in use, the device limits, the instance ring, one TLAS per
//                      frame in flight (tlas_slots), the scratch and the size cache: created and released together
//   tlas_scratch       a path's one scratch buffer: the allocation, the size asked for, the alignment
//   tlas_growth        allocate first (a larger TLAS for the slot the build writes, a larger scratch), then commit()
//                      once everything else of the frame succeeded, or drop(): an error leaves the path as it was
//   record_tlas_build  pre-build barrier, one vkCmdBuildAccelerationStructuresKHR, post-build barrier:
//     pre-build:  src = AS build | wait_stages, access AS write | wait_access
//                 dst = AS build, access AS read | AS write | shader read
//                 (BLAS built earlier, the update source and the shared scratch, the instance copy if any)
//     post-build: src = AS build, access AS write; dst = reader_stages, access AS read | shader read
// The paths' header comments say which stages each one waits for and why.

#include <algorithm>
#include <cstdint>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/instance_ring.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_build_info.hpp"
#include "rtas/vulkan/tlas_slots.hpp"
#include "rtas/vulkan/tlas_types.hpp"

namespace rtas::vk::detail {

// One scratch buffer, shared by every build of a path (the pre-build barrier orders its reuse).
struct tlas_scratch {
    allocation buffer{};
    VkDeviceSize size = 0;      // bytes asked for (what the growth test compares against; buffer.size is rounded)
    VkDeviceSize alignment = 1; // tlas_device_limits::scratch_alignment

    // A scratch of `bytes` (at least 1) at `alignment`. Errors: the allocator's.
    template <allocator Allocator>
    static result<tlas_scratch> allocate(Allocator& alloc, VkDeviceSize bytes, VkDeviceSize alignment) {
        auto sc = alloc.allocate({std::max<VkDeviceSize>(bytes, 1), alignment, memory_kind::scratch});
        if (!sc) return std::move(sc).error();
        return tlas_scratch{*sc, bytes, alignment};
    }
};

// The parts every TLAS path owns. Plain data (the owner moves it whole), freed only by release().
template <allocator Allocator>
struct tlas_resources {
    const dispatch* d = nullptr;
    Allocator* alloc = nullptr;
    tlas_device_limits limits{};
    basic_instance_ring<Allocator> ring;
    basic_tlas_slots<Allocator> slots;
    tlas_scratch scratch{};
    tlas_size_cache sizes{};

    // For o.initial_instance_capacity instances: a ring of `frames` segments in `mode`, a scratch for a build in
    // either mode (and at least `extra_scratch` bytes), `frames` TLAS named "<slot_name> <i>". `limits` from
    // query_tlas_device_limits. Errors: the allocator's or driver's; nothing is left allocated.
    static result<tlas_resources> create(const dispatch& d, Allocator& alloc, const tlas_device_limits& limits,
                                         std::uint32_t frames, const tlas_options& o, instance_memory_mode mode,
                                         VkDeviceSize extra_scratch, const char* slot_name) {
        tlas_resources r;
        r.d = &d;
        r.alloc = &alloc;
        r.limits = limits;
        auto ring = basic_instance_ring<Allocator>::create(d, alloc, frames, o.initial_instance_capacity, mode);
        if (!ring) return std::move(ring).error();
        r.ring = std::move(*ring);
        const auto sizes = r.sizes.get(d, o, o.initial_instance_capacity);
        auto sc = tlas_scratch::allocate(alloc, std::max({sizes.buildScratchSize, sizes.updateScratchSize, extra_scratch}),
                                         limits.scratch_alignment);
        if (!sc) {
            r.release();
            return std::move(sc).error();
        }
        r.scratch = *sc;
        auto slots = basic_tlas_slots<Allocator>::create(d, alloc, frames, sizes.accelerationStructureSize, slot_name);
        if (!slots) {
            r.release();
            return std::move(slots).error();
        }
        r.slots = std::move(*slots);
        return r;
    }

    // Destroys everything at once (the GPU no longer uses any of it). Idempotent.
    void release() {
        if (d == nullptr) return;
        slots.release();
        ring.release();
        if (scratch.buffer) alloc->free(scratch.buffer);
        scratch.buffer = {};
    }
};

// What one frame's build needs beyond what its path has, allocated before anything is committed.
template <allocator Allocator>
struct tlas_growth {
    created_structure storage{}; // the slot's new TLAS, when grow_storage
    bool grow_storage = false;
    allocation scratch{};        // the new scratch, when non-null
    VkDeviceSize scratch_size = 0;

    // A TLAS for slot `dst` when `structure_size` exceeds the size its TLAS was created with, and a scratch of at
    // least `scratch_target` bytes when `scratch_needed` exceeds the current one's; each grown x `factor` from the
    // current size (rtas::vk::detail::grown). Errors: the allocator's or driver's, nothing left allocated.
    static result<tlas_growth> allocate(tlas_resources<Allocator>& r, std::uint32_t dst, VkDeviceSize structure_size,
                                        VkDeviceSize scratch_needed, VkDeviceSize scratch_target,
                                        std::uint32_t factor) {
        tlas_growth g;
        if (structure_size > r.slots[dst].tlas.size) {
            auto t = r.slots.allocate_grown(dst, structure_size, factor);
            if (!t) return std::move(t).error();
            g.storage = *t;
            g.grow_storage = true;
        }
        if (scratch_needed > r.scratch.size) {
            g.scratch_size = grown(r.scratch.size, std::max(scratch_needed, scratch_target), factor);
            auto sc = r.alloc->allocate({g.scratch_size, r.scratch.alignment, memory_kind::scratch});
            if (!sc) {
                g.drop(r);
                return std::move(sc).error();
            }
            g.scratch = *sc;
        }
        return g;
    }

    // Gives back what allocate() took (a later step of the frame failed).
    void drop(tlas_resources<Allocator>& r) {
        if (grow_storage) r.slots.drop(storage);
        if (scratch) r.alloc->free(scratch);
        *this = tlas_growth{};
    }

    // Installs what allocate() took into slot `dst` and the scratch; what they replace goes to `sink` with `frame`
    // (the last frame whose commands may use it). Counts the growths into `stats`.
    template <garbage_ring Sink, class Stats>
    void commit(tlas_resources<Allocator>& r, std::uint32_t dst, Sink& sink, std::uint64_t frame, Stats& stats) {
        if (grow_storage) {
            r.slots.install(dst, storage, sink, frame);
            ++stats.storage_reallocations;
        }
        if (scratch) {
            retire_to(sink, garbage{VK_NULL_HANDLE, r.scratch.buffer, VK_NULL_HANDLE}, frame);
            r.scratch.buffer = scratch;
            r.scratch.size = scratch_size;
            ++stats.scratch_reallocations;
        }
        *this = tlas_growth{};
    }
};

// One TLAS build as record_tlas_build records it.
struct tlas_build_call {
    VkDeviceAddress instances = 0;                        // the packed VkAccelerationStructureInstanceKHR array
    VkAccelerationStructureKHR source = VK_NULL_HANDLE;   // the update's source; ignored unless update
    VkAccelerationStructureKHR destination = VK_NULL_HANDLE;
    VkDeviceAddress scratch = 0;
    std::uint32_t count = 0;                              // primitiveCount: instances
    bool update = false;                                  // MODE_UPDATE from source, else MODE_BUILD
    VkPipelineStageFlags wait_stages = 0;                 // joins the pre-build barrier's first scope
    VkAccessFlags wait_access = 0;                        // joins its source access
};

inline void record_tlas_build(const dispatch& d, VkCommandBuffer cmd, const tlas_options& o, const tlas_build_call& c) {
    auto pre = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
    pre.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | c.wait_access;
    pre.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR |
                        VK_ACCESS_SHADER_READ_BIT;
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR | c.wait_stages,
                         VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &pre, 0, nullptr, 0, nullptr);

    auto geom = tlas_instance_geometry(c.instances);
    auto bi = tlas_build_info(o, &geom);
    bi.mode = c.update ? VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR : VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
    bi.srcAccelerationStructure = c.update ? c.source : VK_NULL_HANDLE;
    bi.dstAccelerationStructure = c.destination;
    bi.scratchData.deviceAddress = c.scratch;
    VkAccelerationStructureBuildRangeInfoKHR range{};
    range.primitiveCount = c.count;
    const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
    d.CmdBuildAccelerationStructuresKHR(cmd, 1, &bi, &ranges);

    auto post = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
    post.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    post.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, o.reader_stages, 0, 1, &post, 0,
                         nullptr, 0, nullptr);
}

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_TLAS_RECORD_HPP
