#ifndef RTAS_VULKAN_BLOCK_ALLOCATOR_HPP
#define RTAS_VULKAN_BLOCK_ALLOCATOR_HPP

// block_allocator: rtas's default allocator (rtas::vk::allocator, rtas/vulkan/allocator.hpp). It sub-allocates
// ranges of a few large VkBuffers, so that a thousand BLAS need a few dozen device allocations, not a thousand
// (drivers may allow as few as 4,096: maxMemoryAllocationCount).
//
// Each memory_kind has its own list of blocks; a block is one VkBuffer bound at offset 0 of one VkDeviceMemory
// (allocated with VkMemoryAllocateFlagsInfo DEVICE_ADDRESS), with the usage flags of its kind:
//   acceleration_structure  ACCELERATION_STRUCTURE_STORAGE | SHADER_DEVICE_ADDRESS, device-local preferred
//   scratch                 STORAGE_BUFFER | SHADER_DEVICE_ADDRESS, device-local preferred
//   upload                  AS_BUILD_INPUT_READ_ONLY | SHADER_DEVICE_ADDRESS | TRANSFER_SRC | STORAGE_BUFFER,
//                           HOST_VISIBLE required, HOST_COHERENT preferred, mapped once for the block's lifetime;
//                           flush() calls vkFlushMappedMemoryRanges only for a block whose type is not coherent
//   device_instances        AS_BUILD_INPUT_READ_ONLY | TRANSFER_DST | TRANSFER_SRC | SHADER_DEVICE_ADDRESS |
//                           STORAGE_BUFFER (STORAGE so that a compute pass may write instances), device-local preferred
//   readback                TRANSFER_DST | SHADER_DEVICE_ADDRESS, HOST_VISIBLE and HOST_COHERENT required,
//                           HOST_CACHED preferred, mapped once for the block's lifetime
// Ranges are carved out of a block by first fit over its free list (sorted by offset; freeing coalesces with both
// neighbours). Offsets of acceleration_structure ranges are multiples of 256 (acceleration_structure_alignment);
// for the other kinds the device address honours the request's alignment. Range sizes are rounded up to a
// granule (256 bytes for acceleration structures, 16 otherwise) to limit fragmentation; allocation::size is the
// rounded size (>= the request; keep the size you asked for separately).
//
// Requests above block_allocator_create_info::dedicated_threshold (or larger than the kind's block size) get a
// block of their own, freed as soon as the range is freed. Block policy: a shared block that becomes empty is kept
// while its kind has no more than empty_blocks_kept empty blocks, otherwise it is freed at once; trim() frees every
// empty block. Memory type: the first type in memoryTypeBits with the required properties and the preferred ones,
// else the first with the required ones only; on VK_ERROR_OUT_OF_DEVICE_MEMORY the next suitable type is tried.
//
// With VK_EXT_debug_utils (the optional SetDebugUtilsObjectNameEXT), each block's VkBuffer and VkDeviceMemory are
// named "rtas block <kind> <i>" (to_string(memory_kind), i its index among the blocks).
//
// Move-only. The destructor frees every block, so every range it gave out must no longer be in use by the GPU
// (free ranges through the deferred-delete ring; destroy the allocator after the device-idle wait at shutdown).
// Not thread-safe. The dispatch table must outlive the allocator (a pointer is kept).

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/align.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/device_limits.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory_block.hpp"

namespace rtas::vk {

struct block_allocator_create_info {
    // Bytes of one shared block of each kind (one VkBuffer and one vkAllocateMemory each).
    VkDeviceSize acceleration_structure_block_size = VkDeviceSize{32} << 20; // 32 MiB
    VkDeviceSize scratch_block_size = VkDeviceSize{32} << 20;                // 32 MiB
    VkDeviceSize upload_block_size = VkDeviceSize{8} << 20;                  // 8 MiB
    VkDeviceSize device_instances_block_size = VkDeviceSize{8} << 20;        // 8 MiB
    VkDeviceSize readback_block_size = VkDeviceSize{1} << 20;                // 1 MiB
    // A request of more bytes than this gets a dedicated block (its own VkBuffer and VkDeviceMemory). Requests
    // larger than their kind's block size are always dedicated.
    VkDeviceSize dedicated_threshold = VkDeviceSize{16} << 20; // 16 MiB
    // Empty shared blocks kept per kind for reuse instead of being freed.
    std::uint32_t empty_blocks_kept = 1;
    // Two different queue families: every buffer is VK_SHARING_MODE_CONCURRENT over both (BLAS built on an async
    // compute queue, read on the graphics queue, without ownership transfers: rtas/vulkan/async_builds.hpp).
    // Otherwise (the default) EXCLUSIVE.
    std::uint32_t concurrent_queue_families[2] = {VK_QUEUE_FAMILY_IGNORED, VK_QUEUE_FAMILY_IGNORED};
};

// Counters of a block_allocator. Plain snapshot.
struct block_allocator_stats {
    std::uint32_t device_memory_allocations = 0;     // live VkDeviceMemory objects (= live blocks)
    std::uint32_t dedicated_allocations = 0;         // of which dedicated
    std::uint64_t allocate_memory_calls = 0;         // successful vkAllocateMemory calls over the lifetime
    std::uint64_t failed_allocate_memory_calls = 0;  // vkAllocateMemory calls that failed
    VkDeviceSize bytes_reserved = 0;                 // sum of live blocks' sizes
    VkDeviceSize bytes_in_use = 0;                   // sum of live ranges' (rounded) sizes
    std::uint64_t live_ranges = 0;                   // ranges handed out and not yet freed
};

class block_allocator {
public:
    static constexpr std::uint32_t kind_count = 5;

