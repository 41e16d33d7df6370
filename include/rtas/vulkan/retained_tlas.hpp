#ifndef RTAS_VULKAN_RETAINED_TLAS_HPP
#define RTAS_VULKAN_RETAINED_TLAS_HPP

// The TLAS of a retained instance set (rtas/instance_set.hpp), recorded into the engine's command buffer: a frame
// costs what changed, not what exists.
//
// What it owns: the instance set; one persistent device-local instance buffer holding the set's whole record array
// (the TLAS is built from it), with frames_in_flight host-visible staging segments beside it (an instance ring in
// staged mode, rtas/vulkan/instance_ring.hpp); frames_in_flight TLAS ("rtas retained tlas <i>"); one scratch buffer;
// and the hole BLAS, one empty bottom-level structure (a triangle geometry with primitiveCount 0) whose address
// every hole record carries, so that removes, evictions and BLAS arrivals stay TLAS updates (rtas/instance_set.hpp
// says why: VUID-vkCmdBuildAccelerationStructuresKHR-primitiveCount-03769, -pInfos-03663, -03664). Everything grows
// geometrically (x growth_factor) and never shrinks; a grown-out object goes to the retire sink with the frame after
// whose completion nothing uses it. Steady frames allocate nothing and create no Vulkan object. Never submits, never
// waits.
//
// Per frame, record(cmd, slot, completed, retire) asks the set (collect) and follows its decision:
//   none:    nothing is recorded; the answer is the last built TLAS, which is exact. The frame counts as a reader of
//            that TLAS, so no later build overwrites it while this frame may still trace it.
//   update / rebuild: the changed records (all of them after a rebuild) are staged into the slot's segment and
//            flushed, then recorded:
//     [once]      the hole BLAS build (first frame, and again after an abandoned first frame), after an AS build ->
//                 AS build barrier (the shared scratch);
//     copy:       AS build -> transfer (execution dependency: earlier builds have read the device instance buffer),
//                 then one vkCmdCopyBuffer with one region per run of changed records: upload = 64 x changed bytes;
//     pre-build:  src = AS build | transfer, access AS write | transfer write; dst = AS build, access AS read | AS
//                 write | shader read (instances, the update source, BLAS built earlier, the shared scratch);
//     build:      into a TLAS no frame in flight reads (below), MODE_UPDATE from the last built TLAS when the set says
//                 update (same count, same slots: legal), else MODE_BUILD; primitiveCount = the set's slot count;
//     post-build: src = AS build, access AS write; dst = reader_stages, access AS read | shader read.
//
// Which TLAS a build writes. Each TLAS remembers the newest frame that built or bound it. A build takes the TLAS
// whose newest user has completed (`completed`, the frame contract's), free longest; an update then reads the last
// built TLAS as its source while frames in flight may still trace it (read-read, legal) and writes another one, so
// in-flight traces stay safe and frame N's build does not wait for frame N-1's shading. With at most
// frames_in_flight frames in flight (the frame contract enforces it) and one TLAS read per frame, one is always free;
// should none be (a caller that gives a stale `completed`), the build takes the slot's TLAS and reader_stages join
// the pre-build barrier's first scope (a GPU-side dependency on those readers) instead of racing them.
//
// Events the set must hear (the manager forwards them; a standalone user calls instances() itself): on_blas_ready
// (built, compacted, rebuilt: new address), on_blas_refit (refit in place), on_blas_gone (evicted, removed, failed,
// abandoned); see rtas/instance_set.hpp. A BLAS referenced by a ready instance must live until the frame that
// hears of its end has completed (retire it with that frame).
//
// Frames: a frame whose command buffer is dropped after record() calls abandon(frame): the next record() rebuilds
// and uploads every record. Call record() every frame that traces the retained TLAS, with increasing frames, all on
// one queue in frame order. Move-only; not thread-safe (one owner thread).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/owned_state.hpp"
#include "rtas/frame.hpp"
#include "rtas/instance_record.hpp"
#include "rtas/instance_set.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/hole_blas.hpp"
#include "rtas/vulkan/instance_ring.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_build_info.hpp"
#include "rtas/vulkan/tlas_record.hpp"
#include "rtas/vulkan/tlas_slots.hpp"
#include "rtas/vulkan/tlas_types.hpp"

