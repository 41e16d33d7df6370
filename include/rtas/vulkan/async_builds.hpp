#ifndef RTAS_VULKAN_ASYNC_BUILDS_HPP
#define RTAS_VULKAN_ASYNC_BUILDS_HPP

// BLAS builds on a second queue (async compute): the options, and the queue-family ownership transfer of the BLAS
// a frame built there.
//
// With async_build_options::enabled, manager::pump(build_cmd, graphics_cmd) records the frame's new BLAS builds
// (and their compacted-size queries) into build_cmd, which the engine submits to its build queue, and the rest
// (compaction copies, refits, the acquire barriers) into graphics_cmd, submitted to the queue that builds the TLAS
// and traces. Refits keep a scratch buffer of their own, so the two queues never share scratch memory. The engine
// adds one semaphore (binary, or a timeline value per frame):
//
//   vkQueueSubmit(build_queue,    {build_cmd},    signal: S)
//   vkQueueSubmit(graphics_queue, {graphics_cmd}, wait: S at VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR)
//
// The wait orders the frame's TLAS build (and the acquire barriers) after the builds and makes their writes
// visible (a semaphore signal's first access scope is all device memory access before it). `completed` passed to
// begin_frame must then mean both submissions finished (fences on both, or one timeline both signal). The build
// queue's family must support compute (VUID-vkCmdBuildAccelerationStructuresKHR-commandBuffer-cmdpool) and the
// pipeline stages of the builder's barriers (transfer, compute, AS build: VUID-vkCmdPipelineBarrier-
// srcStageMask-06461). The engine makes the meshes' vertex and index data readable by that family (CONCURRENT
// buffers, or its own transfers).
//
// Ownership of BLAS storage, by async_build_options::ownership, when the two families differ:
//   exclusive_transfer  (default; rtas's block_allocator makes EXCLUSIVE buffers) each BLAS built on the build
//                       queue is released there and acquired on the graphics queue: one VkBufferMemoryBarrier pair
//                       per BLAS storage range with srcQueueFamilyIndex = build family, dstQueueFamilyIndex =
//                       graphics family and the same buffer, offset and size in both (the release and the acquire
//                       must match: Vulkan spec, "Queue Family Ownership Transfer"). The release's dstAccessMask
//                       and the acquire's srcAccessMask are ignored (0). From then on the graphics family owns it:
//                       compaction copies, refits and TLAS builds read it there. Scratch and new storage are never
//                       transferred: their contents are not needed (a first use on another family is allowed, the
//                       contents being undefined, which a build's destination and scratch may be).
//   concurrent          the AS storage buffers are VK_SHARING_MODE_CONCURRENT over both families (the allocator's
//                       choice: block_allocator_create_info::concurrent_queue_families): no barrier is recorded,
//                       the semaphore alone orders the queues.
// Both families must be valid ones (VUID-VkBufferMemoryBarrier-buffer-09095, -09096), each range inside its
// buffer (-offset-01187, -size-01189), and the stages and accesses supported by the queue each side runs on
// (VUID-vkCmdPipelineBarrier-srcStageMask-06461, -dstStageMask-06462, -dstAccessMask-02816: AS read / write at the
// AS-build stage, which both a compute and a graphics family support). The validation layer checks the pairing
// itself at submit time (an acquire without its release, or a release never acquired).
// With one family (two queues of it, or one queue and both command buffers submitted to it in order) no ownership
// transfer exists (equal indices transfer nothing) and nothing is recorded beyond what pump(cmd) records; on one queue the semaphore is not needed either (submission order and the
// builder's AS write -> AS read barrier order the TLAS build after the builds).

#include <cstdint>
#include <span>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

enum class queue_ownership : std::uint8_t {
    exclusive_transfer, // release on the build queue, acquire on the graphics queue, per BLAS built there
    concurrent,         // the storage is CONCURRENT over both families: no transfer
};

struct async_build_options {
    // pump(build_cmd, graphics_cmd) puts new builds into build_cmd (see the header comment). false: pump(cmd) only.
    bool enabled = false;
    // The families of the build queue and of the graphics queue (which builds the TLAS and traces). Equal: no
    // ownership transfer.
    std::uint32_t build_queue_family = 0;
    std::uint32_t graphics_queue_family = 0;
    queue_ownership ownership = queue_ownership::exclusive_transfer;

    // Whether a frame's builds need release/acquire barriers.
    constexpr bool transfers() const noexcept {
        return enabled && ownership == queue_ownership::exclusive_transfer && build_queue_family != graphics_queue_family;
    }
};

namespace detail {

// The release (into the build queue's command buffer) or the acquire (into the graphics queue's) of each range:
// one vkCmdPipelineBarrier with one VkBufferMemoryBarrier per range, both sides built by this one function so
// that their buffer, offset, size and family indices match. Release: AS-build writes made available, second
// scope BOTTOM_OF_PIPE (ignored by the transfer). Acquire: first scope the AS-build stage (where the engine's
// semaphore wait is), writes made visible to AS-build reads (TLAS builds, copies) and ray-tracing / compute
// shader reads go through the TLAS build's own barrier.
inline void record_ownership_transfer(const dispatch& d, VkCommandBuffer cmd, std::span<const allocation> ranges,
                                      const async_build_options& o, bool release,
                                      std::vector<VkBufferMemoryBarrier>& barriers) {
    if (ranges.empty()) return;
    barriers.clear();
    for (const allocation& a : ranges) {
        auto b = make_info<VkBufferMemoryBarrier>(VK_STRUCTURE_TYPE_BUFFER_MEMORY_BARRIER);
        b.srcAccessMask = release ? VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR : 0;
        b.dstAccessMask = release ? 0 : VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
        b.srcQueueFamilyIndex = o.build_queue_family;
        b.dstQueueFamilyIndex = o.graphics_queue_family;
        b.buffer = a.buffer;
        b.offset = a.offset;
        b.size = a.size;
        barriers.push_back(b);
    }
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         release ? VK_PIPELINE_STAGE_BOTTOM_OF_PIPE_BIT : VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         0, 0, nullptr, static_cast<std::uint32_t>(barriers.size()), barriers.data(), 0, nullptr);
}

} // namespace detail
} // namespace rtas::vk

#endif // RTAS_VULKAN_ASYNC_BUILDS_HPP
