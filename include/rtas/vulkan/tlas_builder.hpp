#ifndef RTAS_VULKAN_TLAS_BUILDER_HPP
#define RTAS_VULKAN_TLAS_BUILDER_HPP

// The top-level acceleration structure, built (or updated) once per frame into the engine's own command buffer.
//
// What it owns: one instance ring (frames_in_flight segments of 64-byte VkAccelerationStructureInstanceKHR records,
// persistently mapped), in staged mode also one device-local instance buffer; one TLAS per frame in flight, each
// in its own storage range; one scratch buffer shared by all builds. Everything grows geometrically (x growth_factor)
// and never shrinks; a grown-out object goes to the caller's retire sink (e.g. rtas::basic_deferred_delete<garbage,
// garbage_deleter<A>>) with the frame after whose completion nothing uses it. Steady-state frames (no growth)
// allocate nothing and create no Vulkan object.
//
// It never submits, never waits on a fence, never idles a queue: record() only records commands.
//
// Frame contract (rtas/frame.hpp). Each frame writes one slot: an instance segment and a TLAS. The checked route
// takes a rtas::frame_slot from a rtas::frame_contract (the manager's), which hands out a slot only once the frame
// that used it last has completed. The frame-number overloads keep the unchecked mapping slot = frame %
// frames_in_flight (rtas::unchecked_slot): before instances(frame) the engine must have waited for frame -
// frames_in_flight to complete. All builds of one builder must be submitted to one queue, in frame order (the
// barriers below order work within that queue).
//
// Barrier design (seed defect 5). One TLAS per frame in flight: frame N's build writes TLAS[N % F] only, never the
// structure frame N-1's shaders may still be reading; an update reads the previous frame's TLAS as its source (a
// read-read overlap with those shaders, which is legal) and writes this frame's TLAS. record() emits, with
// vkCmdPipelineBarrier (Vulkan 1.0; synchronization2 is never used):
//   [staged only] AS build -> transfer (execution dependency: earlier builds have read the device instance buffer
//                 before the copy overwrites it), then vkCmdCopyBuffer upload segment -> device instance buffer;
//   pre-build:    src = AS build (| transfer when staged), access AS write (| transfer write)
//                 dst = AS build, access AS read | AS write | shader read.
//                 Orders the build after BLAS builds and copies recorded earlier (RAW on the BLAS), after the previous
//                 TLAS build that wrote the update source and the shared scratch (RAW/WAW), and after the staged copy.
//                 The TLAS it overwrites was last read by the slot's previous frame. With a frame_slot whose previous
//                 user is known complete, that frame's fence (or timeline) signal, waited on by the host before this
//                 submit, already orders its reads before everything submitted later: a WAR hazard needs only an
//                 execution dependency, which the signal-wait gives, so reader_stages stay out of the first scope
//                 and frame N's build does not wait for frame N-1's shading. With an unchecked slot nothing is
//                 known, so reader_stages join the first scope (the WAR dependency on the GPU side).
//   build:        vkCmdBuildAccelerationStructuresKHR, one TLAS.
//   post-build:   src = AS build, access AS write; dst = reader_stages, access AS read | shader read.
//                 Makes the TLAS visible to the ray queries that follow in this or any later command buffer.
// Host writes into the instance view need no barrier: they happen before the submit, and vkQueueSubmit makes host
// writes to host-coherent memory visible to the device (the implicit host-write ordering guarantee). record()
// flushes the written records first through the allocator (vkFlushMappedMemoryRanges for non-coherent memory).
//
// Update (refit) is chosen only when it is legal and wise: allow_update, same instance count, same blas_set_key as
// the build it refits, the previous TLAS still alive, fewer than rebuild_every consecutive updates, and no
// request_rebuild() pending. Otherwise a full build. (Updating with a changed count is VUID-03708 and device-lost.)
//
// Not thread-safe: one owner thread (the render thread).

#include <algorithm>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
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

// The build-flag preference (VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR or ..._FAST_BUILD_BIT_KHR).
enum class tlas_build_preference : std::uint8_t { fast_trace, fast_build };

