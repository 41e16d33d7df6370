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
// (rtas/vulkan/instance_ring.hpp), the per-frame TLAS (rtas/vulkan/tlas_slots.hpp), the growth, barriers and build
// call shared with the retained TLAS (rtas/vulkan/tlas_record.hpp), the update rule (rtas/tlas_update.hpp). This
// header is the one to include.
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
#include "rtas/detail/owned_state.hpp"
#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/tlas_update.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/instance_ring.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_build_info.hpp"
#include "rtas/vulkan/tlas_record.hpp"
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
        if (auto bad = detail::check_tlas_create_info("tlas_builder", d, /*copies=*/false, info.frames_in_flight, o))
            return std::move(*bad);

        const detail::tlas_device_limits limits = detail::query_tlas_device_limits(d, o);
        if (o.initial_instance_capacity > limits.max_instances)
            return make_error(errc::capacity_exceeded, "tlas_builder: initial_instance_capacity exceeds maxInstanceCount");
        auto res = detail::tlas_resources<Allocator>::create(d, alloc, limits, info.frames_in_flight, o, o.instance_memory,
                                                             0, "rtas tlas slot");
        if (!res) return std::move(res).error();
        basic_tlas_builder b;
        state& s = *b.s_.operator->();
        s.res = std::move(*res);
        s.info = info;
        s.stats.instance_capacity = s.res.ring.capacity();
        s.stats.scratch_size = s.res.scratch.size;
        return b;
    }

    // Move-only: the state moves whole (rtas/detail/owned_state.hpp); a moved-from object owns nothing. Move
    // assignment and destruction destroy what this one owns at once: the GPU must no longer use any of it (objects
    // already handed to a retire sink belong to the sink). Not noexcept: freeing gives memory back to the
    // allocator, which may allocate (block_allocator keeps a sorted free list).

    // The instance records of `frame`: a view of at least `count` records in that frame's ring segment. Grows the
    // ring (x growth_factor until it fits) when count exceeds the capacity; the old ring is handed to the retire
    // sink of the next record(). Errors, state unchanged: errc::invalid_argument for a frame older than or equal to
    // the last recorded one, or a slot index out of range; errc::capacity_exceeded past maxInstanceCount;
    // allocator errors. `slot` comes from a rtas::frame_contract (checked); the frame overload uses
    // rtas::unchecked_slot(frame, frames_in_flight).
    result<instance_view> instances(std::uint64_t frame, std::uint32_t count) {
        return instances(unchecked_slot(frame, s_->info.frames_in_flight), count);
    }
    result<instance_view> instances(const frame_slot& slot_info, std::uint32_t count) {
        RTAS_ASSERT(s_->res.d != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (auto bad = bad_slot(slot_info, "instances")) return std::move(*bad);
        if (auto bad = detail::check_frame_after("tlas_builder::instances", s_->has_recorded, frame, s_->last_frame))
            return std::move(*bad);
        if (auto bad = detail::check_instance_count("tlas_builder::instances", count, s_->res.limits.max_instances))
            return std::move(*bad);
        auto grew = s_->res.ring.reserve(count, s_->info.options.growth_factor, s_->res.limits.max_instances);
        if (!grew) return std::move(grew).error();
        if (*grew) {
            s_->stats.instance_reallocations = s_->res.ring.reallocations();
            s_->stats.instance_capacity = s_->res.ring.capacity();
        }
        tlas_slot& sl = s_->res.slots[slot_info.index];
        sl.prepared_frame = frame;
        sl.prepared_count = count;
        sl.prepared = true;
        instance_view v;
        v.data = s_->res.ring.segment_data(slot_info.index);
        v.capacity = s_->res.ring.capacity();
        v.count = count;
        v.address = s_->res.ring.segment_address(slot_info.index);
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
        return record(cmd, unchecked_slot(frame, s_->info.frames_in_flight), count, order_key, retire);
    }
    template <garbage_ring Sink>
    result<tlas_frame> record(VkCommandBuffer cmd, const frame_slot& slot_info, std::uint32_t count,
                              std::uint64_t order_key, Sink& retire) {
        RTAS_ASSERT(s_->res.d != nullptr, "tlas_builder: used after move");
        const std::uint64_t frame = slot_info.frame;
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "tlas_builder::record: null command buffer");
        if (auto bad = detail::check_frame_after("tlas_builder::record", s_->has_recorded, frame, s_->last_frame))
            return std::move(*bad);
        if (auto bad = bad_slot(slot_info, "record")) return std::move(*bad);
        const std::uint32_t si = slot_info.index;
        tlas_slot& sl = s_->res.slots[si];
        if (!sl.prepared || sl.prepared_frame != frame)
            return make_error(errc::invalid_argument, "tlas_builder::record: call instances(" + std::to_string(frame) +
                                                          ", count) before record() for that frame");
        if (count > sl.prepared_count)
            return make_error(errc::capacity_exceeded, "tlas_builder::record: count " + std::to_string(count) +
                                                           " exceeds the " + std::to_string(sl.prepared_count) +
                                                           " instances asked of instances()");

        const VkAccelerationStructureBuildSizesInfoKHR sizes = s_->res.sizes.get(*s_->res.d, s_->info.options, count);
        const tlas_next_build next{{count, order_key, build_flags()}, s_->info.options.rebuild_every, s_->force_rebuild};
        const bool update = can_update(s_->previous, next);

        // Growth: allocate first, commit only when everything succeeded (errors leave the state unchanged). A
        // scratch that grows covers both modes.
        auto growth = detail::tlas_growth<Allocator>::allocate(
            s_->res, si, sizes.accelerationStructureSize,
            update ? sizes.updateScratchSize : sizes.buildScratchSize,
            std::max(sizes.buildScratchSize, sizes.updateScratchSize), s_->info.options.growth_factor);
        if (!growth) return std::move(growth).error();
        // The records the host wrote become visible to the device (a no-op for coherent memory).
        if (auto f = s_->res.ring.flush(si, count); !f) {
            growth->drop(s_->res);
            return std::move(f).error();
        }

        // Commit. Everything retired here is last used no later than this frame's commands.
        VkAccelerationStructureKHR src = VK_NULL_HANDLE;
        if (update) src = s_->res.slots[s_->last_slot].tlas.handle; // may be this slot's old TLAS (frames skipped): kept alive below
        growth->commit(s_->res, si, retire, frame, s_->stats);
        s_->stats.scratch_size = s_->res.scratch.size;
        s_->res.ring.retire_pending(retire, frame);

        // Record. Readers of the slot's previous frame wait only when its completion is not known (header comment).
        const bool staged = s_->res.ring.staged();
        detail::tlas_build_call call;
        call.instances = s_->res.ring.record_upload(cmd, si, count);
        call.source = src;
        call.destination = sl.tlas.handle;
        call.scratch = s_->res.scratch.buffer.address;
        call.count = count;
        call.update = update;
        call.wait_stages = (staged ? VkPipelineStageFlags{VK_PIPELINE_STAGE_TRANSFER_BIT} : VkPipelineStageFlags{0}) |
                           (slot_info.previous_complete ? VkPipelineStageFlags{0} : s_->info.options.reader_stages);
        call.wait_access = staged ? VkAccessFlags{VK_ACCESS_TRANSFER_WRITE_BIT} : VkAccessFlags{0};
        detail::record_tlas_build(*s_->res.d, cmd, s_->info.options, call);

        // Bookkeeping.
        sl.prepared = false;
        sl.recorded_frame = frame;
        s_->has_recorded = true;
        s_->last_frame = frame;
        s_->last_slot = si;
        s_->previous = after_build(s_->previous, next, update);
        s_->force_rebuild = false;
        ++(update ? s_->stats.updates : s_->stats.builds);
        return tlas_frame{sl.tlas.handle, sl.tlas.address, update, count};
    }

    // The next record() does a full build, whatever else holds (e.g. after large motion degraded the refit).
    void request_rebuild() noexcept { s_->force_rebuild = true; }

    // `frame` was recorded (or prepared) but its command buffer will never be submitted: the next record() does a
    // full build (an update would read this frame's never-built TLAS as its source) and the slot's prepared records
    // are forgotten. What record() retired stays retired with `frame` (nothing of it is in use). Frame numbers must
    // still increase afterwards.
    void abandon(std::uint64_t frame) noexcept {
        for (auto& sl : s_->res.slots)
            if (sl.prepared && sl.prepared_frame == frame) sl.prepared = false;
        if (s_->has_recorded && s_->last_frame == frame) s_->force_rebuild = true;
    }

    // The TLAS of the slot `frame` recorded into or prepared (else of its unchecked slot frame % frames_in_flight),
    // as it stands (VK_NULL_HANDLE after a move). Its contents are frame's only after record(frame).
    VkAccelerationStructureKHR tlas(std::uint64_t frame) const noexcept {
        return s_->res.slots.empty() ? VK_NULL_HANDLE : s_->res.slots[s_->res.slots.slot_of(frame)].tlas.handle;
    }
    // The size frame's TLAS was created with (what the reuse test compares against).
    VkDeviceSize tlas_created_size(std::uint64_t frame) const noexcept {
        return s_->res.slots.empty() ? 0 : s_->res.slots[s_->res.slots.slot_of(frame)].tlas.size;
    }
    // Records each frame's instance segment holds.
    std::uint32_t instance_capacity() const noexcept { return s_->res.ring.capacity(); }
    const tlas_builder_stats& stats() const noexcept { return s_->stats; }
    const tlas_builder_create_info& create_info() const noexcept { return s_->info; }