namespace rtas::vk {

struct retained_tlas_create_info {
    // Frames the engine has in flight (>= 1): one staging segment and one TLAS per frame.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    // initial_instance_capacity, growth_factor, allow_update (false: every change is a full build), preference,
    // reader_stages and scratch_alignment as for the TLAS builder. Not read: instance_memory (always one persistent
    // device-local buffer) and rebuild_every (the set's update_policy decides).
    tlas_options options{};
    // The set's capacity and update policy; hole_address is the hole BLAS's, whatever is given here.
    instance_set_create_info instances{};
};

// What one record() did.
struct retained_frame {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE; // bind this for the frame's ray queries
    VkDeviceAddress address = 0;
    build_decision decision{};   // none: nothing recorded, tlas is the last built one
    bool updated = false;        // MODE_UPDATE recorded
    std::uint32_t count = 0;     // instances (slots) in the TLAS
    std::uint32_t regions = 0;   // vkCmdCopyBuffer regions
    std::size_t records = 0;     // records uploaded
    std::uint64_t bytes = 0;     // bytes uploaded: 64 x records
};

// Counters since create().
struct retained_tlas_stats {
    std::uint64_t frames = 0;            // record() calls that succeeded
    std::uint64_t skipped = 0;           // of which recorded nothing (decision none)
    std::uint64_t builds = 0;
    std::uint64_t updates = 0;
    std::uint64_t records_uploaded = 0;
    std::uint64_t bytes_uploaded = 0;
    std::uint64_t copy_regions = 0;
    std::uint64_t reader_waits = 0;      // builds whose TLAS had readers in flight (GPU-side dependency; 0 normally)
    std::uint32_t instance_reallocations = 0;
    std::uint32_t storage_reallocations = 0;
    std::uint32_t scratch_reallocations = 0;
};

// basic_retained_tlas<Allocator, MeshKey>: see the header comment. Allocator satisfies rtas::vk::allocator; it and
// the dispatch table must outlive this object. MeshKey: the instance set's mesh key.
template <allocator Allocator, class MeshKey = std::uint64_t>
class basic_retained_tlas {
public:
    using set_type = basic_instance_set<MeshKey>;

    // Validates the create-info; allocates the ring, scratch, the hole BLAS and one TLAS per frame. Records nothing
    // (the hole BLAS is built by the first record()). Errors: errc::invalid_argument, allocator or driver errors.
    static result<basic_retained_tlas> create(const dispatch& d, Allocator& alloc, const retained_tlas_create_info& info) {
        const tlas_options& o = info.options;
        if (auto bad = detail::check_tlas_create_info("retained_tlas", d, /*copies=*/true, info.frames_in_flight, o))
            return std::move(*bad);

        auto hole = detail::hole_blas::create(d, alloc, "retained_tlas hole BLAS", "rtas retained tlas hole blas");
        if (!hole) return std::move(hole).error();
        auto res = detail::tlas_resources<Allocator>::create(d, alloc, detail::query_tlas_device_limits(d, o),
                                                             info.frames_in_flight, o, instance_memory_mode::staged,
                                                             hole->scratch_size, "rtas retained tlas");
        if (!res) {
            hole->release(d, alloc);
            return std::move(res).error();
        }
        basic_retained_tlas t;
        state& s = *t.s_.operator->();
        s.res = std::move(*res);
        s.hole = *hole;
        s.info = info;
        s.last_use.assign(info.frames_in_flight, 0);

        instance_set_create_info si = info.instances;
        si.hole_address = s.hole.blas.address;
        s.set.emplace(si);
        return t;
    }