struct tlas_builder_create_info {
    // Frames the engine has in flight (>= 1): one instance segment and one TLAS per frame.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    // Instance records each frame holds before the first growth (>= 1). Memory: 64 bytes x frames_in_flight each.
    std::uint32_t initial_instance_capacity = 256;
    // Capacity (instances, TLAS storage, scratch) is multiplied by this when it runs out (>= 2). Never shrinks.
    std::uint32_t growth_factor = 2;
    // Build with ALLOW_UPDATE and refit when legal (same count and BLAS set). false: always a full build.
    bool allow_update = true;
    // A full rebuild after this many consecutive updates, since refit quality degrades (O3DE: 8). 0: no limit.
    std::uint32_t rebuild_every = 8;
    // PREFER_FAST_TRACE (default: a TLAS is traced by many rays) or PREFER_FAST_BUILD.
    tlas_build_preference preference = tlas_build_preference::fast_trace;
    // See instance_memory_mode.
    instance_memory_mode instance_memory = instance_memory_mode::host_visible;
    // Pipeline stages whose shaders read the TLAS with ray queries or trace rays. Each must be supported by the
    // queue the command buffer goes to; VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR needs the ray-tracing pipeline
    // extension enabled. Used on both sides of the builder's barriers.
    VkPipelineStageFlags reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT;
    // Scratch address alignment; 0: minAccelerationStructureScratchOffsetAlignment queried from the device.
    std::uint32_t scratch_alignment = 0;
};

// A writable view of one frame's instance records (VkAccelerationStructureInstanceKHR layout, 64 bytes each; the
// packer's rtas::instance_record has the same layout). Mapped host memory, possibly not coherent: write `count`
// records, do not read back; record() flushes them. Valid until the next instances() or record() call for a later
// frame, or a growth.
struct instance_view {
    void* data = nullptr;         // first record; its device address is 16-byte aligned (VUID-03717)
    std::uint32_t capacity = 0;   // records that fit (>= count); contents are undefined on entry
    std::uint32_t count = 0;      // records asked for
    VkDeviceAddress address = 0;  // device address of data (in staged mode: of the upload segment)

    VkAccelerationStructureInstanceKHR* records() const noexcept {
        return static_cast<VkAccelerationStructureInstanceKHR*>(data);
    }
    // The view as records of the caller's 64-byte instance type (e.g. rtas::instance_record).
    template <class Record>
    std::span<Record> as() const noexcept {
        static_assert(sizeof(Record) == instance_record_size && std::is_trivially_copyable_v<Record>,
                      "rtas::vk::instance_view::as<Record>: Record must be a trivially copyable 64-byte instance record");
        return {static_cast<Record*>(data), count};
    }
};

// What record() did. The handle is frame's slot's TLAS: bind it for this frame (one descriptor per frame in flight,
// or a rewrite per frame). It stays alive until a later record() of the same slot grows it, which hands it to that
// record's retire sink with that later frame.
struct tlas_frame {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE; // bind this for the frame's ray queries
    VkDeviceAddress address = 0;                       // its device address
    bool updated = false;                              // true: refit (MODE_UPDATE), false: full build
    std::uint32_t count = 0;                           // instances in it
};

// Counters since create(). Reallocations count growth events after create() (create's own allocations excluded).
struct tlas_builder_stats {
    std::uint64_t builds = 0;
    std::uint64_t updates = 0;
    // Instance ring growths. Each allocates the ring (and, staged, the device buffer) once for all frames; with
    // initial capacity C, factor g and peak count n this is exactly ceil(log_g(n / C)) for n > C, else 0.
    std::uint32_t instance_reallocations = 0;
    std::uint32_t storage_reallocations = 0;   // TLAS storage growths (per frame slot, so up to F per step)
    std::uint32_t scratch_reallocations = 0;   // scratch growths
    VkDeviceSize instance_capacity = 0;        // current records per frame
    VkDeviceSize scratch_size = 0;             // current scratch bytes (as requested)
};

namespace detail {
inline VkDeviceSize grown(VkDeviceSize current, VkDeviceSize needed, std::uint32_t factor) noexcept {
    VkDeviceSize c = std::max<VkDeviceSize>(current, 1);
    while (c < needed) {
        if (c > std::numeric_limits<VkDeviceSize>::max() / factor) return needed;
        c *= factor;
    }
    return c;
}
} // namespace detail

// basic_tlas_builder<Allocator>: see the header comment. Allocator satisfies rtas::vk::allocator; it and the
// dispatch table must outlive the builder. Move-only.
template <allocator Allocator>
class basic_tlas_builder {
public:
    using allocator_type = Allocator;

