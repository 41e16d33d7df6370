#ifndef RTAS_VULKAN_ALLOCATOR_HPP
#define RTAS_VULKAN_ALLOCATOR_HPP

// What rtas needs from device memory, and how it gives memory back.
//
//   memory_kind, allocation_request, allocation   the request and the range an allocator hands out
//   allocator                                     the concept: allocate / free / flush, and what each must guarantee
//   garbage, garbage_deleter                      a GPU object that may still be in use, and how it is destroyed
//   garbage_ring, detail::retire_to               where rtas components put what they drop
//
// rtas's default allocator is block_allocator (rtas/vulkan/block_allocator.hpp). An engine plugs in its own (a VMA
// wrapper, a frame arena) by satisfying `allocator`; the guarantees below are what rtas relies on, because it puts
// the ranges' addresses straight into Vulkan build commands and never re-aligns them.

#include <concepts>
#include <cstdint>
#include <utility>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// What a range is for. Each kind fixes the buffer usage flags the range's VkBuffer must have been created with
// (beyond these, an allocator may add more) and the memory it lives in:
//   acceleration_structure  ACCELERATION_STRUCTURE_STORAGE | SHADER_DEVICE_ADDRESS; device-local preferred
//   scratch                 STORAGE_BUFFER | SHADER_DEVICE_ADDRESS; device-local preferred
//   upload                  ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY | SHADER_DEVICE_ADDRESS | TRANSFER_SRC;
//                           HOST_VISIBLE, persistently mapped (coherent or not: rtas calls flush); TLAS instances
//   device_instances        ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY | SHADER_DEVICE_ADDRESS | TRANSFER_DST |
//                           TRANSFER_SRC | STORAGE_BUFFER; device-local preferred; instances staged from upload memory
//                           by vkCmdCopyBuffer, the device BLAS table, instances and feedback a compute pass writes
//   readback                TRANSFER_DST | SHADER_DEVICE_ADDRESS; HOST_VISIBLE and HOST_COHERENT, persistently
//                           mapped (HOST_CACHED preferred): what the device wrote, read by the host frames later
//                           (the device path's feedback) without an invalidate
// Memory of every kind is allocated with VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT.
enum class memory_kind : std::uint8_t {
    acceleration_structure,
    scratch,
    upload,
    device_instances,
    readback,
};

// "acceleration_structure", "scratch", "upload", "device_instances".
constexpr const char* to_string(memory_kind k) noexcept {
    switch (k) {
    case memory_kind::acceleration_structure: return "acceleration_structure";
    case memory_kind::scratch: return "scratch";
    case memory_kind::upload: return "upload";
    case memory_kind::device_instances: return "device_instances";
    case memory_kind::readback: return "readback";
    }
    return "unknown";
}

// One request. `alignment` is a power of two (see the allocator concept for what it applies to); the allocator
// may align more.
struct allocation_request {
    VkDeviceSize size = 0;
    VkDeviceSize alignment = 1;
    memory_kind kind = memory_kind::acceleration_structure;
};

// A range of a VkBuffer. `address` is the device address of `offset` (already added); `mapped` points at
// `offset` for upload memory, null otherwise. `size` is at least the size requested (it may be more). `id` and
// `block` belong to the allocator that made it. Plain value: copying it does not duplicate the memory; free it once.
struct allocation {
    VkBuffer buffer = VK_NULL_HANDLE;
    VkDeviceSize offset = 0;
    VkDeviceSize size = 0;
    VkDeviceAddress address = 0;
    void* mapped = nullptr;
    std::uint32_t block = UINT32_MAX;
    std::uint64_t id = 0;

    explicit operator bool() const noexcept { return buffer != VK_NULL_HANDLE; }
};