    // Move-only: the state moves whole (rtas/detail/owned_state.hpp); a moved-from object owns nothing. Move
    // assignment and destruction destroy what this one owns at once: the GPU must no longer use any of it (objects
    // already handed to a retire sink belong to the sink). Not noexcept: freeing gives memory back to the
    // allocator, which may allocate (block_allocator keeps a sorted free list).

    // The retained instances: add, move, remove by handle, and the mesh events (rtas/instance_set.hpp).
    set_type& instances() noexcept { return *s_->set; }
    const set_type& instances() const noexcept { return *s_->set; }

    // Records `slot.frame`'s TLAS as the header comment says. `slot` comes from a rtas::frame_contract (its segment's
    // last user has completed); `completed`: every frame <= it has completed (the contract's). Grown-out objects go
    // to `retire` with the frame. Errors, nothing recorded and the set unchanged: errc::invalid_argument (null cmd, a
    // frame not after the last one, a slot out of range), errc::capacity_exceeded (past maxInstanceCount), allocator
    // errors on growth. A flush error after the set was collected ends the frame (a second record() in it is
    // refused with errc::invalid_argument) and makes the next frame's record() a full rebuild.
    template <garbage_ring Sink>
    result<retained_frame> record(VkCommandBuffer cmd, const frame_slot& slot, std::uint64_t completed, Sink& retire) {
        RTAS_ASSERT(s_->res.d != nullptr, "retained_tlas: used after move");
        const std::uint64_t frame = slot.frame;
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "retained_tlas::record: null command buffer");
        if (auto bad = detail::check_frame_after("retained_tlas::record", s_->has_recorded, frame, s_->last_frame))
            return std::move(*bad);
        if (slot.index >= s_->res.slots.size())
            return make_error(errc::invalid_argument, "retained_tlas::record: slot " + std::to_string(slot.index) +
                                                          " of " + std::to_string(s_->res.slots.size()));
        set_type& set = *s_->set;
        const build_decision expected = set.next_decision();
        if (expected.action == build_action::none) {
            (void)set.collect(frame); // O(1): counts the skip
            s_->has_recorded = true;
            s_->last_frame = frame;
            s_->last_use[s_->last_built] = std::max(s_->last_use[s_->last_built], frame);
            ++s_->stats.frames;
            ++s_->stats.skipped;
            const detail::created_structure& t = s_->res.slots[s_->last_built].tlas;
            return retained_frame{t.handle, t.address, expected, false, set.slots(), 0, 0, 0};
        }

        // Allocate first, for the count the collect will build: the live instances for a rebuild (it compacts the
        // dead holes away, so a set that went past maxInstanceCount fits again once enough were removed), the
        // built slots for an update. Commit when all succeeded. Errors leave the set uncollected.
        constexpr std::size_t most = std::numeric_limits<std::uint32_t>::max();
        const std::uint32_t upper = expected.action == build_action::rebuild
                                        ? static_cast<std::uint32_t>(std::min(set.size(), most))
                                        : set.slots();
        if (auto bad = detail::check_instance_count("retained_tlas::record", upper, s_->res.limits.max_instances))
            return std::move(*bad);
        const std::uint32_t dst = pick_tlas(slot, completed);
        const bool readers_in_flight = s_->last_use[dst] > completed;
        const VkAccelerationStructureBuildSizesInfoKHR upper_sizes = s_->res.sizes.get(*s_->res.d, s_->info.options, upper);
        const VkDeviceSize scratch_needed = std::max({upper_sizes.buildScratchSize, upper_sizes.updateScratchSize,
                                                      s_->hole_built ? VkDeviceSize{0} : s_->hole.scratch_size});
        auto growth = detail::tlas_growth<Allocator>::allocate(s_->res, dst,
                                                               upper_sizes.accelerationStructureSize, scratch_needed,
                                                               scratch_needed, s_->info.options.growth_factor);
        if (!growth) return std::move(growth).error();
        auto grew = s_->res.ring.reserve(std::max<std::uint32_t>(upper, 1), s_->info.options.growth_factor, s_->res.limits.max_instances);
        if (!grew) {
            growth->drop(s_->res);
            return std::move(grew).error();
        }
        if (*grew) {
            // A new device buffer holds nothing yet: every record goes up with this frame's plan.
            set.request_full_upload();
            s_->stats.instance_reallocations = s_->res.ring.reallocations();
        }