    // Checks the parameters (every block size and the threshold non-zero) and reads the memory properties and
    // nonCoherentAtomSize (256, the largest the spec allows, when the table has no GetPhysicalDeviceProperties2).
    // Makes no allocation: blocks are allocated on the first request of each kind.
    static result<block_allocator> create(const dispatch& d, const block_allocator_create_info& info = {}) {
        if (info.acceleration_structure_block_size == 0 || info.scratch_block_size == 0 ||
            info.upload_block_size == 0 || info.device_instances_block_size == 0 ||
            info.readback_block_size == 0)
            return make_error(errc::invalid_argument, "block_allocator::create: every block size must be non-zero");
        if (info.dedicated_threshold == 0)
            return make_error(errc::invalid_argument, "block_allocator::create: dedicated_threshold must be non-zero");
        if (d.device == VK_NULL_HANDLE || d.AllocateMemory == nullptr || d.GetPhysicalDeviceMemoryProperties == nullptr)
            return make_error(errc::invalid_argument, "block_allocator::create: the dispatch table is not loaded");
        block_allocator a;
        a.s_.d = &d;
        a.s_.info = info;
        d.GetPhysicalDeviceMemoryProperties(d.physical_device, &a.s_.memory_properties);
        const VkDeviceSize atom = query_device_limits(d).nonCoherentAtomSize; // 0 when unknown
        if (atom != 0 && (atom & (atom - 1)) == 0) a.s_.atom_size = atom;
        return a;
    }

    block_allocator() = default;
    block_allocator(const block_allocator&) = delete;
    block_allocator& operator=(const block_allocator&) = delete;
    block_allocator(block_allocator&& o) noexcept : s_(std::exchange(o.s_, state{})) {}
    block_allocator& operator=(block_allocator&& o) noexcept {
        if (this != &o) {
            release_all();
            s_ = std::exchange(o.s_, state{});
        }
        return *this;
    }
    ~block_allocator() { release_all(); }

    // A range of at least request.size bytes (see the class comment for alignment and rounding). Allocates a new
    // block only when no block of the kind has room. Errors: invalid_argument (zero size, alignment not a power of
    // two), out_of_device_memory / out_of_host_memory / vulkan_error from vkCreateBuffer or vkAllocateMemory; the
    // allocator is unchanged by a failed call.
    result<allocation> allocate(const allocation_request& request) {
        RTAS_ASSERT(s_.d != nullptr, "block_allocator used before create()");
        if (request.size == 0) return make_error(errc::invalid_argument, "block_allocator::allocate: size is 0");
        if (request.alignment == 0 || (request.alignment & (request.alignment - 1)) != 0)
            return make_error(errc::invalid_argument, "block_allocator::allocate: alignment " +
                                                          std::to_string(request.alignment) + " is not a power of two");
        const auto k = static_cast<std::uint32_t>(request.kind);
        if (k >= kind_count) return make_error(errc::invalid_argument, "block_allocator::allocate: unknown memory_kind");
        const bool as = request.kind == memory_kind::acceleration_structure;
        const VkDeviceSize granule = as ? acceleration_structure_alignment : small_granule;
        const VkDeviceSize alignment = std::max(request.alignment, granule);
        const VkDeviceSize size = rtas::detail::align_up(request.size, granule);
        if (size < request.size) return make_error(errc::invalid_argument, "block_allocator::allocate: size overflows");

        const VkDeviceSize block_size = block_size_of(request.kind);
        if (size > s_.info.dedicated_threshold || size > block_size) {
            // Room for aligning the address too, in case the buffer's base address is less aligned.
            const VkDeviceSize slack = alignment > granule ? alignment : 0;
            auto b = create_block_or_trim(request.kind, size + slack, true);
            if (!b) return std::move(b).error();
            return place_in_new(*b, size, alignment, as);
        }
        // First fit over the existing blocks of this kind.
        for (std::uint32_t i = 0; i < s_.blocks.size(); ++i) {
            block& blk = s_.blocks[i];
            if (blk.buffer == VK_NULL_HANDLE || blk.dedicated || blk.kind != request.kind) continue;
            VkDeviceSize offset = 0;
            if (blk.take(size, alignment, as, offset)) return finish(i, offset, size);
        }
        auto b = create_block_or_trim(request.kind, block_size, false);
        if (!b) return std::move(b).error();
        return place_in_new(*b, size, alignment, as);
    }

