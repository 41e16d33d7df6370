#ifndef RTAS_VULKAN_MEMORY_HPP
#define RTAS_VULKAN_MEMORY_HPP

// Memory for acceleration structures, scratch and instance data. The engine may plug in its own allocator (VMA or
// other) through the rtas::vk::allocator concept; the default, block_allocator, sub-allocates ranges of a few large
// VkBuffers so that 1,000 BLAS need a few dozen device allocations, not 1,000 (drivers often allow only 4,096).

#include <concepts>
#include <cstdint>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// What a range is for. Decides buffer usage flags and memory properties.
enum class memory_kind : std::uint8_t {
    acceleration_structure, // device-local, ACCELERATION_STRUCTURE_STORAGE | SHADER_DEVICE_ADDRESS
    scratch,                // device-local, STORAGE_BUFFER | SHADER_DEVICE_ADDRESS
    upload,                 // host-visible + coherent, persistently mapped; AS build input (instances), transfer src
    device_instances,       // device-local AS build input, transfer dst (staged instance data)
};

// One request. alignment is a power of two; the allocator may align more.
struct allocation_request {
    VkDeviceSize size = 0;
    VkDeviceSize alignment = 1;
    memory_kind kind = memory_kind::acceleration_structure;
};

// A range of a VkBuffer. `address` is the device address of `offset` (already added); `mapped` points at
// `offset` for upload memory, null otherwise. `id` and `block` belong to the allocator that made it. Plain value:
// copying it does not duplicate the memory; free it once.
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

// The allocator concept. allocate() returns a range at least request.size bytes long whose offset (and address)
// honour request.alignment; free() gives it back (the caller guarantees the GPU no longer uses it: rtas frees only
// through its deferred-delete ring). Errors: errc::out_of_device_memory with the VkResult, errc::invalid_argument
// for a zero size or a non-power-of-two alignment. Not required to be thread-safe.
template <class A>
concept allocator = requires(A& a, const allocation_request& r, const allocation& al) {
    { a.allocate(r) } -> std::same_as<result<allocation>>;
    { a.free(al) } -> std::same_as<void>;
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

} // namespace rtas::vk

#endif // RTAS_VULKAN_MEMORY_HPP