// The allocator concept: what an engine's allocator must guarantee for rtas to use it.
//
// allocate(request) -> result<allocation>: a range of at least request.size bytes of a buffer with the usage flags
// of request.kind (see memory_kind), such that
//   - acceleration_structure: `offset` is a multiple of request.alignment. rtas asks for
//     acceleration_structure_alignment (256) and passes the offset to vkCreateAccelerationStructureKHR
//     (VUID-VkAccelerationStructureCreateInfoKHR-offset-03734: offset a multiple of 256).
//   - scratch: `address` is a multiple of request.alignment. rtas asks for
//     minAccelerationStructureScratchOffsetAlignment and uses the address, plus offsets that are multiples of it,
//     as scratchData.deviceAddress (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03710).
//   - upload, device_instances: `address` is a multiple of request.alignment. rtas asks for
//     instance_buffer_alignment (16) and uses the address as instances.data.deviceAddress
//     (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715).
//   - upload: `mapped` is the host pointer of `offset`, valid until the range is freed (rtas writes instance
//     records through it every frame and never maps or unmaps anything itself).
//   - readback: `mapped` likewise, in HOST_COHERENT memory (rtas reads it after the frame that wrote it has
//     completed and calls no invalidate).
// With VMA: create each buffer with the kind's usage flags and pass the alignment to vmaCreateBufferWithAlignment
// (or sub-allocate with a VmaVirtualBlock at that alignment); for upload, VMA_ALLOCATION_CREATE_MAPPED_BIT with
// HOST_ACCESS_SEQUENTIAL_WRITE. Errors: errc::out_of_device_memory (or out_of_host_memory) with the VkResult, which
// rtas treats as transient and retries later; errc::invalid_argument for a zero size or a non-power-of-two
// alignment. A failed call must leave the allocator as it was.
//
// free(a): gives a range back. rtas frees only through its deferred-delete ring, so the GPU no longer uses the range;
// a null allocation must be ignored.
//
// flush(a, offset, size) -> result<void>: makes host writes to bytes [offset, offset + size) of the mapped range `a`
// visible to the device. rtas calls it after writing instance records and before recording the commands that read
// them, every time it writes. For memory without HOST_COHERENT it must call vkFlushMappedMemoryRanges over that
// range rounded out to nonCoherentAtomSize (VUID-VkMappedMemoryRange-offset-00687, -size-01390; VMA:
// vmaFlushAllocation does it); for coherent memory it does nothing and returns success. It is required, not
// optional, so that an allocator handing out non-coherent upload memory cannot silently give the GPU stale instances.
//
// Not required to be thread-safe: rtas calls it from the one thread that records.
template <class A>
concept allocator = requires(A& a, const allocation_request& r, const allocation& al, VkDeviceSize v) {
    { a.allocate(r) } -> std::same_as<result<allocation>>;
    { a.free(al) } -> std::same_as<void>;
    { a.flush(al, v, v) } -> std::same_as<result<void>>;
};

// Something the GPU may still be using: an acceleration structure, a memory range, a query pool. Goes into the
// deferred-delete ring (rtas::basic_deferred_delete<garbage, garbage_deleter<A>>) with the frame after which nothing
// uses it, and is destroyed by garbage_deleter once that frame completed. Any member may be null.
struct garbage {
    VkAccelerationStructureKHR acceleration_structure = VK_NULL_HANDLE;
    allocation memory{};
    VkQueryPool query_pool = VK_NULL_HANDLE;
};

// Destroys garbage through the dispatch table and gives its memory back to the allocator. Both pointers must
// outlive the ring that holds the deleter.
template <allocator A>
struct garbage_deleter {
    const dispatch* d = nullptr;
    A* alloc = nullptr;

    void operator()(garbage&& g) const {
        if (g.acceleration_structure != VK_NULL_HANDLE)
            d->DestroyAccelerationStructureKHR(d->device, g.acceleration_structure, d->allocation_callbacks);
        if (g.query_pool != VK_NULL_HANDLE) d->DestroyQueryPool(d->device, g.query_pool, d->allocation_callbacks);
        if (g.memory) alloc->free(g.memory);
    }
};

// Something garbage can be retired into: the engine's deferred-delete ring (rtas::basic_deferred_delete<garbage,
// garbage_deleter<A>> satisfies it), any type with retire(garbage&&, uint64 value), or a callable
// (garbage&&, uint64 value). `value` is the frame (or timeline value) whose completion ends every GPU use of the
// garbage. rtas components that drop GPU objects take a Ring& and the current frame value; they never destroy
// anything themselves while it may be in use.
template <class R>
concept garbage_ring = requires(R& r, garbage&& g, std::uint64_t value) { r.retire(std::move(g), value); } ||
                       std::invocable<R&, garbage&&, std::uint64_t>;

namespace detail {
// Hands g to a garbage_ring, whichever of its two shapes it has.
template <garbage_ring R>
void retire_to(R& ring, garbage&& g, std::uint64_t value) {
    if constexpr (requires { ring.retire(std::move(g), value); }) ring.retire(std::move(g), value);
    else ring(std::move(g), value);
}
} // namespace detail

} // namespace rtas::vk

#endif // RTAS_VULKAN_ALLOCATOR_HPP
