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
// Barrier design. One TLAS per frame in flight: frame N's build writes TLAS[N % F] only, never the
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
// Update (refit) or full build: rtas::can_update (rtas/tlas_update.hpp) on the previous build's count, order_key,
// flags and update chain against this frame's, with request_rebuild() and abandon() forcing a full build.
//
// Parts: the create-info, view, report and stats types (rtas/vulkan/tlas_types.hpp), the instance ring
// (rtas/vulkan/instance_ring.hpp), the per-frame TLAS (rtas/vulkan/tlas_slots.hpp), the update rule
// (rtas/tlas_update.hpp). This header is the one to include.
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
#include "rtas/tlas_update.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/instance_ring.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_build_info.hpp"
#include "rtas/vulkan/tlas_slots.hpp"
#include "rtas/vulkan/tlas_types.hpp"

namespace rtas::vk {

// basic_tlas_builder<Allocator>: see the header comment. Allocator satisfies rtas::vk::allocator; it and the
// dispatch table must outlive the builder. Move-only; a moved-from builder owns nothing.
template <allocator Allocator>
class basic_tlas_builder {
public:
    using allocator_type = Allocator;

    // Validates the create-info, allocates the instance ring, scratch and one TLAS per frame for
    // initial_instance_capacity instances. Errors: errc::invalid_argument (a parameter out of range),
    // allocator or driver errors. Records nothing.
    static result<basic_tlas_builder> create(const dispatch& d, Allocator& alloc, const tlas_builder_create_info& info) {
        const tlas_options& o = info.options;
        if (d.device == VK_NULL_HANDLE || d.CmdBuildAccelerationStructuresKHR == nullptr ||
            d.CmdPipelineBarrier == nullptr)
            return make_error(errc::invalid_argument, "tlas_builder: the dispatch table is not loaded");
        if (auto bad = detail::check_tlas_create_info("tlas_builder", info.frames_in_flight, o)) return std::move(*bad);

        basic_tlas_builder b;
        state& s = b.s_;
        s.d = &d;
        s.alloc = &alloc;
        s.info = info;
        const detail::tlas_device_limits limits = detail::query_tlas_device_limits(d, o);
        s.max_instances = limits.max_instances;
        s.scratch_alignment = limits.scratch_alignment;
        if (o.initial_instance_capacity > s.max_instances)
            return make_error(errc::capacity_exceeded, "tlas_builder: initial_instance_capacity exceeds maxInstanceCount");

        auto ring = basic_instance_ring<Allocator>::create(d, alloc, info.frames_in_flight, o.initial_instance_capacity,
                                                           o.instance_memory);
        if (!ring) return std::move(ring).error();
        s.ring = std::move(*ring);

        const auto sizes = b.query_sizes(o.initial_instance_capacity);
        const VkDeviceSize scratch_bytes = std::max(sizes.buildScratchSize, sizes.updateScratchSize);
        auto sc = alloc.allocate({std::max<VkDeviceSize>(scratch_bytes, 1), s.scratch_alignment, memory_kind::scratch});
        if (!sc) return std::move(sc).error();
        s.scratch = *sc;
        s.scratch_size = scratch_bytes;
        auto slots = basic_tlas_slots<Allocator>::create(d, alloc, info.frames_in_flight, sizes.accelerationStructureSize);
        if (!slots) return std::move(slots).error();
        s.slots = std::move(*slots);
        s.cached_count = o.initial_instance_capacity;
        s.cached_sizes = sizes;
        s.stats.instance_capacity = s.ring.capacity();
        s.stats.scratch_size = s.scratch_size;
        return b;
    }