    // Gives a range back. A null allocation is ignored. Freeing a range twice, or one from another allocator, is a
    // programmer error (asserted where detectable).
    void free(const allocation& a) {
        if (!a) return;
        RTAS_ASSERT(a.block < s_.blocks.size() && s_.blocks[a.block].buffer == a.buffer,
                    "block_allocator::free: the allocation does not belong to this allocator");
        block& blk = s_.blocks[a.block];
        RTAS_ASSERT(blk.live > 0, "block_allocator::free: double free");
        --blk.live;
        --s_.live_ranges;
        s_.bytes_in_use -= a.size;
        if (blk.dedicated) {
            destroy_block(a.block);
            return;
        }
        blk.give_back(a.offset, a.size);
        if (blk.live == 0) {
            std::uint32_t empty = 0;
            for (const block& other : s_.blocks)
                if (other.buffer != VK_NULL_HANDLE && !other.dedicated && other.kind == blk.kind && other.live == 0) ++empty;
            if (empty > s_.info.empty_blocks_kept) destroy_block(a.block);
        }
    }

    // Makes host writes to [offset, offset + size) of the mapped range `a` visible to the device: nothing for a
    // block in HOST_COHERENT memory; otherwise one vkFlushMappedMemoryRanges over the range rounded out to
    // nonCoherentAtomSize (VUID-VkMappedMemoryRange-offset-00687, -size-01390; VK_WHOLE_SIZE when it reaches the
    // end of the memory object). Errors: invalid_argument (not a mapped range of this allocator, or past its end),
    // the VkResult of the flush.
    result<void> flush(const allocation& a, VkDeviceSize offset, VkDeviceSize size) {
        if (!a || a.block >= s_.blocks.size() || s_.blocks[a.block].buffer != a.buffer || s_.blocks[a.block].mapped == nullptr)
            return make_error(errc::invalid_argument, "block_allocator::flush: not a mapped range of this allocator");
        if (offset > a.size || size > a.size - offset)
            return make_error(errc::invalid_argument, "block_allocator::flush: range past the end of the allocation");
        const block& blk = s_.blocks[a.block];
        if (blk.coherent || size == 0) return {};
        const VkDeviceSize begin = (a.offset + offset) / s_.atom_size * s_.atom_size;
        const VkDeviceSize end = rtas::detail::align_up(a.offset + offset + size, s_.atom_size);
        auto range = make_info<VkMappedMemoryRange>(VK_STRUCTURE_TYPE_MAPPED_MEMORY_RANGE);
        range.memory = blk.memory;
        range.offset = begin;
        range.size = end >= blk.memory_size ? VK_WHOLE_SIZE : end - begin;
        if (VkResult r = s_.d->FlushMappedMemoryRanges(s_.d->device, 1, &range); r != VK_SUCCESS)
            return make_vk_error(r, "block_allocator::flush: vkFlushMappedMemoryRanges failed");
        ++s_.flush_calls;
        return {};
    }
    // vkFlushMappedMemoryRanges calls made by flush() (0 while every upload block is coherent).
    std::uint64_t flush_calls() const noexcept { return s_.flush_calls; }
    VkDeviceSize non_coherent_atom_size() const noexcept { return s_.atom_size; }

    // Frees every empty block (kept by the empty_blocks_kept policy). Returns how many were freed.
    std::uint32_t trim() {
        std::uint32_t n = 0;
        for (std::uint32_t i = 0; i < s_.blocks.size(); ++i)
            if (s_.blocks[i].buffer != VK_NULL_HANDLE && s_.blocks[i].live == 0) {
                destroy_block(i);
                ++n;
            }
        return n;
    }

    block_allocator_stats stats() const noexcept {
        block_allocator_stats s{};
        for (const block& b : s_.blocks) {
            if (b.buffer == VK_NULL_HANDLE) continue;
            ++s.device_memory_allocations;
            if (b.dedicated) ++s.dedicated_allocations;
            s.bytes_reserved += b.size;
        }
        s.allocate_memory_calls = s_.allocate_counts.succeeded;
        s.failed_allocate_memory_calls = s_.allocate_counts.failed;
        s.bytes_in_use = s_.bytes_in_use;
        s.live_ranges = s_.live_ranges;
        return s;
    }

