#ifndef RTAS_VULKAN_MEMORY_BLOCK_HPP
#define RTAS_VULKAN_MEMORY_BLOCK_HPP

// Internal: one block of rtas::vk::block_allocator (rtas/vulkan/block_allocator.hpp says what each kind's blocks
// are): a VkBuffer bound at offset 0 of one VkDeviceMemory allocated with DEVICE_ADDRESS, its device address, its
// mapping (upload blocks, mapped once), and the free list its ranges are carved from.
//   block_usage()          the buffer usage flags of a kind
//   memory_block::create() the buffer, the memory type (the first type in memoryTypeBits with the required and
//                          preferred properties, else with the required ones; on VK_ERROR_OUT_OF_DEVICE_MEMORY the
//                          next suitable type), allocation, bind, map, address, debug name "rtas block <kind> <i>"
//   take() / give_back()   first fit over the free list (sorted by offset, coalesced with both neighbours); a
//                          request larger than the block's largest free range is refused without a search
//   destroy()              frees it (the GPU no longer uses any of its ranges)
// Plain data. Not thread-safe.

#include <algorithm>
#include <charconv>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <string>
#include <string_view>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/align.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk::detail {

constexpr VkBufferUsageFlags block_usage(memory_kind k) noexcept {
    switch (k) {
    case memory_kind::acceleration_structure:
        return VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
    case memory_kind::scratch: return VK_BUFFER_USAGE_STORAGE_BUFFER_BIT | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
    case memory_kind::upload:
        return VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
               VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT | VK_BUFFER_USAGE_TRANSFER_SRC_BIT |
               VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    case memory_kind::device_instances:
        return VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_TRANSFER_DST_BIT |
               VK_BUFFER_USAGE_TRANSFER_SRC_BIT | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT |
               VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    case memory_kind::readback: return VK_BUFFER_USAGE_TRANSFER_DST_BIT | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
    }
    return 0;
}

// vkAllocateMemory calls, for the allocator's stats.
struct allocate_memory_counts {
    std::uint64_t succeeded = 0;
    std::uint64_t failed = 0;
};

struct memory_block {
    struct free_range {
        VkDeviceSize offset;
        VkDeviceSize size;
    };

    VkBuffer buffer = VK_NULL_HANDLE; // VK_NULL_HANDLE: a free slot of the allocator
    VkDeviceMemory memory = VK_NULL_HANDLE;
    VkDeviceSize size = 0;
    VkDeviceAddress address = 0;
    void* mapped = nullptr;
    VkDeviceSize memory_size = 0; // allocationSize of memory
    memory_kind kind = memory_kind::acceleration_structure;
    bool dedicated = false;
    bool coherent = false;        // memory type has HOST_COHERENT
    std::uint32_t live = 0;       // ranges handed out
    std::vector<free_range> free_ranges; // sorted by offset, never adjacent (coalesced)
    // At least the largest free range's size (exact after a take() that searched the whole list and failed): a full
    // block refuses larger requests at once, so first fit over many blocks does not walk the full ones' lists.
    VkDeviceSize largest_free = 0;