    basic_tlas_builder(const basic_tlas_builder&) = delete;
    basic_tlas_builder& operator=(const basic_tlas_builder&) = delete;
    basic_tlas_builder(basic_tlas_builder&& o) noexcept : s_(std::exchange(o.s_, state{})) {}
    // Not noexcept: destroying this builder's resources gives them back to the allocator, which may allocate
    // (block_allocator::free keeps a sorted free list); std::bad_alloc then propagates.
    basic_tlas_builder& operator=(basic_tlas_builder&& o) {
        if (this != &o) {
            destroy_all();
            s_ = std::exchange(o.s_, state{});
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
        return instances(unchecked_slot(frame, s_.info.frames_in_flight), count);
    }
    result<instance_view> instances(const frame_slot& slot_info, std::uint32_t count) {
        RTAS_ASSERT(s_.d != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (auto bad = bad_slot(slot_info, "instances")) return std::move(*bad);
        if (s_.has_recorded && frame <= s_.last_frame)
            return make_error(errc::invalid_argument, "tlas_builder::instances: frame " + std::to_string(frame) +
                                                          " is not after the last recorded frame " +
                                                          std::to_string(s_.last_frame));
        if (count > s_.max_instances)
            return make_error(errc::capacity_exceeded, "tlas_builder::instances: " + std::to_string(count) +
                                                           " instances exceed maxInstanceCount " +
                                                           std::to_string(s_.max_instances));
        auto grew = s_.ring.reserve(count, s_.info.options.growth_factor, s_.max_instances);
        if (!grew) return std::move(grew).error();
        if (*grew) {
            s_.stats.instance_reallocations = s_.ring.reallocations();
            s_.stats.instance_capacity = s_.ring.capacity();
        }
        tlas_slot& sl = s_.slots[slot_info.index];
        sl.prepared_frame = frame;
        sl.prepared_count = count;
        sl.prepared = true;
        instance_view v;
        v.data = s_.ring.segment_data(slot_info.index);
        v.capacity = s_.ring.capacity();
        v.count = count;
        v.address = s_.ring.segment_address(slot_info.index);
        return v;
    }

    // Records the build (or update) of frame's TLAS from the first `count` records of instances(frame, ...), with
    // the barriers described at the top, into `cmd` (a command buffer in the recording state, on a queue that
    // supports reader_stages). order_key: the caller's hash of the instances' BLAS addresses, in order (the
    // packer's pack_stats::order_key); an update needs the same key as the build it refits (rtas::can_update).
    // Grown-out objects go to `retire` with `frame`.
    // Errors, nothing recorded and state unchanged: errc::invalid_argument (null cmd, instances(frame) not called,
    // frame not after the last recorded one, a slot other than instances()'); errc::capacity_exceeded (count > the
    // count asked of instances()); allocator or driver errors on growth and on the flush of the records.
    // `slot` must be the one given to instances(); with a checked slot (previous_complete) the pre-build barrier
    // has no reader stages in its first scope (see the header comment).
    template <garbage_ring Sink>
    result<tlas_frame> record(VkCommandBuffer cmd, std::uint64_t frame, std::uint32_t count, std::uint64_t order_key,
                              Sink& retire) {
        return record(cmd, unchecked_slot(frame, s_.info.frames_in_flight), count, order_key, retire);
    }
    template <garbage_ring Sink>
    result<tlas_frame> record(VkCommandBuffer cmd, const frame_slot& slot_info, std::uint32_t count,
                              std::uint64_t order_key, Sink& retire) {
        RTAS_ASSERT(s_.d != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "tlas_builder::record: null command buffer");
        if (s_.has_recorded && frame <= s_.last_frame)
            return make_error(errc::invalid_argument, "tlas_builder::record: frame " + std::to_string(frame) +
                                                          " is not after the last recorded frame " +
                                                          std::to_string(s_.last_frame));
        if (auto bad = bad_slot(slot_info, "record")) return std::move(*bad);
        const std::uint32_t si = slot_info.index;
        tlas_slot& sl = s_.slots[si];
        if (!sl.prepared || sl.prepared_frame != frame)
            return make_error(errc::invalid_argument, "tlas_builder::record: call instances(" + std::to_string(frame) +
                                                          ", count) before record() for that frame");
        if (count > sl.prepared_count)
            return make_error(errc::capacity_exceeded, "tlas_builder::record: count " + std::to_string(count) +
                                                           " exceeds the " + std::to_string(sl.prepared_count) +
                                                           " instances asked of instances()");

        const VkAccelerationStructureBuildSizesInfoKHR sizes = sizes_for(count);
        const tlas_next_build next{{count, order_key, build_flags()}, s_.info.options.rebuild_every, s_.force_rebuild};
        const bool update = can_update(s_.previous, next);
        const VkDeviceSize scratch_needed = update ? sizes.updateScratchSize : sizes.buildScratchSize;

        // Growth: allocate first, commit only when everything succeeded (errors leave the state unchanged).
        detail::created_structure fresh{};
        const bool grow_storage = sizes.accelerationStructureSize > sl.tlas.size;
        if (grow_storage) {
            auto t = s_.slots.allocate_grown(si, sizes.accelerationStructureSize, s_.info.options.growth_factor);
            if (!t) return std::move(t).error();
            fresh = *t;
        }
        allocation fresh_scratch{};
        VkDeviceSize fresh_scratch_size = 0;
        if (scratch_needed > s_.scratch_size) {
            fresh_scratch_size = detail::grown(s_.scratch_size, std::max({scratch_needed, sizes.buildScratchSize,
                                                                          sizes.updateScratchSize}),
                                               s_.info.options.growth_factor);
            auto sc = s_.alloc->allocate({fresh_scratch_size, s_.scratch_alignment, memory_kind::scratch});
            if (!sc) {
                if (grow_storage) s_.slots.drop(fresh);
                return std::move(sc).error();
            }
            fresh_scratch = *sc;
        }
        // The records the host wrote become visible to the device (a no-op for coherent memory).
        if (auto f = s_.ring.flush(si, count); !f) {
            if (grow_storage) s_.slots.drop(fresh);
            if (fresh_scratch) s_.alloc->free(fresh_scratch);
            return std::move(f).error();
        }

        // Commit. Everything retired here is last used no later than this frame's commands.
        VkAccelerationStructureKHR src = VK_NULL_HANDLE;
        if (update) src = s_.slots[s_.last_slot].tlas.handle; // may be this slot's old TLAS (frames skipped): kept alive below
        if (grow_storage) {
            s_.slots.install(si, fresh, retire, frame);
            ++s_.stats.storage_reallocations;
        }
        if (fresh_scratch) {
            detail::retire_to(retire, garbage{VK_NULL_HANDLE, s_.scratch, VK_NULL_HANDLE}, frame);
            s_.scratch = fresh_scratch;
            s_.scratch_size = fresh_scratch_size;
            ++s_.stats.scratch_reallocations;
            s_.stats.scratch_size = s_.scratch_size;
        }
        s_.ring.retire_pending(retire, frame);

        // Record.
        const dispatch& d = *s_.d;
        const VkDeviceAddress instance_address = s_.ring.record_upload(cmd, si, count);
        {
            const bool staged = s_.ring.staged();
            const VkAccessFlags copy_access = staged ? VkAccessFlags{VK_ACCESS_TRANSFER_WRITE_BIT} : VkAccessFlags{0};
            const VkPipelineStageFlags copy_stage = staged ? VkPipelineStageFlags{VK_PIPELINE_STAGE_TRANSFER_BIT}
                                                           : VkPipelineStageFlags{0};
            auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
            mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | copy_access;
            mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR |
                               VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
            // Readers of the slot's previous frame only when its completion is not known (header comment).
            const VkPipelineStageFlags readers =
                slot_info.previous_complete ? VkPipelineStageFlags{0} : s_.info.options.reader_stages;
            const VkPipelineStageFlags src_stages = readers | VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR |
                                                    copy_stage;
            d.CmdPipelineBarrier(cmd, src_stages, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &mb, 0,
                                 nullptr, 0, nullptr);
        }
        auto geom = instance_geometry(instance_address);
        auto bi = build_info(&geom);
        bi.mode = update ? VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR : VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
        bi.srcAccelerationStructure = src;
        bi.dstAccelerationStructure = sl.tlas.handle;
        bi.scratchData.deviceAddress = s_.scratch.address;
        VkAccelerationStructureBuildRangeInfoKHR range{};
        range.primitiveCount = count;
        const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
        d.CmdBuildAccelerationStructuresKHR(cmd, 1, &bi, &ranges);
        {
            auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
            mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
            mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
            d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                                 s_.info.options.reader_stages, 0, 1, &mb, 0, nullptr, 0, nullptr);
        }

        // Bookkeeping.
        sl.prepared = false;
        sl.recorded_frame = frame;
        s_.has_recorded = true;
        s_.last_frame = frame;
        s_.last_slot = si;
        s_.previous = after_build(s_.previous, next, update);
        s_.force_rebuild = false;
        ++(update ? s_.stats.updates : s_.stats.builds);
        return tlas_frame{sl.tlas.handle, sl.tlas.address, update, count};
    }

    // The next record() does a full build, whatever else holds (e.g. after large motion degraded the refit).
    void request_rebuild() noexcept { s_.force_rebuild = true; }

    // `frame` was recorded (or prepared) but its command buffer will never be submitted: the next record() does a
    // full build (an update would read this frame's never-built TLAS as its source) and the slot's prepared records
    // are forgotten. What record() retired stays retired with `frame` (nothing of it is in use). Frame numbers must
    // still increase afterwards.
    void abandon(std::uint64_t frame) noexcept {
        for (auto& sl : s_.slots)
            if (sl.prepared && sl.prepared_frame == frame) sl.prepared = false;
        if (s_.has_recorded && s_.last_frame == frame) s_.force_rebuild = true;
    }

    // The TLAS of the slot `frame` recorded into or prepared (else of its unchecked slot frame % frames_in_flight),
    // as it stands (VK_NULL_HANDLE after a move). Its contents are frame's only after record(frame).
    VkAccelerationStructureKHR tlas(std::uint64_t frame) const noexcept {
        return s_.slots.empty() ? VK_NULL_HANDLE : s_.slots[s_.slots.slot_of(frame)].tlas.handle;
    }
    // The size frame's TLAS was created with (what the reuse test compares against).
    VkDeviceSize tlas_created_size(std::uint64_t frame) const noexcept {
        return s_.slots.empty() ? 0 : s_.slots[s_.slots.slot_of(frame)].tlas.size;
    }
    // Records each frame's instance segment holds.
    std::uint32_t instance_capacity() const noexcept { return s_.ring.capacity(); }
    const tlas_builder_stats& stats() const noexcept { return s_.stats; }
    const tlas_builder_create_info& create_info() const noexcept { return s_.info; }

private:
    static_assert(tlas_allow_update_flag == VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR,
                  "rtas::tlas_allow_update_flag must spell VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR");

    // Everything the builder owns, moved whole (a member added here moves with the rest).
    struct state {
        const dispatch* d = nullptr;
        Allocator* alloc = nullptr;
        tlas_builder_create_info info{};
        basic_instance_ring<Allocator> ring;
        basic_tlas_slots<Allocator> slots;
        allocation scratch{};
        VkDeviceSize scratch_size = 0; // bytes requested for scratch (what the size test compares against)
        VkDeviceSize scratch_alignment = 1;
        std::uint64_t max_instances = 0;
        bool has_recorded = false;
        std::uint64_t last_frame = 0;
        std::uint32_t last_slot = 0;
        tlas_previous_build previous{}; // what the next update would refit (valid once a build was recorded)
        bool force_rebuild = false;
        std::uint32_t cached_count = std::numeric_limits<std::uint32_t>::max();
        VkAccelerationStructureBuildSizesInfoKHR cached_sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        tlas_builder_stats stats{};
    };

    basic_tlas_builder() = default;

    // errc::invalid_argument when a frame_slot does not name one of this builder's slots.
    std::optional<error> bad_slot(const frame_slot& s, const char* what) const {
        if (s.index < s_.slots.size()) return std::nullopt;
        return make_error(errc::invalid_argument, std::string("tlas_builder::") + what + ": slot " +
                                                      std::to_string(s.index) + " of " + std::to_string(s_.slots.size()));
    }

    VkBuildAccelerationStructureFlagsKHR build_flags() const noexcept { return detail::tlas_build_flags(s_.info.options); }
    static VkAccelerationStructureGeometryKHR instance_geometry(VkDeviceAddress address) noexcept {
        return detail::tlas_instance_geometry(address);
    }
    VkAccelerationStructureBuildGeometryInfoKHR build_info(const VkAccelerationStructureGeometryKHR* g) const noexcept {
        return detail::tlas_build_info(s_.info.options, g);
    }
    VkAccelerationStructureBuildSizesInfoKHR query_sizes(std::uint32_t count) const {
        return detail::tlas_build_sizes(*s_.d, s_.info.options, count);
    }
    // Sizes depend only on the count (the flags are fixed): cache the last answer.
    VkAccelerationStructureBuildSizesInfoKHR sizes_for(std::uint32_t count) {
        if (count != s_.cached_count) {
            s_.cached_sizes = query_sizes(count);
            s_.cached_count = count;
        }
        return s_.cached_sizes;
    }

    void destroy_all() {
        if (s_.d == nullptr) return;
        s_.slots.release();
        s_.ring.release();
        if (s_.scratch) s_.alloc->free(s_.scratch);
        s_ = state{};
    }

    state s_{};
};

// The common case: rtas's own sub-allocator.
using tlas_builder = basic_tlas_builder<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_TLAS_BUILDER_HPP
