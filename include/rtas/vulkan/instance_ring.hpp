#ifndef RTAS_VULKAN_INSTANCE_RING_HPP
#define RTAS_VULKAN_INSTANCE_RING_HPP

// The TLAS builder's instance records: one persistently mapped upload buffer holding frames_in_flight segments of
// `capacity` 64-byte VkAccelerationStructureInstanceKHR records (segment i belongs to frame slot i), and in staged
// mode one device-local buffer of `capacity` records that the build reads after a vkCmdCopyBuffer.
//
// Growth: reserve(count) allocates a ring of capacity x growth_factor^k >= count (allocate first: on an error the
// ring is unchanged). The old buffers are still read by in-flight builds once a record() built from them: they wait
// in pending() until the next record() hands them to its retire sink with its frame; a ring no build read is freed
// at once. Steady state (no growth) allocates nothing.
//
// A part of basic_tlas_builder, not a standalone owner: plain data (moved by copying its members and resetting the
// source), freed only by release(). The dispatch table and allocator it was created with must outlive it.
// Not thread-safe.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <string_view>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk {

// Where the instance records live while the build reads them.
enum class instance_memory_mode : std::uint8_t {
    // Written straight into mapped host-visible memory (upload kind), which the build reads over the bus. Default:
    // no copy, no extra memory; best on integrated GPUs and for small TLAS.
    host_visible,
    // Written into a mapped upload ring, copied into a device-local buffer (device_instances kind) with
    // vkCmdCopyBuffer recorded in the same command buffer, then built from there. Best for large TLAS on discrete GPUs.
    staged,
};

namespace detail {
// current x factor^k, the first such value >= needed (needed itself when the product would overflow).
inline VkDeviceSize grown(VkDeviceSize current, VkDeviceSize needed, std::uint32_t factor) noexcept {
    VkDeviceSize c = std::max<VkDeviceSize>(current, 1);
    while (c < needed) {
        if (c > std::numeric_limits<VkDeviceSize>::max() / factor) return needed;
        c *= factor;
    }
    return c;
}
} // namespace detail

template <allocator Allocator>
class basic_instance_ring {
public:
    basic_instance_ring() = default;

    // Allocates `capacity` (>= 1) records per segment. Errors: allocator errors; errc::invalid_argument when the
    // allocator's upload memory is not mapped or not 16-byte aligned
    // (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715).
    static result<basic_instance_ring> create(const dispatch& d, Allocator& alloc, std::uint32_t segments,
                                              std::uint32_t capacity, instance_memory_mode mode) {
        basic_instance_ring r;
        r.d_ = &d;
        r.alloc_ = &alloc;
        r.segments_ = segments;
        r.mode_ = mode;
        r.pending_.reserve(4);
        auto b = r.allocate(capacity);
        if (!b) return std::move(b).error();
        r.buffers_ = *b;
        r.capacity_ = capacity;
        r.name_buffers();
        return r;
    }

    // Makes every segment hold at least `count` records (growth_factor >= 2; max: the device's maxInstanceCount).
    // Returns whether it grew. Errors, ring unchanged: errc::capacity_exceeded (a capacity past uint32), allocator
    // errors.
    result<bool> reserve(std::uint32_t count, std::uint32_t growth_factor, std::uint64_t max) {
        if (count <= capacity_) return false;
        const VkDeviceSize want = std::min<VkDeviceSize>(detail::grown(capacity_, count, growth_factor),
                                                        std::max<VkDeviceSize>(max, count));
        if (want > std::numeric_limits<std::uint32_t>::max())
            return make_error(errc::capacity_exceeded, "tlas_builder::instances: capacity overflow");
        auto b = allocate(static_cast<std::uint32_t>(want));
        if (!b) return std::move(b).error();
        if (used_) {
            pending_.push_back(garbage{VK_NULL_HANDLE, buffers_.upload, VK_NULL_HANDLE});
            if (buffers_.device) pending_.push_back(garbage{VK_NULL_HANDLE, buffers_.device, VK_NULL_HANDLE});
        } else {
            free(buffers_);
        }
        buffers_ = *b;
        used_ = false;
        capacity_ = static_cast<std::uint32_t>(want);
        ++reallocations_;
        name_buffers();
        return true;
    }

    // Segment `segment`'s first record, mapped, and its device address.
    void* segment_data(std::uint32_t segment) const noexcept {
        return static_cast<std::byte*>(buffers_.upload.mapped) + segment_offset(segment);
    }
    VkDeviceAddress segment_address(std::uint32_t segment) const noexcept {
        return buffers_.upload.address + segment_offset(segment);
    }

    // Makes the host's writes to the first `count` records of `segment` visible to the device.
    result<void> flush(std::uint32_t segment, std::uint32_t count) {
        if (count == 0) return {};
        return alloc_->flush(buffers_.upload, segment_offset(segment), VkDeviceSize{count} * instance_record_size);
    }