        // Collect (cannot fail: the frame was checked) and stage.
        const upload_plan plan = *set.collect(frame);
        RTAS_ASSERT(plan.decision.action != build_action::none, "retained_tlas: the decision changed under record()");
        RTAS_ASSERT(plan.count <= upper && plan.records <= s_->res.ring.capacity(), "retained_tlas: plan exceeds the ring");
        std::span<instance_record> staging(static_cast<instance_record*>(s_->res.ring.segment_data(slot.index)), plan.records);
        (void)set.stage(staging);
        if (auto f = s_->res.ring.flush(slot.index, static_cast<std::uint32_t>(plan.records)); !f) {
            growth->drop(s_->res);
            set.request_rebuild(); // the device buffer never gets this plan's runs
            s_->has_recorded = true; // the set closed this frame: a second record() in it is refused, not re-collected
            s_->last_frame = frame;
            return std::move(f).error();
        }
        s_->regions.clear();
        VkDeviceSize src_offset = 0;
        for (const record_range& r : plan.ranges) {
            const VkDeviceSize bytes = VkDeviceSize{r.count} * instance_record_size;
            s_->regions.push_back(VkBufferCopy{src_offset, VkDeviceSize{r.first} * instance_record_size, bytes});
            src_offset += bytes;
        }

        // Commit. Everything retired here is last used no later than this frame's commands.
        growth->commit(s_->res, dst, retire, frame, s_->stats);
        s_->res.ring.retire_pending(retire, frame);

        // Record: the hole BLAS once, the copies, then the build, waiting for the copies (and for the readers of
        // the TLAS it writes when some may be in flight: header comment).
        if (!s_->hole_built) record_hole_build(cmd, frame);
        const bool update = plan.decision.action == build_action::update && s_->info.options.allow_update && s_->has_built;
        detail::tlas_build_call call;
        call.instances = s_->res.ring.record_copies(cmd, slot.index, s_->regions);
        call.source = s_->res.slots[s_->last_built].tlas.handle;
        call.destination = s_->res.slots[dst].tlas.handle;
        call.scratch = s_->res.scratch.buffer.address;
        call.count = plan.count;
        call.update = update;
        call.wait_stages = VK_PIPELINE_STAGE_TRANSFER_BIT |
                           (readers_in_flight ? s_->info.options.reader_stages : VkPipelineStageFlags{0});
        call.wait_access = VK_ACCESS_TRANSFER_WRITE_BIT;
        detail::record_tlas_build(*s_->res.d, cmd, s_->info.options, call);

        // Bookkeeping.
        s_->has_recorded = true;
        s_->has_built = true;
        s_->abandoned = false;
        s_->last_frame = frame;
        s_->recorded_frame = frame;
        s_->last_built = dst;
        s_->last_use[dst] = frame;
        ++s_->stats.frames;
        ++(update ? s_->stats.updates : s_->stats.builds);
        s_->stats.records_uploaded += plan.records;
        s_->stats.bytes_uploaded += plan.bytes;
        s_->stats.copy_regions += s_->regions.size();
        s_->stats.reader_waits += readers_in_flight;
        const detail::created_structure& t = s_->res.slots[dst].tlas;
        return retained_frame{t.handle, t.address, plan.decision, update, plan.count,
                              static_cast<std::uint32_t>(s_->regions.size()), plan.records, plan.bytes};
    }