    // Validates the create-info, allocates the instance ring, scratch and one TLAS per frame for
    // initial_instance_capacity instances. Errors: errc::invalid_argument (a parameter out of range),
    // allocator or driver errors. Records nothing.
    static result<basic_tlas_builder> create(const dispatch& d, Allocator& alloc, const tlas_builder_create_info& info) {
        if (d.device == VK_NULL_HANDLE || d.CmdBuildAccelerationStructuresKHR == nullptr ||
            d.CmdPipelineBarrier == nullptr)
            return make_error(errc::invalid_argument, "tlas_builder: the dispatch table is not loaded");
        if (info.frames_in_flight == 0)
            return make_error(errc::invalid_argument, "tlas_builder: frames_in_flight must be >= 1");
        if (info.initial_instance_capacity == 0)
            return make_error(errc::invalid_argument, "tlas_builder: initial_instance_capacity must be >= 1");
        if (info.growth_factor < 2)
            return make_error(errc::invalid_argument, "tlas_builder: growth_factor must be >= 2, got " +
                                                          std::to_string(info.growth_factor));
        if (info.reader_stages == 0)
            return make_error(errc::invalid_argument, "tlas_builder: reader_stages must name at least one stage");
        if (info.scratch_alignment & (info.scratch_alignment - 1))
            return make_error(errc::invalid_argument, "tlas_builder: scratch_alignment must be a power of two");

        basic_tlas_builder b(d, alloc, info);
        auto props = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
            VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);
        if (d.GetPhysicalDeviceProperties2 != nullptr && d.physical_device != VK_NULL_HANDLE) {
            auto p2 = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
            p2.pNext = &props;
            d.GetPhysicalDeviceProperties2(d.physical_device, &p2);
        }
        b.max_instances_ = props.maxInstanceCount != 0 ? props.maxInstanceCount : std::numeric_limits<std::uint64_t>::max();
        // Never below the device's minimum (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03710), whatever was asked.
        b.scratch_alignment_ = std::max<std::uint32_t>({info.scratch_alignment,
                                                        props.minAccelerationStructureScratchOffsetAlignment, 1u});
        if (info.initial_instance_capacity > b.max_instances_)
            return make_error(errc::capacity_exceeded, "tlas_builder: initial_instance_capacity exceeds maxInstanceCount");

        // Instance ring.
        auto ring = b.allocate_ring(info.initial_instance_capacity);
        if (!ring) return std::move(ring).error();
        b.ring_ = ring->upload;
        b.device_instances_ = ring->device;
        b.capacity_ = info.initial_instance_capacity;