    const block_allocator_create_info& create_info() const noexcept { return s_.info; }

    // Buffer usage flags of the blocks of kind k.
    static constexpr VkBufferUsageFlags usage_of(memory_kind k) noexcept { return detail::block_usage(k); }

private:
    static constexpr VkDeviceSize small_granule = 16;

    using block = detail::memory_block;


    VkDeviceSize block_size_of(memory_kind k) const noexcept {
        switch (k) {
        case memory_kind::acceleration_structure: return s_.info.acceleration_structure_block_size;
        case memory_kind::scratch: return s_.info.scratch_block_size;
        case memory_kind::upload: return s_.info.upload_block_size;
        case memory_kind::device_instances: return s_.info.device_instances_block_size;
        case memory_kind::readback: return s_.info.readback_block_size;
        }
        return s_.info.acceleration_structure_block_size;
    }

    // The range in block `index` just created for it (dedicated, or a fresh shared block): it always fits.
    result<allocation> place_in_new(std::uint32_t index, VkDeviceSize size, VkDeviceSize alignment, bool align_offset) {
        VkDeviceSize offset = 0;
        const bool ok = s_.blocks[index].take(size, alignment, align_offset, offset);
        RTAS_ASSERT(ok, "block_allocator: a new block must hold the request it was created for");
        (void)ok;
        return finish(index, offset, size);
    }

    result<allocation> finish(std::uint32_t index, VkDeviceSize offset, VkDeviceSize size) {
        block& blk = s_.blocks[index];
        ++blk.live;
        ++s_.live_ranges;
        s_.bytes_in_use += size;
        allocation a;
        a.buffer = blk.buffer;
        a.offset = offset;
        a.size = size;
        a.address = blk.address + offset;
        a.mapped = blk.mapped != nullptr ? static_cast<char*>(blk.mapped) + offset : nullptr;
        a.block = index;
        a.id = ++s_.next_id;
        return a;
    }

    // create_block; when that fails out of memory while empty blocks are kept (empty_blocks_kept, any kind), they
    // are freed (trim) and it is tried once more: memory the allocator holds idle must not fail an allocation, nor
    // the build queue's out-of-memory retries. An empty block holds no live range, so the GPU uses none of it.
    result<std::uint32_t> create_block_or_trim(memory_kind kind, VkDeviceSize size, bool dedicated) {
        auto b = create_block(kind, size, dedicated);
        if (b || failure_kind_of(b.code()) != failure_kind::transient || trim() == 0) return b;
        return create_block(kind, size, dedicated);
    }

    // Creates a block in a free slot (or a new one); returns its index. Errors: memory_block::create's, the
    // allocator unchanged.
    result<std::uint32_t> create_block(memory_kind kind, VkDeviceSize size, bool dedicated) {
        std::uint32_t index = 0;
        while (index < s_.blocks.size() && s_.blocks[index].buffer != VK_NULL_HANDLE) ++index;
        auto b = block::create(*s_.d, s_.memory_properties, kind, size, dedicated, index, s_.allocate_counts,
                               s_.info.concurrent_queue_families);
        if (!b) return std::move(b).error();
        if (index == s_.blocks.size()) s_.blocks.emplace_back();
        s_.blocks[index] = std::move(*b);
        return index;
    }

    void destroy_block(std::uint32_t index) { s_.blocks[index].destroy(*s_.d); }

    void release_all() {
        if (s_.d == nullptr) return;
        for (std::uint32_t i = 0; i < s_.blocks.size(); ++i) destroy_block(i);
        s_.blocks.clear();
        s_.live_ranges = 0;
        s_.bytes_in_use = 0;
    }

    // Everything the allocator owns, in one value so that a move takes all of it (a member added here moves too).
    struct state {
        const dispatch* d = nullptr;
        block_allocator_create_info info{};
        VkPhysicalDeviceMemoryProperties memory_properties{};
        std::vector<block> blocks;
        std::uint64_t next_id = 0;
        std::uint64_t live_ranges = 0;
        VkDeviceSize bytes_in_use = 0;
        detail::allocate_memory_counts allocate_counts{};
        std::uint64_t flush_calls = 0;
        VkDeviceSize atom_size = 256; // nonCoherentAtomSize
    };
    state s_{};
};

static_assert(allocator<block_allocator>, "block_allocator must satisfy rtas::vk::allocator");

} // namespace rtas::vk

#endif // RTAS_VULKAN_BLOCK_ALLOCATOR_HPP