    // Records what makes `segment`'s first `count` records readable by a build and returns the address the build
    // reads. Host-visible mode: nothing, the segment's address. Staged mode: an AS build -> transfer execution
    // barrier (earlier builds have read the device buffer before it is overwritten), then the copy; the device
    // buffer's address (the caller's pre-build barrier covers the transfer write). Marks the ring used.
    VkDeviceAddress record_upload(VkCommandBuffer cmd, std::uint32_t segment, std::uint32_t count) {
        used_ = true;
        if (mode_ != instance_memory_mode::staged) return segment_address(segment);
        d_->CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, VK_PIPELINE_STAGE_TRANSFER_BIT,
                               0, 0, nullptr, 0, nullptr, 0, nullptr);
        if (count != 0) {
            VkBufferCopy region{};
            region.srcOffset = buffers_.upload.offset + segment_offset(segment);
            region.dstOffset = buffers_.device.offset;
            region.size = VkDeviceSize{count} * instance_record_size;
            d_->CmdCopyBuffer(cmd, buffers_.upload.buffer, buffers_.device.buffer, 1, &region);
        }
        return buffers_.device.address;
    }

    // Staged mode, partial upload: an AS build -> transfer execution barrier (earlier builds have read the device
    // buffer before it is overwritten), then one vkCmdCopyBuffer of `regions` (none: no copy), given with offsets
    // relative to `segment`'s first record (srcOffset) and to the device buffer's first record (dstOffset), and
    // rewritten here to the buffers' offsets. Returns the device buffer's address (the caller's pre-build barrier
    // covers the transfer write). Marks the ring used.
    VkDeviceAddress record_copies(VkCommandBuffer cmd, std::uint32_t segment, std::span<VkBufferCopy> regions) {
        RTAS_ASSERT(mode_ == instance_memory_mode::staged, "instance_ring::record_copies: needs staged mode");
        used_ = true;
        d_->CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, VK_PIPELINE_STAGE_TRANSFER_BIT,
                               0, 0, nullptr, 0, nullptr, 0, nullptr);
        if (!regions.empty()) {
            const VkDeviceSize src = buffers_.upload.offset + segment_offset(segment);
            for (VkBufferCopy& r : regions) {
                r.srcOffset += src;
                r.dstOffset += buffers_.device.offset;
            }
            d_->CmdCopyBuffer(cmd, buffers_.upload.buffer, buffers_.device.buffer,
                              static_cast<std::uint32_t>(regions.size()), regions.data());
        }
        return buffers_.device.address;
    }
    // The device buffer's address (staged mode; 0 otherwise).
    VkDeviceAddress device_address() const noexcept { return buffers_.device.address; }

    // Hands the grown-out buffers to `sink` with `frame` (the frame whose commands last read them).
    template <garbage_ring Sink>
    void retire_pending(Sink& sink, std::uint64_t frame) {
        for (auto& g : pending_) detail::retire_to(sink, std::move(g), frame);
        pending_.clear();
    }

    // Frees everything at once (the GPU no longer reads any of it). Idempotent.
    void release() {
        if (alloc_ == nullptr) return;
        for (auto& g : pending_) garbage_deleter<Allocator>{d_, alloc_}(std::move(g));
        pending_.clear();
        free(buffers_);
        buffers_ = {};
        alloc_ = nullptr;
    }

    std::uint32_t capacity() const noexcept { return capacity_; }     // records per segment
    std::uint32_t reallocations() const noexcept { return reallocations_; } // growths since create()
    bool staged() const noexcept { return mode_ == instance_memory_mode::staged; }

private:
    struct buffers {
        allocation upload{}; // segments_ segments of capacity records
        allocation device{}; // staged mode: capacity records, device-local
    };

    VkDeviceSize segment_offset(std::uint32_t segment) const noexcept {
        return VkDeviceSize{segment} * capacity_ * instance_record_size;
    }
    result<buffers> allocate(std::uint32_t capacity) {
        const VkDeviceSize segment = VkDeviceSize{capacity} * instance_record_size;
        auto up = alloc_->allocate({segment * segments_, instance_buffer_alignment, memory_kind::upload});
        if (!up) return std::move(up).error();
        if (up->mapped == nullptr || (up->address % instance_buffer_alignment) != 0) {
            alloc_->free(*up);
            return make_error(errc::invalid_argument, "tlas_builder: the allocator returned upload memory that is not "
                                                      "mapped or not 16-byte aligned");
        }
        buffers b{*up, {}};
        if (mode_ == instance_memory_mode::staged) {
            auto dev = alloc_->allocate({segment, instance_buffer_alignment, memory_kind::device_instances});
            if (!dev) {
                alloc_->free(b.upload);
                return std::move(dev).error();
            }
            b.device = *dev;
        }
        return b;
    }
    void free(const buffers& b) {
        if (b.upload) alloc_->free(b.upload);
        if (b.device) alloc_->free(b.device);
    }
    // The buffers may be shared with other allocations of the allocator (a sub-allocated block): the name says
    // what the buffer holds for rtas's own use.
    void name_buffers() const noexcept {
        detail::set_object_name(*d_, VK_OBJECT_TYPE_BUFFER, detail::object_handle(buffers_.upload.buffer),
                                "rtas tlas instance ring (upload)");
        if (buffers_.device)
            detail::set_object_name(*d_, VK_OBJECT_TYPE_BUFFER, detail::object_handle(buffers_.device.buffer),
                                    "rtas tlas instance ring (device)");
    }

    const dispatch* d_ = nullptr;
    Allocator* alloc_ = nullptr;
    std::uint32_t segments_ = 0;
    instance_memory_mode mode_ = instance_memory_mode::host_visible;
    buffers buffers_{};
    std::uint32_t capacity_ = 0;
    std::uint32_t reallocations_ = 0;
    bool used_ = false;             // a build has read the current buffers
    std::vector<garbage> pending_;  // grown-out buffers, for the next record()'s sink
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_INSTANCE_RING_HPP