        // Scratch and per-frame TLAS for the initial capacity.
        const auto sizes = b.query_sizes(info.initial_instance_capacity);
        const VkDeviceSize scratch_bytes = std::max(sizes.buildScratchSize, sizes.updateScratchSize);
        auto s = b.alloc_->allocate({std::max<VkDeviceSize>(scratch_bytes, 1), b.scratch_alignment_, memory_kind::scratch});
        if (!s) return std::move(s).error();
        b.scratch_ = *s;
        b.scratch_size_ = scratch_bytes;
        for (auto& sl : b.slots_) {
            auto t = b.create_tlas(sizes.accelerationStructureSize);
            if (!t) return std::move(t).error();
            sl.storage = t->storage;
            sl.handle = t->handle;
            sl.address = t->address;
            sl.created_size = t->created_size;
        }
        b.cached_count_ = info.initial_instance_capacity;
        b.cached_sizes_ = sizes;
        b.stats_.instance_capacity = b.capacity_;
        b.stats_.scratch_size = b.scratch_size_;
        return b;
    }

    basic_tlas_builder(const basic_tlas_builder&) = delete;
    basic_tlas_builder& operator=(const basic_tlas_builder&) = delete;
    basic_tlas_builder(basic_tlas_builder&& o) noexcept { move_from(o); }
    // Not noexcept: destroying this builder's resources gives them back to the allocator, which may allocate
    // (block_allocator::free keeps a sorted free list); std::bad_alloc then propagates.
    basic_tlas_builder& operator=(basic_tlas_builder&& o) {
        if (this != &o) {
            destroy_all();
            move_from(o);
        }
        return *this;
    }
    // Destroys everything it owns at once. The GPU must no longer use any of it (every recorded frame completed,
    // or the device idle); objects already handed to a retire sink belong to the sink.
    ~basic_tlas_builder() { destroy_all(); }

    // The instance records of `frame`: a view of at least `count` records in that frame's ring segment. Grows the
    // ring (x growth_factor until it fits) when count exceeds the capacity; the old ring is handed to the retire
    // sink of the next record(). Errors, state unchanged: errc::invalid_argument for a frame older than or equal to
    // the last recorded one, or a slot index out of range; errc::capacity_exceeded past maxInstanceCount;
    // allocator errors. `slot` comes from a rtas::frame_contract (checked); the frame overload uses
    // rtas::unchecked_slot(frame, frames_in_flight).
    result<instance_view> instances(std::uint64_t frame, std::uint32_t count) {
        return instances(unchecked_slot(frame, info_.frames_in_flight), count);
    }
    result<instance_view> instances(const frame_slot& slot_info, std::uint32_t count) {
        RTAS_ASSERT(d_ != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (auto bad = bad_slot(slot_info, "instances")) return std::move(*bad);
        if (has_recorded_ && frame <= last_frame_)
            return make_error(errc::invalid_argument, "tlas_builder::instances: frame " + std::to_string(frame) +
                                                          " is not after the last recorded frame " +
                                                          std::to_string(last_frame_));
        if (count > max_instances_)
            return make_error(errc::capacity_exceeded, "tlas_builder::instances: " + std::to_string(count) +
                                                           " instances exceed maxInstanceCount " +
                                                           std::to_string(max_instances_));
        if (count > capacity_) {
            const VkDeviceSize want = std::min<VkDeviceSize>(detail::grown(capacity_, count, info_.growth_factor),
                                                            std::max<VkDeviceSize>(max_instances_, count));
            if (want > std::numeric_limits<std::uint32_t>::max())
                return make_error(errc::capacity_exceeded, "tlas_builder::instances: capacity overflow");
            const auto new_cap = static_cast<std::uint32_t>(want);
            auto ring = allocate_ring(new_cap);
            if (!ring) return std::move(ring).error();
            // The old ring: still read by in-flight builds if it was ever recorded from, else free now.
            if (ring_used_) {
                pending_.push_back(garbage{VK_NULL_HANDLE, ring_, VK_NULL_HANDLE});
                if (device_instances_) pending_.push_back(garbage{VK_NULL_HANDLE, device_instances_, VK_NULL_HANDLE});
            } else {
                alloc_->free(ring_);
                if (device_instances_) alloc_->free(device_instances_);
            }
            ring_ = ring->upload;
            device_instances_ = ring->device;
            ring_used_ = false;
            capacity_ = new_cap;
            ++stats_.instance_reallocations;
            stats_.instance_capacity = capacity_;
        }
        slot& sl = slots_[slot_info.index];
        sl.prepared_frame = frame;
        sl.prepared_count = count;
        sl.prepared = true;
        instance_view v;
        v.data = static_cast<std::byte*>(ring_.mapped) + segment_offset(slot_info.index);
        v.capacity = capacity_;
        v.count = count;
        v.address = ring_.address + segment_offset(slot_info.index);
        return v;
    }

    // Records the build (or update) of frame's TLAS from the first `count` records of instances(frame, ...), with
    // the barriers described at the top, into `cmd` (a command buffer in the recording state, on a queue that
    // supports reader_stages). blas_set_key: the caller's hash of the instances' BLAS addresses, in order; an update
    // needs the same key as the build it refits. Grown-out objects go to `retire` with `frame`.
    // Errors, nothing recorded and state unchanged: errc::invalid_argument (null cmd, instances(frame) not called,
    // frame not after the last recorded one, a slot other than instances()'); errc::capacity_exceeded (count > the
    // count asked of instances()); allocator or driver errors on growth and on the flush of the records.
    // `slot` must be the one given to instances(); with a checked slot (previous_complete) the pre-build barrier
    // has no reader stages in its first scope (see the header comment).
    template <garbage_ring Sink>
    result<tlas_frame> record(VkCommandBuffer cmd, std::uint64_t frame, std::uint32_t count, std::uint64_t blas_set_key,
                              Sink& retire) {
        return record(cmd, unchecked_slot(frame, info_.frames_in_flight), count, blas_set_key, retire);
    }
    template <garbage_ring Sink>
    result<tlas_frame> record(VkCommandBuffer cmd, const frame_slot& slot_info, std::uint32_t count,
                              std::uint64_t blas_set_key, Sink& retire) {
        RTAS_ASSERT(d_ != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "tlas_builder::record: null command buffer");
        if (has_recorded_ && frame <= last_frame_)
            return make_error(errc::invalid_argument, "tlas_builder::record: frame " + std::to_string(frame) +
                                                          " is not after the last recorded frame " +
                                                          std::to_string(last_frame_));
        if (auto bad = bad_slot(slot_info, "record")) return std::move(*bad);
        const std::uint32_t si = slot_info.index;
        slot& sl = slots_[si];
        if (!sl.prepared || sl.prepared_frame != frame)
            return make_error(errc::invalid_argument, "tlas_builder::record: call instances(" + std::to_string(frame) +
                                                          ", count) before record() for that frame");
        if (count > sl.prepared_count)
            return make_error(errc::capacity_exceeded, "tlas_builder::record: count " + std::to_string(count) +
                                                           " exceeds the " + std::to_string(sl.prepared_count) +
                                                           " instances asked of instances()");

        const VkAccelerationStructureBuildSizesInfoKHR sizes = sizes_for(count);
        const bool update = info_.allow_update && has_recorded_ && !force_rebuild_ && last_count_ == count &&
                            last_key_ == blas_set_key && (info_.rebuild_every == 0 || update_chain_ < info_.rebuild_every);
        const VkDeviceSize scratch_needed = update ? sizes.updateScratchSize : sizes.buildScratchSize;

        // Growth: allocate first, commit only when everything succeeded (errors leave the state unchanged).
        // The reuse test compares the size the build needs with the size the TLAS was created with (never the
        // allocation's rounded size: seed defect 4).
        built_tlas fresh{};
        const bool grow_storage = sizes.accelerationStructureSize > sl.created_size;
        if (grow_storage) {
            auto t = create_tlas(detail::grown(sl.created_size, sizes.accelerationStructureSize, info_.growth_factor));
            if (!t) return std::move(t).error();
            fresh = *t;
        }
        allocation fresh_scratch{};
        VkDeviceSize fresh_scratch_size = 0;
        if (scratch_needed > scratch_size_) {
            fresh_scratch_size = detail::grown(scratch_size_, std::max({scratch_needed, sizes.buildScratchSize,
                                                                        sizes.updateScratchSize}),
                                               info_.growth_factor);
            auto s = alloc_->allocate({fresh_scratch_size, scratch_alignment_, memory_kind::scratch});
            if (!s) {
                if (grow_storage) destroy_tlas(fresh);
                return std::move(s).error();
            }
            fresh_scratch = *s;
        }
        // The records the host wrote become visible to the device (a no-op for coherent memory).
        if (count != 0) {
            if (auto f = alloc_->flush(ring_, segment_offset(si), VkDeviceSize{count} * instance_record_size); !f) {
                if (grow_storage) destroy_tlas(fresh);
                if (fresh_scratch) alloc_->free(fresh_scratch);
                return std::move(f).error();
            }
        }

        // Commit. Everything retired here is last used no later than this frame's commands.
        VkAccelerationStructureKHR src = VK_NULL_HANDLE;
        if (update) src = slots_[last_slot_].handle; // may be this slot's old TLAS (frames skipped): kept alive below
        if (grow_storage) {
            retire_to(retire, garbage{sl.handle, sl.storage, VK_NULL_HANDLE}, frame);
            sl.handle = fresh.handle;
            sl.storage = fresh.storage;
            sl.address = fresh.address;
            sl.created_size = fresh.created_size;
            ++stats_.storage_reallocations;
        }
        if (fresh_scratch) {
            retire_to(retire, garbage{VK_NULL_HANDLE, scratch_, VK_NULL_HANDLE}, frame);
            scratch_ = fresh_scratch;
            scratch_size_ = fresh_scratch_size;
            ++stats_.scratch_reallocations;
            stats_.scratch_size = scratch_size_;
        }
        for (auto& g : pending_) retire_to(retire, std::move(g), frame);
        pending_.clear();

        // Record.
        const dispatch& d = *d_;
        const bool staged = info_.instance_memory == instance_memory_mode::staged;
        VkDeviceAddress instance_address = ring_.address + segment_offset(si);
        if (staged) {
            d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                                 VK_PIPELINE_STAGE_TRANSFER_BIT, 0, 0, nullptr, 0, nullptr, 0, nullptr);
            if (count != 0) {
                VkBufferCopy region{};
                region.srcOffset = ring_.offset + segment_offset(si);
                region.dstOffset = device_instances_.offset;
                region.size = VkDeviceSize{count} * instance_record_size;
                d.CmdCopyBuffer(cmd, ring_.buffer, device_instances_.buffer, 1, &region);
            }
            instance_address = device_instances_.address;
        }
        {
            const VkAccessFlags copy_access = staged ? VkAccessFlags{VK_ACCESS_TRANSFER_WRITE_BIT} : VkAccessFlags{0};
            const VkPipelineStageFlags copy_stage = staged ? VkPipelineStageFlags{VK_PIPELINE_STAGE_TRANSFER_BIT}
                                                           : VkPipelineStageFlags{0};
            auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
            mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | copy_access;
            mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR |
                               VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
            // Readers of the slot's previous frame only when its completion is not known (header comment).
            const VkPipelineStageFlags readers = slot_info.previous_complete ? VkPipelineStageFlags{0} : info_.reader_stages;
            const VkPipelineStageFlags src_stages = readers | VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR |
                                                    copy_stage;
            d.CmdPipelineBarrier(cmd, src_stages, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &mb, 0,
                                 nullptr, 0, nullptr);
        }
        auto geom = instance_geometry(instance_address);
        auto bi = build_info(&geom);
        bi.mode = update ? VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR : VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
        bi.srcAccelerationStructure = src;
        bi.dstAccelerationStructure = sl.handle;
        bi.scratchData.deviceAddress = scratch_.address;
        VkAccelerationStructureBuildRangeInfoKHR range{};
        range.primitiveCount = count;
        const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
        d.CmdBuildAccelerationStructuresKHR(cmd, 1, &bi, &ranges);
        {
            auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
            mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
            mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
            d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, info_.reader_stages, 0, 1,
                                 &mb, 0, nullptr, 0, nullptr);
        }

        // Bookkeeping.
        ring_used_ = true;
        sl.prepared = false;
        sl.recorded_frame = frame;
        has_recorded_ = true;
        last_frame_ = frame;
        last_slot_ = si;
        last_count_ = count;
        last_key_ = blas_set_key;
        force_rebuild_ = false;
        if (update) {
            ++update_chain_;
            ++stats_.updates;
        } else {
            update_chain_ = 0;
            ++stats_.builds;
        }
        return tlas_frame{sl.handle, sl.address, update, count};
    }

    // The next record() does a full build, whatever else holds (e.g. after large motion degraded the refit).
    void request_rebuild() noexcept { force_rebuild_ = true; }

    // `frame` was recorded (or prepared) but its command buffer will never be submitted: the next record() does a
    // full build (an update would read this frame's never-built TLAS as its source) and the slot's prepared records
    // are forgotten. What record() retired stays retired with `frame` (nothing of it is in use). Frame numbers must
    // still increase afterwards.
    void abandon(std::uint64_t frame) noexcept {
        for (auto& sl : slots_)
            if (sl.prepared && sl.prepared_frame == frame) sl.prepared = false;
        if (has_recorded_ && last_frame_ == frame) force_rebuild_ = true;
    }

    // The TLAS of the slot `frame` recorded into or prepared (else of its unchecked slot frame % frames_in_flight),
    // as it stands (VK_NULL_HANDLE after a move). Its contents are frame's only after record(frame).
    VkAccelerationStructureKHR tlas(std::uint64_t frame) const noexcept {
        return slots_.empty() ? VK_NULL_HANDLE : slots_[slot_of(frame)].handle;
    }
    // The size frame's TLAS was created with (what the reuse test compares against).
    VkDeviceSize tlas_created_size(std::uint64_t frame) const noexcept {
        return slots_.empty() ? 0 : slots_[slot_of(frame)].created_size;
    }
    // Records each frame's instance segment holds.
    std::uint32_t instance_capacity() const noexcept { return capacity_; }
    const tlas_builder_stats& stats() const noexcept { return stats_; }
    const tlas_builder_create_info& info() const noexcept { return info_; }