private:
    static_assert(tlas_allow_update_flag == VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR,
                  "rtas::tlas_allow_update_flag must spell VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR");

    // Everything the builder owns, moved whole (a member added here moves with the rest).
    struct state {
        detail::tlas_resources<Allocator> res; // ring, slots, scratch, limits, sizes
        tlas_builder_create_info info{};
        bool has_recorded = false;
        std::uint64_t last_frame = 0;
        std::uint32_t last_slot = 0;
        tlas_previous_build previous{}; // what the next update would refit (valid once a build was recorded)
        bool force_rebuild = false;
        tlas_builder_stats stats{};
    };

    basic_tlas_builder() = default;

    // errc::invalid_argument when a frame_slot does not name one of this builder's slots.
    std::optional<error> bad_slot(const frame_slot& s, const char* what) const {
        if (s.index < s_->res.slots.size()) return std::nullopt;
        return make_error(errc::invalid_argument, std::string("tlas_builder::") + what + ": slot " +
                                                      std::to_string(s.index) + " of " + std::to_string(s_->res.slots.size()));
    }

    VkBuildAccelerationStructureFlagsKHR build_flags() const noexcept { return detail::tlas_build_flags(s_->info.options); }

    struct release_state {
        void operator()(state& s) const {
            s.res.release();
        }
    };
    rtas::detail::owned_state<state, release_state> s_;
};

// The common case: rtas's own sub-allocator.
using tlas_builder = basic_tlas_builder<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_TLAS_BUILDER_HPP