    // A block of `size` bytes of `kind`, all of it free, named for slot `index`. Errors: vkCreateBuffer's,
    // vkAllocateMemory's (the last type tried), vkBindBufferMemory's, vkMapMemory's, errc::unsupported when no memory
    // type suits; nothing is left created. `concurrent_families` (two entries, or nullptr): two different queue
    // families make the buffer VK_SHARING_MODE_CONCURRENT over both (block_allocator_create_info), else EXCLUSIVE.
    static result<memory_block> create(const dispatch& d, const VkPhysicalDeviceMemoryProperties& props,
                                       memory_kind kind, VkDeviceSize size, bool dedicated, std::uint32_t index,
                                       allocate_memory_counts& counts, const std::uint32_t* concurrent_families = nullptr) {
        auto bci = make_info<VkBufferCreateInfo>(VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO);
        bci.size = size;
        bci.usage = block_usage(kind);
        bci.sharingMode = VK_SHARING_MODE_EXCLUSIVE;
        const std::uint32_t* shared = concurrent_families;
        if (shared != nullptr && shared[0] != VK_QUEUE_FAMILY_IGNORED && shared[1] != VK_QUEUE_FAMILY_IGNORED &&
            shared[0] != shared[1]) {
            bci.sharingMode = VK_SHARING_MODE_CONCURRENT; // two distinct families (VUID-VkBufferCreateInfo-sharingMode-00914)
            bci.queueFamilyIndexCount = 2;
            bci.pQueueFamilyIndices = shared;
        }
        VkBuffer buffer = VK_NULL_HANDLE;
        if (VkResult r = d.CreateBuffer(d.device, &bci, d.allocation_callbacks, &buffer); r != VK_SUCCESS)
            return make_vk_error(r, "block_allocator: vkCreateBuffer of " + std::to_string(size) + " bytes failed");
        VkMemoryRequirements req{};
        d.GetBufferMemoryRequirements(d.device, buffer, &req);

        const bool readback = kind == memory_kind::readback;
        const bool host = kind == memory_kind::upload || readback;
        // Readback memory is read without an invalidate: coherent is required, cached preferred.
        const VkMemoryPropertyFlags required =
            readback ? VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT)
            : host   ? VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT)
                     : 0u;
        const VkMemoryPropertyFlags preferred =
            readback ? VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_CACHED_BIT)
            : host   ? VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_COHERENT_BIT)
                     : VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT);
        std::uint32_t candidates[VK_MAX_MEMORY_TYPES];
        std::uint32_t count = 0;
        for (int pass = 0; pass < 2; ++pass)
            for (std::uint32_t t = 0; t < props.memoryTypeCount; ++t) {
                if ((req.memoryTypeBits & (1u << t)) == 0) continue;
                const VkMemoryPropertyFlags f = props.memoryTypes[t].propertyFlags;
                if ((f & required) != required) continue;
                const bool pref = (f & preferred) == preferred;
                if ((pass == 0) == pref) candidates[count++] = t;
            }
        if (count == 0) {
            d.DestroyBuffer(d.device, buffer, d.allocation_callbacks);
            return make_error(errc::unsupported, "block_allocator: no memory type suits the buffer");
        }

        auto flags = make_info<VkMemoryAllocateFlagsInfo>(VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO);
        flags.flags = VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT;
        auto mai = make_info<VkMemoryAllocateInfo>(VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO);
        mai.pNext = &flags;
        mai.allocationSize = req.size;
        VkDeviceMemory memory = VK_NULL_HANDLE;
        VkResult r = VK_ERROR_OUT_OF_DEVICE_MEMORY;
        bool coherent = false;
        for (std::uint32_t c = 0; c < count; ++c) {
            mai.memoryTypeIndex = candidates[c];
            r = d.AllocateMemory(d.device, &mai, d.allocation_callbacks, &memory);
            coherent = (props.memoryTypes[candidates[c]].propertyFlags & VK_MEMORY_PROPERTY_HOST_COHERENT_BIT) != 0;
            if (r == VK_SUCCESS) break;
            ++counts.failed;
            memory = VK_NULL_HANDLE;
            if (r != VK_ERROR_OUT_OF_DEVICE_MEMORY) break;
        }
        if (r != VK_SUCCESS) {
            d.DestroyBuffer(d.device, buffer, d.allocation_callbacks);
            return make_vk_error(r, "block_allocator: vkAllocateMemory of " + std::to_string(req.size) + " bytes failed");
        }
        ++counts.succeeded;
        auto fail = [&](VkResult e, const char* what) -> rtas::error {
            d.DestroyBuffer(d.device, buffer, d.allocation_callbacks);
            d.FreeMemory(d.device, memory, d.allocation_callbacks);
            return make_vk_error(e, std::string("block_allocator: ") + what + " failed");
        };
        if (VkResult rb = d.BindBufferMemory(d.device, buffer, memory, 0); rb != VK_SUCCESS)
            return fail(rb, "vkBindBufferMemory");
        void* mapped = nullptr;
        if (host)
            if (VkResult rm = d.MapMemory(d.device, memory, 0, VK_WHOLE_SIZE, 0, &mapped); rm != VK_SUCCESS)
                return fail(rm, "vkMapMemory");
        auto ai = make_info<VkBufferDeviceAddressInfo>(VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO);
        ai.buffer = buffer;

        memory_block blk;
        blk.buffer = buffer;
        blk.memory = memory;
        blk.size = size;
        blk.address = d.GetBufferDeviceAddress(d.device, &ai);
        blk.mapped = mapped;
        blk.memory_size = req.size;
        blk.coherent = coherent;
        blk.kind = kind;
        blk.dedicated = dedicated;
        blk.free_ranges.push_back({0, size});
        blk.largest_free = size;
        blk.name(d, index);
        return blk;
    }

    // First fit: a range of `size` bytes whose offset (align_offset: acceleration structures) or device address
    // (other kinds) is a multiple of `alignment`, written to `out`. False when no free range holds it.
    bool take(VkDeviceSize bytes, VkDeviceSize alignment, bool align_offset, VkDeviceSize& out) {
        if (bytes > largest_free) return false;
        VkDeviceSize largest = 0;
        for (std::size_t i = 0; i < free_ranges.size(); ++i) {
            free_range& f = free_ranges[i];
            const VkDeviceSize start = align_offset ? rtas::detail::align_up(f.offset, alignment)
                                                    : rtas::detail::align_up(address + f.offset, alignment) - address;
            if (start < f.offset || start - f.offset > f.size || f.size - (start - f.offset) < bytes) {
                largest = std::max(largest, f.size);
                continue;
            }
            const VkDeviceSize head = start - f.offset;
            const VkDeviceSize tail = f.size - head - bytes;
            const VkDeviceSize tail_offset = start + bytes;
            if (head == 0 && tail == 0) {
                free_ranges.erase(free_ranges.begin() + static_cast<std::ptrdiff_t>(i));
            } else if (head == 0) {
                f = {tail_offset, tail};
            } else {
                f.size = head;
                if (tail != 0)
                    free_ranges.insert(free_ranges.begin() + static_cast<std::ptrdiff_t>(i + 1),
                                       free_range{tail_offset, tail});
            }
            out = start;
            return true;
        }
        largest_free = largest; // every range was seen
        return false;
    }

    // Returns [offset, offset + bytes) to the free list, coalescing with both neighbours.
    void give_back(VkDeviceSize offset, VkDeviceSize bytes) {
        auto& fr = free_ranges;
        auto it = std::lower_bound(fr.begin(), fr.end(), offset,
                                   [](const free_range& f, VkDeviceSize o) { return f.offset < o; });
        RTAS_ASSERT(it == fr.end() || offset + bytes <= it->offset, "block_allocator::free: range overlaps a free range");
        RTAS_ASSERT(it == fr.begin() || std::prev(it)->offset + std::prev(it)->size <= offset,
                    "block_allocator::free: range overlaps a free range");
        const bool merge_prev = it != fr.begin() && std::prev(it)->offset + std::prev(it)->size == offset;
        const bool merge_next = it != fr.end() && offset + bytes == it->offset;
        VkDeviceSize merged = bytes;
        if (merge_prev && merge_next) {
            merged = std::prev(it)->size += bytes + it->size;
            fr.erase(it);
        } else if (merge_prev) {
            merged = std::prev(it)->size += bytes;
        } else if (merge_next) {
            it->offset = offset;
            merged = it->size += bytes;
        } else {
            fr.insert(it, free_range{offset, bytes});
        }
        largest_free = std::max(largest_free, merged);
    }

    // Frees the buffer and memory; the slot is free afterwards. Nothing for a free slot.
    void destroy(const dispatch& d) {
        if (buffer == VK_NULL_HANDLE) return;
        d.DestroyBuffer(d.device, buffer, d.allocation_callbacks);
        if (mapped != nullptr) d.UnmapMemory(d.device, memory);
        d.FreeMemory(d.device, memory, d.allocation_callbacks);
        *this = memory_block{};
    }

private:
    // "rtas block <kind> <index>" on the buffer and memory, when debug names are on. Allocates nothing.
    void name(const dispatch& d, std::uint32_t index) const noexcept {
        if (d.SetDebugUtilsObjectNameEXT == nullptr) return;
        char text[64] = "rtas block ";
        char* p = text + std::strlen(text);
        const char* k = to_string(kind);
        const std::size_t kn = std::strlen(k);
        std::memcpy(p, k, kn);
        p += kn;
        *p++ = ' ';
        p = std::to_chars(p, text + sizeof(text), index).ptr;
        const std::string_view n(text, static_cast<std::size_t>(p - text));
        set_object_name(d, VK_OBJECT_TYPE_BUFFER, object_handle(buffer), n);
        set_object_name(d, VK_OBJECT_TYPE_DEVICE_MEMORY, object_handle(memory), n);
    }
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_MEMORY_BLOCK_HPP