private:
    struct slot {
        allocation storage{};
        VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
        VkDeviceAddress address = 0;
        VkDeviceSize created_size = 0; // the size passed to vkCreateAccelerationStructureKHR
        std::uint64_t prepared_frame = 0;
        std::uint64_t recorded_frame = 0;
        std::uint32_t prepared_count = 0;
        bool prepared = false;
    };
    struct built_tlas {
        allocation storage{};
        VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
        VkDeviceAddress address = 0;
        VkDeviceSize created_size = 0;
    };
    struct ring_pair {
        allocation upload{};
        allocation device{};
    };

    basic_tlas_builder(const dispatch& d, Allocator& alloc, const tlas_builder_create_info& info)
        : d_(&d), alloc_(&alloc), info_(info), slots_(info.frames_in_flight) {
        pending_.reserve(8);
    }

    // The slot frame recorded into or prepared, else its unchecked slot (for the observers above).
    // errc::invalid_argument when a frame_slot does not name one of this builder's slots.
    std::optional<error> bad_slot(const frame_slot& s, const char* what) const {
        if (s.index < slots_.size()) return std::nullopt;
        return make_error(errc::invalid_argument, std::string("tlas_builder::") + what + ": slot " +
                                                      std::to_string(s.index) + " of " + std::to_string(slots_.size()));
    }
    std::uint32_t slot_of(std::uint64_t frame) const noexcept {
        for (std::uint32_t i = 0; i < slots_.size(); ++i)
            if (frame != 0 && (slots_[i].recorded_frame == frame || (slots_[i].prepared && slots_[i].prepared_frame == frame)))
                return i;
        return unchecked_slot(frame, info_.frames_in_flight).index;
    }
    VkDeviceSize segment_offset(std::uint32_t slot_index) const noexcept {
        return VkDeviceSize{slot_index} * capacity_ * instance_record_size;
    }

    VkBuildAccelerationStructureFlagsKHR build_flags() const noexcept {
        VkBuildAccelerationStructureFlagsKHR f = info_.preference == tlas_build_preference::fast_trace
                                                     ? VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR
                                                     : VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_BUILD_BIT_KHR;
        if (info_.allow_update) f |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR;
        return f;
    }
    static VkAccelerationStructureGeometryKHR instance_geometry(VkDeviceAddress address) noexcept {
        auto g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
        g.geometryType = VK_GEOMETRY_TYPE_INSTANCES_KHR;
        g.geometry.instances = make_info<VkAccelerationStructureGeometryInstancesDataKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_INSTANCES_DATA_KHR);
        g.geometry.instances.arrayOfPointers = VK_FALSE;
        g.geometry.instances.data.deviceAddress = address;
        return g;
    }
    VkAccelerationStructureBuildGeometryInfoKHR build_info(const VkAccelerationStructureGeometryKHR* g) const noexcept {
        auto bi = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
        bi.type = VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR;
        bi.flags = build_flags();
        bi.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
        bi.geometryCount = 1;
        bi.pGeometries = g;
        return bi;
    }
    VkAccelerationStructureBuildSizesInfoKHR query_sizes(std::uint32_t count) const {
        auto geom = instance_geometry(0);
        auto bi = build_info(&geom);
        auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        d_->GetAccelerationStructureBuildSizesKHR(d_->device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi,
                                                  &count, &sizes);
        return sizes;
    }
    // Sizes depend only on the count (the flags are fixed): cache the last answer.
    VkAccelerationStructureBuildSizesInfoKHR sizes_for(std::uint32_t count) {
        if (count != cached_count_) {
            cached_sizes_ = query_sizes(count);
            cached_count_ = count;
        }
        return cached_sizes_;
    }

    result<ring_pair> allocate_ring(std::uint32_t capacity) {
        const VkDeviceSize segment = VkDeviceSize{capacity} * instance_record_size;
        auto up = alloc_->allocate({segment * info_.frames_in_flight, instance_buffer_alignment, memory_kind::upload});
        if (!up) return std::move(up).error();
        if (up->mapped == nullptr || (up->address % instance_buffer_alignment) != 0) {
            alloc_->free(*up);
            return make_error(errc::invalid_argument, "tlas_builder: the allocator returned upload memory that is not "
                                                      "mapped or not 16-byte aligned");
        }
        ring_pair p{*up, {}};
        if (info_.instance_memory == instance_memory_mode::staged) {
            auto dev = alloc_->allocate({segment, instance_buffer_alignment, memory_kind::device_instances});
            if (!dev) {
                alloc_->free(p.upload);
                return std::move(dev).error();
            }
            p.device = *dev;
        }
        return p;
    }

    result<built_tlas> create_tlas(VkDeviceSize size) {
        auto c = detail::create_structure(*d_, *alloc_, size, VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR,
                                          "tlas_builder");
        if (!c) return std::move(c).error();
        built_tlas t{};
        t.storage = c->storage;
        t.handle = c->handle;
        t.address = c->address;
        t.created_size = c->size;
        return t;
    }
    void destroy_tlas(built_tlas& t) {
        if (t.handle != VK_NULL_HANDLE) d_->DestroyAccelerationStructureKHR(d_->device, t.handle, d_->allocation_callbacks);
        if (t.storage) alloc_->free(t.storage);
        t = {};
    }

    template <class Sink>
    static void retire_to(Sink& sink, garbage&& g, std::uint64_t frame) {
        detail::retire_to(sink, std::move(g), frame);
    }

    void destroy_all() {
        if (d_ == nullptr) return;
        for (auto& sl : slots_) {
            if (sl.handle != VK_NULL_HANDLE)
                d_->DestroyAccelerationStructureKHR(d_->device, sl.handle, d_->allocation_callbacks);
            if (sl.storage) alloc_->free(sl.storage);
        }
        slots_.clear();
        for (auto& g : pending_) garbage_deleter<Allocator>{d_, alloc_}(std::move(g));
        pending_.clear();
        if (ring_) alloc_->free(ring_);
        if (device_instances_) alloc_->free(device_instances_);
        if (scratch_) alloc_->free(scratch_);
        ring_ = device_instances_ = scratch_ = allocation{};
        d_ = nullptr;
    }

    void move_from(basic_tlas_builder& o) noexcept {
        d_ = std::exchange(o.d_, nullptr);
        alloc_ = o.alloc_;
        info_ = o.info_;
        slots_ = std::move(o.slots_);
        pending_ = std::move(o.pending_);
        ring_ = std::exchange(o.ring_, allocation{});
        device_instances_ = std::exchange(o.device_instances_, allocation{});
        scratch_ = std::exchange(o.scratch_, allocation{});
        scratch_size_ = o.scratch_size_;
        scratch_alignment_ = o.scratch_alignment_;
        capacity_ = o.capacity_;
        max_instances_ = o.max_instances_;
        ring_used_ = o.ring_used_;
        has_recorded_ = o.has_recorded_;
        last_frame_ = o.last_frame_;
        last_slot_ = o.last_slot_;
        last_count_ = o.last_count_;
        last_key_ = o.last_key_;
        update_chain_ = o.update_chain_;
        force_rebuild_ = o.force_rebuild_;
        cached_count_ = o.cached_count_;
        cached_sizes_ = o.cached_sizes_;
        stats_ = o.stats_;
        o.slots_.clear();
        o.pending_.clear();
    }

    const dispatch* d_ = nullptr;
    Allocator* alloc_ = nullptr;
    tlas_builder_create_info info_{};
    std::vector<slot> slots_;
    std::vector<garbage> pending_; // grown-out instance rings, handed to the next record()'s sink
    allocation ring_{};             // upload: frames_in_flight segments of capacity_ records
    allocation device_instances_{}; // staged mode: capacity_ records, device-local
    allocation scratch_{};
    VkDeviceSize scratch_size_ = 0;   // bytes requested for scratch_ (what the size test compares against)
    VkDeviceSize scratch_alignment_ = 1;
    std::uint32_t capacity_ = 0;
    std::uint64_t max_instances_ = 0;
    bool ring_used_ = false;     // a record() has built from the current ring
    bool has_recorded_ = false;
    std::uint64_t last_frame_ = 0;
    std::uint32_t last_slot_ = 0;
    std::uint32_t last_count_ = 0;
    std::uint64_t last_key_ = 0;
    std::uint32_t update_chain_ = 0; // consecutive updates since the last full build
    bool force_rebuild_ = false;
    std::uint32_t cached_count_ = std::numeric_limits<std::uint32_t>::max();
    VkAccelerationStructureBuildSizesInfoKHR cached_sizes_ = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
    tlas_builder_stats stats_{};
};

// The common case: rtas's own sub-allocator.
using tlas_builder = basic_tlas_builder<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_TLAS_BUILDER_HPP