    // `frame`'s command buffer will never be submitted: if record() recorded into it, the next record() rebuilds
    // and uploads every record (the device buffer never got its runs, its TLAS was never built), and builds the hole
    // BLAS again if this frame built it. A frame that recorded nothing (decision none) changes nothing.
    void abandon(std::uint64_t frame) noexcept {
        if (s_->set && s_->has_built && s_->recorded_frame == frame) {
            s_->set->abandon();
            s_->abandoned = true;
            if (s_->hole_frame == frame) s_->hole_built = false;
        }
    }

    // The last built TLAS: VK_NULL_HANDLE before the first build, and after abandon() of the frame that recorded
    // it until the next record() (that build never ran).
    VkAccelerationStructureKHR tlas() const noexcept {
        return s_->has_built && !s_->abandoned ? s_->res.slots[s_->last_built].tlas.handle : VK_NULL_HANDLE;
    }
    VkDeviceAddress hole_address() const noexcept { return s_->hole.blas.address; }
    // The newest frame that built or bound TLAS i.
    std::uint64_t last_use(std::uint32_t i) const noexcept { return i < s_->last_use.size() ? s_->last_use[i] : 0; }
    std::uint32_t instance_capacity() const noexcept { return s_->res.ring.capacity(); }
    const retained_tlas_stats& stats() const noexcept { return s_->stats; }
    const retained_tlas_create_info& create_info() const noexcept { return s_->info; }

private:
    struct state {
        // The ring (staging segments + the persistent device buffer), frames_in_flight TLAS, scratch, limits.
        detail::tlas_resources<Allocator> res;
        retained_tlas_create_info info{};
        std::optional<set_type> set;
        std::vector<std::uint64_t> last_use;          // per TLAS: the newest frame that built or bound it
        detail::hole_blas hole{};
        bool hole_built = false;
        std::uint64_t hole_frame = 0;                 // the frame whose commands built it
        bool has_recorded = false;
        bool has_built = false;
        bool abandoned = false;                       // the last recorded build's frame was abandoned
        std::uint64_t last_frame = 0;
        std::uint64_t recorded_frame = 0;             // the last frame that recorded commands
        std::uint32_t last_built = 0;                 // the TLAS of the last build
        std::vector<VkBufferCopy> regions;            // this frame's copy regions (capacity kept)
        retained_tlas_stats stats{};
    };

    basic_retained_tlas() = default;

    // The TLAS this build writes: the one whose newest user completed longest ago; the slot's own when none has.
    std::uint32_t pick_tlas(const frame_slot& slot, std::uint64_t completed) const noexcept {
        std::uint32_t best = std::numeric_limits<std::uint32_t>::max();
        for (std::uint32_t i = 0; i < s_->last_use.size(); ++i)
            if (s_->last_use[i] <= completed && (best == std::numeric_limits<std::uint32_t>::max() ||
                                                s_->last_use[i] < s_->last_use[best]))
                best = i;
        return best != std::numeric_limits<std::uint32_t>::max() ? best : slot.index;
    }

    // The hole BLAS build; its vertex address is the device instance buffer (a valid build input).
    void record_hole_build(VkCommandBuffer cmd, std::uint64_t frame) {
        s_->hole.record_build(*s_->res.d, cmd, s_->res.ring.device_address(), s_->res.scratch.buffer.address);
        s_->hole_built = true;
        s_->hole_frame = frame;
    }

    struct release_state {
        void operator()(state& s) const {
            if (s.res.d == nullptr) return;
            s.hole.release(*s.res.d, *s.res.alloc);
            s.res.release();
        }
    };
    rtas::detail::owned_state<state, release_state> s_;
};

// The common case: rtas's own sub-allocator, meshes named by their 64-bit key.
using retained_tlas = basic_retained_tlas<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_RETAINED_TLAS_HPP
