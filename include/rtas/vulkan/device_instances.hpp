#ifndef RTAS_VULKAN_DEVICE_INSTANCES_HPP
#define RTAS_VULKAN_DEVICE_INSTANCES_HPP

// The device path: the engine's own compute shader writes the TLAS instances (shaders/rtas/instances.glsl), and
// rtas keeps it as safe as the CPU path. It owns
//   the device BLAS table   one persistent device-local buffer of rtas::blas_table_entry, the device copy of a
//                           rtas::blas_table (rtas/blas_table.hpp: the BLAS cache keeps it in step), with
//                           frames_in_flight host-visible staging segments beside it;
//   feedback                per frame slot, a device-local rtas_feedback (counters, request list, dedup bitmap) the
//                           shader writes, and a host-visible readback copy of its counters and requests;
//   instances (optional)    per frame slot, a device-local instance buffer the shader may write into;
//   the TLAS                one per frame in flight and one scratch buffer (rtas/vulkan/tlas_record.hpp: the same
//                           resources, growth, barriers and build call as the other TLAS paths);
//   the hole BLAS           (rtas/vulkan/hole_blas.hpp) that unhittable instances reference.
// Everything grows geometrically and never shrinks; a grown-out buffer goes to the retire sink with the frame (the
// frames before it, which used it, complete before it does). Never submits, never waits.
//
// Per frame, on one queue in frame order (the manager's record_blas_table / device_instance_buffer /
// build_tlas_device call these):
//   record_table(cmd, slot, table, retire)   after the BLAS work of the frame (pump), before the engine's pass:
//     [growth]   a table larger than the device buffer: a new buffer (and staging, feedback) is allocated first,
//                committed after, and gets every entry (a full upload);
//     [once]     the hole BLAS build (first frame, again after an abandoned first frame);
//     [new table] the entries past the mirror's zeroed (vkCmdFillBuffer, disjoint from the copies): free entries,
//                never recycled memory, whatever index a shader reads below table_capacity;
//     barrier    src = writer_stages | AS build | transfer, access the writers' writes | transfer write -> dst = transfer,
//                access transfer write: earlier frames' shaders read the table and wrote the feedback segment
//                (WAR, WAW), earlier builds read this slot's instance buffer (WAR, carried on by the next barrier's
//                chain), earlier copies wrote the table (WAW);
//     copy       one vkCmdCopyBuffer, one region per run of changed entries (16 bytes each) into the table;
//     fill       vkCmdFillBuffer(0) of this slot's feedback segment (counters, requests, bitmap);
//     barrier    src = transfer, access transfer write -> dst = writer_stages, access shader read | shader write:
//                the engine's pass reads the table and runs atomics on the feedback.
//     Answers the device_frame_view the shader gets.
//   instance_buffer(slot, count, retire)     (optional) this slot's instance buffer, >= count records, 16-byte
//     aligned (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715), STORAGE_BUFFER | AS build input | device address
//   ... the engine's pass writes `count` records (an upper bound: the tail past its real count is
//       rtas_unhittable_instance) ...
//   build(cmd, slot, in, retire)
//     pre-build  src = AS build | writer_stages, access AS write | shader write -> dst = AS build, access AS read |
//                AS write | shader read: the build reads the instances the pass wrote as SHADER_READ at the AS build
//                stage (the spec's access for instance data), the update source, the shared scratch, the hole BLAS;
//     build      MODE_BUILD by default; MODE_UPDATE only with in.may_update, options.allow_update, the same count
//                as the last build, no table entry uploaded since it (the source TLAS may name a BLAS freed since:
//                an update reads its source) and fewer than rebuild_every updates chained (the instances' meaning may change
//                every frame in a culled list: an update over a reordered list traces slowly, never wrongly);
//     post-build src = AS build, access AS write -> dst = reader_stages, access AS read | shader read;
//     feedback   src = writer_stages, access shader write -> dst = transfer, access transfer read; copy of the
//                counters and requests to this slot's readback; src = transfer, access transfer write -> dst = host,
//                access host read (read at a later frame, once this one has completed: read_feedback).
//   read_feedback(completed)   at a later frame: the newest completed frame's feedback, never waiting.
//
// Lifetime (why a READY address is safe for this frame's TLAS): a BLAS freed (removed, evicted, replaced by its
// compacted copy, rebuilt into new storage) in frame N is retired with frame N, so it is destroyed only once frame N
// has completed; frame N's record_table rewrites its entry before frame N's pass, so frame N and later never see its
// address; frames before N, which may have named it, complete before frame N does. The table must therefore be
// recorded in every frame whose pass resolves handles, after that frame's removals and pump.
//
// Frames: abandon(frame) for a frame whose command buffer is dropped: its copies never ran (the table's runs are
// collected again: the caller calls blas_table::abandon), its feedback is never read, the next build is a full
// build. Move-only; not thread-safe (one owner thread).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/blas_table.hpp"
#include "rtas/config.hpp"
#include "rtas/detail/align.hpp"
#include "rtas/detail/owned_state.hpp"
#include "rtas/frame.hpp"
#include "rtas/handle.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/hole_blas.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_build_info.hpp"
#include "rtas/vulkan/tlas_record.hpp"
#include "rtas/vulkan/tlas_types.hpp"

namespace rtas::vk {

namespace detail {
// The writer stages rtas can give a memory dependency: shader stages (shader reads and writes) and transfers (an
// engine that fills the instance buffer with copies). Any other stage is refused at create: it would get none.
inline constexpr VkPipelineStageFlags writer_shader_stages =
    VK_PIPELINE_STAGE_VERTEX_SHADER_BIT | VK_PIPELINE_STAGE_TESSELLATION_CONTROL_SHADER_BIT |
    VK_PIPELINE_STAGE_TESSELLATION_EVALUATION_SHADER_BIT | VK_PIPELINE_STAGE_GEOMETRY_SHADER_BIT |
    VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT | VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT |
    VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR | VK_PIPELINE_STAGE_TASK_SHADER_BIT_EXT |
    VK_PIPELINE_STAGE_MESH_SHADER_BIT_EXT | VK_PIPELINE_STAGE_ALL_GRAPHICS_BIT | VK_PIPELINE_STAGE_ALL_COMMANDS_BIT;
inline constexpr VkPipelineStageFlags writer_transfer_stages =
    VK_PIPELINE_STAGE_TRANSFER_BIT | VK_PIPELINE_STAGE_ALL_COMMANDS_BIT;
inline constexpr VkPipelineStageFlags known_writer_stages = writer_shader_stages | writer_transfer_stages;

// The access types the engine's writer stages perform on the table, the feedback and the instances: shader reads
// and writes for its shader stages, transfer reads and writes for its transfer stages. Only bits some stage of the
// mask supports (VUID-vkCmdPipelineBarrier-srcAccessMask-02815, -dstAccessMask-02816).
constexpr VkAccessFlags writer_access(VkPipelineStageFlags stages, bool reads) noexcept {
    VkAccessFlags a = 0;
    if ((stages & writer_shader_stages) != 0)
        a |= VkAccessFlags{VK_ACCESS_SHADER_WRITE_BIT} | (reads ? VkAccessFlags{VK_ACCESS_SHADER_READ_BIT} : VkAccessFlags{0});
    if ((stages & writer_transfer_stages) != 0)
        a |= VkAccessFlags{VK_ACCESS_TRANSFER_WRITE_BIT} | (reads ? VkAccessFlags{VK_ACCESS_TRANSFER_READ_BIT} : VkAccessFlags{0});
    return a;
}
// rtas's instance buffers: 256-byte aligned ranges (the largest minStorageBufferOffsetAlignment the spec allows), so
// a frame's range can be bound as a storage buffer on any device; a slot's capacity is a multiple of 4 records.
inline constexpr VkDeviceSize device_instance_range_alignment = 256;
constexpr std::uint32_t round_up_records(std::uint32_t n) noexcept { return n > 0xFFFFFFFCu ? 0xFFFFFFFCu : (n + 3u) & ~3u; }
} // namespace detail

// What the engine's shader gets for one frame: shaders/rtas/instances.glsl's rtas_frame_view (push constant or
// uniform). 40 bytes, 8-aligned.
struct device_frame_view {
    VkDeviceAddress table = 0;          // rtas_blas_entry[table_capacity]
    VkDeviceAddress feedback = 0;       // this frame's rtas_feedback
    VkDeviceAddress hole = 0;           // the hole BLAS: what unhittable instances reference
    std::uint32_t table_capacity = 0;   // entries in the table (a handle index >= this is stale)
    std::uint32_t request_capacity = 0; // entries the request list holds
    std::uint32_t frame_lo = 0;         // low 32 bits of the frame number
    std::uint32_t pad = 0;
};
static_assert(sizeof(device_frame_view) == 40 && offsetof(device_frame_view, table_capacity) == 24 &&
                  offsetof(device_frame_view, frame_lo) == 32,
              "rtas::vk::device_frame_view must match rtas_frame_view in shaders/rtas/instances.glsl (40 bytes)");

// The build's input: the instance records the engine's pass wrote.
struct device_instances_input {
    // Device address of `count` VkAccelerationStructureInstanceKHR records, 16-byte aligned
    // (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715), in a buffer with
    // ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY usage. 0: this frame's rtas-owned buffer (instance_buffer).
    VkDeviceAddress address = 0;
    // Records (>= 1): an upper bound on what the pass writes; every record below it must be written (the tail
    // past the pass's real count as rtas_unhittable_instance). At most the device's maxInstanceCount.
    std::uint32_t count = 0;
    // The records name the same instances in the same order as the last build's (only transforms moved): allows
    // an update when the options allow one.
    bool may_update = false;
};

// This frame's rtas-owned instance buffer (instance_buffer): a range of a device-local VkBuffer with
// STORAGE_BUFFER | TRANSFER_DST | ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY | SHADER_DEVICE_ADDRESS usage. The
// engine's pass writes it through `address` (rtas_store_instance), binds {buffer, offset, size} as a storage
// buffer (the offset is 256-byte aligned, the spec's largest minStorageBufferOffsetAlignment; a range past the
// device's maxStorageBufferRange, at least 2^27 bytes = 2M records, must be bound in parts or written through the
// address), or fills it with transfers (then writer_stages must include VK_PIPELINE_STAGE_TRANSFER_BIT). One range
// per frame: asked again in the same frame it answers the same range, and refuses a count it would have to grow
// for. Valid for this frame only: a later frame's call may grow it (the old buffer is retired with that frame).
struct device_instance_range {
    VkBuffer buffer = VK_NULL_HANDLE;
    VkDeviceSize offset = 0;          // of the first record in `buffer`
    VkDeviceSize size = 0;            // bytes: 64 x capacity
    VkDeviceAddress address = 0;      // of the first record, 256-byte aligned (16 needed: VUID-...-pInfos-03715)
    std::uint32_t capacity = 0;       // records (>= the count asked for; a multiple of 4)
};

// A frame's feedback, as the host reads it once that frame has completed.
struct device_feedback {
    std::uint64_t frame = 0;            // the frame whose pass wrote it; 0: none read yet
    std::uint32_t not_ready = 0;        // resolves of a live handle whose BLAS is pending
    std::uint32_t stale = 0;            // resolves of a stale handle (freed slot, old generation, index out of range)
    std::uint32_t failed = 0;           // resolves of a live handle whose build was given up on
    std::uint32_t request_count = 0;    // pending handles the pass asked for (may exceed the list)
    bool overflowed = false;            // request_count > request_capacity: requested holds the first ones only
    std::vector<blas_handle> requested; // the pending handles asked for, each once (as they were in that frame)
};

struct device_instances_create_info {
    // Frames the engine has in flight (>= 1): one staging segment, feedback, instance buffer and TLAS per frame.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    // initial_instance_capacity (rtas's instance buffers), growth_factor, allow_update, rebuild_every, preference,
    // reader_stages and scratch_alignment as for the TLAS builder; instance_memory is not read.
    tlas_options options{.allow_update = false};
    // Entries of the request list per frame (1 to 2^24).
    std::uint32_t request_capacity = 1024;
    // Table entries the device buffer holds before the first growth (the table's own capacity decides after).
    std::uint32_t initial_table_capacity = 256;
    // Stages of the engine's pass that resolves handles and writes instances (a compute pass by default): both
    // sides of the table and feedback barriers, and the pre-build barrier's source. Add
    // VK_PIPELINE_STAGE_TRANSFER_BIT when the engine fills the instance buffer with copies; the barriers then
    // carry transfer access too (detail::writer_access).
    VkPipelineStageFlags writer_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
};

// What one build() recorded.
struct device_tlas_frame {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE; // bind this for the frame's ray queries
    VkDeviceAddress address = 0;
    bool updated = false;                             // MODE_UPDATE
    std::uint32_t count = 0;                          // instances (the bound)
};

// Counters since create().
struct device_instances_stats {
    std::uint64_t tables = 0;                 // record_table calls that succeeded
    std::uint64_t entries_uploaded = 0;
    std::uint64_t copy_regions = 0;
    std::uint64_t builds = 0;
    std::uint64_t updates = 0;
    std::uint64_t feedback_reads = 0;         // frames whose feedback was read
    std::uint32_t table_reallocations = 0;    // table growths (each a full upload)
    std::uint32_t instance_reallocations = 0; // rtas-owned instance buffer growths
    std::uint32_t storage_reallocations = 0;  // TLAS storage growths
    std::uint32_t scratch_reallocations = 0;
    std::uint32_t table_capacity = 0;         // entries the device table holds
    std::uint32_t instance_capacity = 0;      // records per rtas-owned instance buffer
};

// basic_device_instances<Allocator>: see the header comment. Allocator satisfies rtas::vk::allocator; it and the
// dispatch table must outlive this object.
template <allocator Allocator>
class basic_device_instances {
public:
    // Bytes of one slot's counters and request list: 16 bytes of counters, 8 per request (what the readback gets).
    static constexpr VkDeviceSize counters_and_requests_bytes(std::uint32_t request_capacity) noexcept {
        return 16 + VkDeviceSize{8} * request_capacity;
    }
    // Bytes of one slot's feedback: the counters and requests, then 4 per 32 table entries (the dedup bitmap).
    static constexpr VkDeviceSize feedback_bytes(std::uint32_t request_capacity, std::uint32_t table_capacity) noexcept {
        return counters_and_requests_bytes(request_capacity) + VkDeviceSize{4} * ((VkDeviceSize{table_capacity} + 31) / 32);
    }

    // Validates the create-info; allocates the table (initial_table_capacity entries), staging, feedback,
    // readback, the hole BLAS, the scratch and one TLAS per frame. Records nothing. Errors: errc::invalid_argument,
    // allocator or driver errors; nothing is left allocated.
    static result<basic_device_instances> create(const dispatch& d, Allocator& alloc,
                                                 const device_instances_create_info& info) {
        const tlas_options& o = info.options;
        if (auto bad = detail::check_tlas_create_info("device_instances", d, /*copies=*/true, info.frames_in_flight, o))
            return std::move(*bad);
        if (d.CmdFillBuffer == nullptr)
            return make_error(errc::invalid_argument, "device_instances: the dispatch table has no vkCmdFillBuffer");
        // The shader addresses the bitmap past the list in 32-bit arithmetic: keep the list below 2^24 entries.
        if (info.request_capacity == 0 || info.request_capacity > (1u << 24))
            return make_error(errc::invalid_argument, "device_instances: request_capacity must be in [1, 2^24], got " +
                                                          std::to_string(info.request_capacity));
        if (info.writer_stages == 0)
            return make_error(errc::invalid_argument, "device_instances: writer_stages must name at least one stage");
        if ((info.writer_stages & ~detail::known_writer_stages) != 0)
            return make_error(errc::invalid_argument, "device_instances: writer_stages may name shader stages and "
                                                      "VK_PIPELINE_STAGE_TRANSFER_BIT only (got " +
                                                          std::to_string(info.writer_stages) + ")");

        basic_device_instances t;
        state& s = *t.s_.operator->();
        s.d = &d;
        s.alloc = &alloc;
        s.info = info;
        auto hole = detail::hole_blas::create(d, alloc, "device_instances hole BLAS", "rtas device instances hole blas");
        if (!hole) return std::move(hole).error();
        s.hole = *hole;
        // The TLAS paths' shared resources, without an instance ring (the engine's pass writes the instances).
        s.res.d = &d;
        s.res.alloc = &alloc;
        s.res.limits = detail::query_tlas_device_limits(d, o);
        const auto sizes = s.res.sizes.get(d, o, o.initial_instance_capacity);
        auto sc = detail::tlas_scratch::allocate(
            alloc, std::max({sizes.buildScratchSize, sizes.updateScratchSize, s.hole.scratch_size}), s.res.limits.scratch_alignment);
        if (!sc) return std::move(sc).error();
        s.res.scratch = *sc;
        auto slots = basic_tlas_slots<Allocator>::create(d, alloc, info.frames_in_flight, sizes.accelerationStructureSize,
                                                         "rtas device tlas");
        if (!slots) return std::move(slots).error();
        s.res.slots = std::move(*slots);

        auto tb = allocate_table(s, std::max<std::uint32_t>(info.initial_table_capacity, 1));
        if (!tb) return std::move(tb).error();
        s.table = *tb;
        auto rb = alloc.allocate({VkDeviceSize{info.frames_in_flight} * readback_bytes(info), 8, memory_kind::readback});
        if (!rb) return about(std::move(rb).error(), "feedback readback", info.frames_in_flight, "frames");
        s.readback = *rb;
        if (s.readback.mapped == nullptr)
            return make_error(errc::invalid_argument, "device_instances: the allocator's readback memory is not mapped");
        const std::uint32_t initial_records = detail::round_up_records(o.initial_instance_capacity);
        auto ib = allocate_instances(s, initial_records);
        if (!ib) return std::move(ib).error();
        s.instances = *ib;
        s.instance_capacity = initial_records;
        s.slot_frames.assign(info.frames_in_flight, slot_frame{});
        s.full_upload = true; // a new table holds nothing yet
        s.table_clear_pending = true;
        name(s);
        return t;
    }

    // Records this frame's table copies and feedback clear (header comment) and answers the shader's view. `slot`
    // comes from a rtas::frame_contract; `table` is the BLAS cache's mirror (blas_cache::device_table()); grown-out
    // buffers go to `retire` with the frame. Errors, nothing recorded and the table not collected:
    // errc::invalid_argument (null cmd, a frame not after the last one, a slot out of range), errc::capacity_exceeded
    // (a table past 2^32 entries), allocator errors on growth.
    template <garbage_ring Sink>
    result<device_frame_view> record_table(VkCommandBuffer cmd, const frame_slot& slot, blas_table& table, Sink& retire) {
        RTAS_ASSERT(s_->d != nullptr, "device_instances: used after move");
        state& s = *s_.operator->();
        const std::uint64_t frame = slot.frame;
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "device_instances::record_table: null command buffer");
        if (auto bad = detail::check_frame_after("device_instances::record_table", s.has_table_frame, frame, s.table_frame))
            return std::move(*bad);
        if (slot.index >= s.slot_frames.size())
            return make_error(errc::invalid_argument, "device_instances::record_table: slot " + std::to_string(slot.index) +
                                                          " of " + std::to_string(s.slot_frames.size()));

        // Growth: allocate first, commit when everything succeeded.
        if (table.capacity() > s.table.capacity) {
            const VkDeviceSize want = detail::grown(s.table.capacity, table.capacity(), s.info.options.growth_factor);
            if (want > std::numeric_limits<std::uint32_t>::max())
                return make_error(errc::capacity_exceeded, "device_instances: table capacity overflow");
            auto tb = allocate_table(s, static_cast<std::uint32_t>(want));
            if (!tb) return std::move(tb).error();
            for (const allocation& a : {s.table.device, s.table.staging, s.table.feedback})
                detail::retire_to(retire, garbage{VK_NULL_HANDLE, a, VK_NULL_HANDLE}, frame);
            s.table = *tb;
            s.full_upload = true;
            s.table_clear_pending = true;
            ++s.stats.table_reallocations;
            name(s);
        }
        if (s.full_upload) table.request_full_upload();

        // Collect (cannot fail) and stage into this slot's segment.
        const blas_table_upload plan = table.collect();
        std::span<blas_table_entry> staging(reinterpret_cast<blas_table_entry*>(static_cast<std::byte*>(s.table.staging.mapped) +
                                                                               staging_offset(s, slot.index)),
                                            plan.entries);
        (void)table.stage(staging);
        if (plan.entries != 0)
            if (auto f = s.alloc->flush(s.table.staging, staging_offset(s, slot.index), VkDeviceSize{plan.entries} * 16); !f) {
                table.abandon(); // the device table never gets these runs
                return std::move(f).error();
            }
        if (plan.entries != 0) s.table_changed = true;
        s.regions.clear();
        VkDeviceSize src = s.table.staging.offset + staging_offset(s, slot.index);
        for (const blas_table_range& r : plan.ranges) {
            const VkDeviceSize bytes = VkDeviceSize{r.count} * sizeof(blas_table_entry);
            s.regions.push_back(VkBufferCopy{src, s.table.device.offset + VkDeviceSize{r.first} * sizeof(blas_table_entry), bytes});
            src += bytes;
        }

        const dispatch& d = *s.d;
        if (!s.hole_built) {
            // Its vertex address: the table (a valid build input; nothing is read with no primitive).
            s.hole.record_build(d, cmd, s.table.device.address, s.res.scratch.buffer.address);
            s.hole_built = true;
            s.hole_frame = frame;
        }
        // Earlier frames' passes read the table and wrote this slot's feedback, earlier builds read this slot's
        // instances, earlier copies wrote the table: WAR and WAW against the transfers below.
        auto pre = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        pre.srcAccessMask = detail::writer_access(s.info.writer_stages, false) | VK_ACCESS_TRANSFER_WRITE_BIT;
        pre.dstAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT;
        d.CmdPipelineBarrier(cmd, s.info.writer_stages | VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR |
                                      VK_PIPELINE_STAGE_TRANSFER_BIT,
                             VK_PIPELINE_STAGE_TRANSFER_BIT, 0, 1, &pre, 0, nullptr, 0, nullptr);
        if (!s.regions.empty())
            d.CmdCopyBuffer(cmd, s.table.staging.buffer, s.table.device.buffer, static_cast<std::uint32_t>(s.regions.size()),
                            s.regions.data());
        // A new device table: the entries past the mirror's (which the full upload above wrote) become free entries
        // (zero: stale for any handle), so a shader never reads recycled memory as an entry, and the mirror may grow
        // into them later without an upload. Disjoint from the copy regions.
        if (s.table_clear_pending) {
            const VkDeviceSize from = VkDeviceSize{std::min(table.capacity(), s.table.capacity)} * sizeof(blas_table_entry);
            const VkDeviceSize to = VkDeviceSize{s.table.capacity} * sizeof(blas_table_entry);
            if (to > from) d.CmdFillBuffer(cmd, s.table.device.buffer, s.table.device.offset + from, to - from, 0);
            s.table_clear_pending = false;
            s.table_cleared_frame = frame;
        }
        // vkCmdFillBuffer: offset and size multiples of 4 (VUID-vkCmdFillBuffer-dstOffset-00025, -size-00028).
        d.CmdFillBuffer(cmd, s.table.feedback.buffer, s.table.feedback.offset + feedback_offset(s, slot.index),
                        feedback_bytes(s.info.request_capacity, s.table.capacity), 0);
        // The pass reads the table and runs atomics on the feedback.
        auto post = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        post.srcAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT;
        post.dstAccessMask = detail::writer_access(s.info.writer_stages, true);
        d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, s.info.writer_stages, 0, 1, &post, 0, nullptr, 0, nullptr);

        // Bookkeeping.
        s.full_upload = false;
        s.table_frame_abandoned = false;
        s.has_table_frame = true;
        s.table_frame = frame;
        s.table_slot = slot.index;
        s.slot_frames[slot.index] = slot_frame{frame, false};
        ++s.stats.tables;
        s.stats.entries_uploaded += plan.entries;
        s.stats.copy_regions += s.regions.size();
        return view(slot.index, frame, table.capacity());
    }

    // This frame's rtas-owned instance buffer (slot's segment) holding at least `count` records (device_instance_range:
    // buffer, offset, size, device address, capacity). Grows (x growth_factor; the old buffer to `retire` with the frame). Call after record_table in
    // the same frame. Errors: errc::out_of_order (no record_table this frame), errc::invalid_argument (count 0),
    // errc::capacity_exceeded (past maxInstanceCount), allocator errors (nothing changed).
    template <garbage_ring Sink>
    result<device_instance_range> instance_buffer(const frame_slot& slot, std::uint32_t count, Sink& retire) {
        state& s = *s_.operator->();
        if (auto e = check_table_frame("device_instances::instance_buffer", slot)) return std::move(*e);
        if (count == 0) return make_error(errc::invalid_argument, "device_instances::instance_buffer: count 0");
        if (auto bad = detail::check_instance_count("device_instances::instance_buffer", count, s.res.limits.max_instances))
            return std::move(*bad);
        const bool handed = s.instances_handed && s.instances_frame == slot.frame;
        if (handed && count > s.instance_capacity)
            return make_error(errc::invalid_argument, "device_instances::instance_buffer: frame " +
                                                          std::to_string(slot.frame) + "'s buffer was handed out already (" +
                                                          std::to_string(s.instance_capacity) + " records); " +
                                                          std::to_string(count) +
                                                          " would grow it under the pass that writes it: ask once a frame, "
                                                          "for the bound");
        if (count > s.instance_capacity) {
            const VkDeviceSize want = std::min<VkDeviceSize>(detail::grown(s.instance_capacity, count, s.info.options.growth_factor),
                                                             std::max<VkDeviceSize>(s.res.limits.max_instances, count));
            if (want > std::numeric_limits<std::uint32_t>::max() - 3)
                return make_error(errc::capacity_exceeded, "device_instances::instance_buffer: capacity overflow");
            const std::uint32_t records = detail::round_up_records(static_cast<std::uint32_t>(want));
            auto ib = allocate_instances(s, records);
            if (!ib) return std::move(ib).error();
            detail::retire_to(retire, garbage{VK_NULL_HANDLE, s.instances, VK_NULL_HANDLE}, slot.frame);
            s.instances = *ib;
            s.instance_capacity = records;
            ++s.stats.instance_reallocations;
            name(s);
        }
        s.instances_handed = true;
        s.instances_frame = slot.frame;
        const VkDeviceSize bytes = VkDeviceSize{s.instance_capacity} * instance_record_size;
        return device_instance_range{s.instances.buffer, s.instances.offset + VkDeviceSize{slot.index} * bytes, bytes,
                                     instance_address(slot.index), s.instance_capacity};
    }

    // Records this frame's TLAS build from the pass's instances and the feedback copy (header comment). Call after
    // record_table and the engine's pass, in the same frame. Errors, nothing recorded: errc::out_of_order (no
    // record_table this frame, or a second build), errc::invalid_argument (null cmd, count 0, an address not
    // 16-byte aligned, the rtas buffer asked for more records than instance_buffer reserved),
    // errc::capacity_exceeded (past maxInstanceCount), allocator errors on growth.
    template <garbage_ring Sink>
    result<device_tlas_frame> build(VkCommandBuffer cmd, const frame_slot& slot, const device_instances_input& in, Sink& retire) {
        state& s = *s_.operator->();
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "device_instances::build: null command buffer");
        if (auto e = check_table_frame("device_instances::build", slot)) return std::move(*e);
        if (s.has_built && s.built_frame == slot.frame)
            return make_error(errc::out_of_order, "device_instances::build: frame " + std::to_string(slot.frame) +
                                                      " has a TLAS already (one build per frame)");
        if (in.count == 0)
            return make_error(errc::invalid_argument, "device_instances::build: count 0 (a TLAS needs >= 1 record: "
                                                      "write rtas_unhittable_instance for an empty frame)");
        if (auto bad = detail::check_instance_count("device_instances::build", in.count, s.res.limits.max_instances))
            return std::move(*bad);
        // VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715: instances.data.deviceAddress aligned to 16 bytes.
        if (in.address % instance_buffer_alignment != 0)
            return make_error(errc::invalid_argument, "device_instances::build: instance address " +
                                                          std::to_string(in.address) + " is not 16-byte aligned");
        if (in.address == 0 && !(s.instances_handed && s.instances_frame == slot.frame))
            return make_error(errc::out_of_order, "device_instances::build: address 0 (rtas's buffer) but instance_buffer("
                                                  "count) was not called in frame " + std::to_string(slot.frame) +
                                                  ": the pass has not been given this frame's buffer");
        if (in.address == 0 && in.count > s.instance_capacity)
            return make_error(errc::invalid_argument, "device_instances::build: " + std::to_string(in.count) +
                                                          " records in rtas's instance buffer, which holds " +
                                                          std::to_string(s.instance_capacity) +
                                                          " (call instance_buffer(count) first)");
        const std::uint32_t dst = slot.index;
        // No update after a table change: the source TLAS may name a BLAS freed since (destroyed once an older frame
        // completed), and the update reads its source.
        const bool update = in.may_update && s.info.options.allow_update && s.has_built && !s.force_build && !s.table_changed &&
                            in.count == s.last_count &&
                            (s.info.options.rebuild_every == 0 || s.chain < s.info.options.rebuild_every);
        const VkAccelerationStructureBuildSizesInfoKHR& sizes = s.res.sizes.get(*s.d, s.info.options, in.count);
        const VkDeviceSize scratch_needed = update ? sizes.updateScratchSize : sizes.buildScratchSize;
        auto growth = detail::tlas_growth<Allocator>::allocate(s.res, dst, sizes.accelerationStructureSize, scratch_needed,
                                                               std::max(sizes.buildScratchSize, sizes.updateScratchSize),
                                                               s.info.options.growth_factor);
        if (!growth) return std::move(growth).error();
        growth->commit(s.res, dst, retire, slot.frame, s.stats);

        const dispatch& d = *s.d;
        detail::tlas_build_call call;
        call.instances = in.address != 0 ? in.address : instance_address(slot.index);
        call.source = s.res.slots[s.last_built].tlas.handle;
        call.destination = s.res.slots[dst].tlas.handle;
        call.scratch = s.res.scratch.buffer.address;
        call.count = in.count;
        call.update = update;
        // The pass wrote the instances (read by the build as SHADER_READ at the AS build stage).
        call.wait_stages = s.info.writer_stages;
        call.wait_access = detail::writer_access(s.info.writer_stages, false);
        detail::record_tlas_build(d, cmd, s.info.options, call);

        // The feedback: the pass's atomics -> the copy -> the host's read frames later.
        auto to_copy = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        to_copy.srcAccessMask = detail::writer_access(s.info.writer_stages, false);
        to_copy.dstAccessMask = VK_ACCESS_TRANSFER_READ_BIT;
        d.CmdPipelineBarrier(cmd, s.info.writer_stages, VK_PIPELINE_STAGE_TRANSFER_BIT, 0, 1, &to_copy, 0, nullptr, 0, nullptr);
        VkBufferCopy region{s.table.feedback.offset + feedback_offset(s, slot.index),
                            s.readback.offset + VkDeviceSize{slot.index} * readback_bytes(s.info), readback_bytes(s.info)};
        d.CmdCopyBuffer(cmd, s.table.feedback.buffer, s.readback.buffer, 1, &region);
        auto to_host = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        to_host.srcAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT;
        to_host.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &to_host, 0, nullptr, 0, nullptr);

        // Bookkeeping.
        s.slot_frames[slot.index].copied = true;
        s.chain = update ? s.chain + 1 : 0;
        s.table_changed = false;
        s.previous_build = {s.has_built, s.built_frame, s.last_built};
        s.has_built = true;
        s.force_build = false;
        s.built_frame = slot.frame;
        s.last_built = dst;
        s.last_count = in.count;
        ++(update ? s.stats.updates : s.stats.builds);
        const detail::created_structure& t = s.res.slots[dst].tlas;
        return device_tlas_frame{t.handle, t.address, update, in.count};
    }

    // Reads the feedback of every frame slot whose frame built and has completed (<= completed) and was not read
    // yet, oldest first, calling on_frame(const device_feedback&) for each; answers whether any was read. Never
    // waits: only completed frames are read. `out`: the newest one read (unchanged when none).
    template <class OnFrame>
    bool read_feedback(std::uint64_t completed, device_feedback& out, OnFrame&& on_frame) {
        state& s = *s_.operator->();
        bool any = false;
        for (;;) {
            std::uint32_t best = npos;
            for (std::uint32_t i = 0; i < s.slot_frames.size(); ++i) {
                const slot_frame& f = s.slot_frames[i];
                if (f.copied && f.frame <= completed && (best == npos || f.frame < s.slot_frames[best].frame)) best = i;
            }
            if (best == npos) return any;
            parse(best, out);
            s.slot_frames[best].copied = false;
            ++s.stats.feedback_reads;
            on_frame(static_cast<const device_feedback&>(out));
            any = true;
        }
    }
    bool read_feedback(std::uint64_t completed, device_feedback& out) {
        return read_feedback(completed, out, [](const device_feedback&) {});
    }

    // `frame`'s command buffer will never be submitted: if it recorded the table, the caller must call
    // blas_table::abandon() (its runs never reached the device: they go up again); its feedback is never read; the
    // hole BLAS is built again if this frame built it; the next build is a full build.
    void abandon(std::uint64_t frame) noexcept {
        state& s = *s_.operator->();
        if (s.d == nullptr) return;
        for (slot_frame& f : s.slot_frames)
            if (f.frame == frame) f = slot_frame{};
        if (s.hole_built && s.hole_frame == frame) s.hole_built = false;
        if (s.has_table_frame && s.table_frame == frame) s.table_frame_abandoned = true;
        if (s.table_cleared_frame == frame && !s.table_clear_pending) s.table_clear_pending = true;
        if (s.has_built && s.built_frame == frame) {
            // Its TLAS was never built: tlas() answers the build before it (none when that wrote the same TLAS).
            s.force_build = true;
            s.table_changed = true;
            const previous p = s.previous_build;
            s.has_built = p.has_built && p.last_built != s.last_built;
            s.built_frame = p.built_frame;
            s.last_built = p.last_built;
        }
    }

    // The TLAS of the last build (VK_NULL_HANDLE before the first).
    VkAccelerationStructureKHR tlas() const noexcept { return s_->has_built ? s_->res.slots[s_->last_built].tlas.handle : VK_NULL_HANDLE; }
    VkDeviceAddress hole_address() const noexcept { return s_->hole.blas.address; }
    device_instances_stats stats() const noexcept {
        device_instances_stats st = s_->stats;
        st.table_capacity = s_->table.capacity;
        st.instance_capacity = s_->instance_capacity;
        return st;
    }
    const device_instances_create_info& create_info() const noexcept { return s_->info; }

private:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;

    struct table_buffers {
        allocation device{};   // capacity entries, device-local
        allocation staging{};  // frames x capacity entries, host-visible (upload)
        allocation feedback{}; // frames x feedback_stride, device-local
        std::uint32_t capacity = 0;
        VkDeviceSize feedback_stride = 0;
    };
    struct previous {
        bool has_built = false;
        std::uint64_t built_frame = 0;
        std::uint32_t last_built = 0;
    };
    struct slot_frame {
        std::uint64_t frame = 0; // the frame that last recorded the table into this slot
        bool copied = false;     // its feedback was copied to the readback and not read yet
    };
    struct state {
        const dispatch* d = nullptr;
        Allocator* alloc = nullptr;
        device_instances_create_info info{};
        detail::tlas_resources<Allocator> res; // slots, scratch, sizes, limits (no ring)
        detail::hole_blas hole{};
        table_buffers table{};
        allocation readback{};                  // frames x readback_bytes, host-visible coherent
        allocation instances{};                 // frames x instance_capacity records, device-local
        std::uint32_t instance_capacity = 0;
        std::vector<slot_frame> slot_frames;
        std::vector<VkBufferCopy> regions;      // this frame's copy regions (capacity kept)
        bool full_upload = false;
        bool hole_built = false;
        std::uint64_t hole_frame = 0;
        bool has_table_frame = false;
        bool table_frame_abandoned = false;
        std::uint64_t table_frame = 0;          // the last frame that recorded the table
        std::uint32_t table_slot = 0;
        bool has_built = false;
        bool force_build = false;
        std::uint64_t built_frame = 0;
        std::uint32_t last_built = 0;
        std::uint32_t last_count = 0;
        std::uint32_t chain = 0;                // updates since the last full build
        bool table_changed = false;             // entries uploaded since the last build (no update then)
        bool table_clear_pending = false;       // a new device table whose tail is not zeroed yet
        std::uint64_t table_cleared_frame = 0;  // the frame that recorded the zeroing
        bool instances_handed = false;          // instance_buffer() answered in instances_frame
        std::uint64_t instances_frame = 0;
        previous previous_build{};              // restored when the build after it is abandoned
        device_instances_stats stats{};
    };

    basic_device_instances() = default;

    static VkDeviceSize readback_bytes(const device_instances_create_info& info) noexcept {
        return counters_and_requests_bytes(info.request_capacity);
    }
    static VkDeviceSize staging_offset(const state& s, std::uint32_t slot) noexcept {
        return VkDeviceSize{slot} * s.table.capacity * sizeof(blas_table_entry);
    }
    static VkDeviceSize feedback_offset(const state& s, std::uint32_t slot) noexcept {
        return VkDeviceSize{slot} * s.table.feedback_stride;
    }
    VkDeviceAddress instance_address(std::uint32_t slot) const noexcept {
        return s_->instances.address + VkDeviceSize{slot} * s_->instance_capacity * instance_record_size;
    }
    device_frame_view view(std::uint32_t slot, std::uint64_t frame, std::uint32_t table_capacity) const noexcept {
        const state& s = *s_.operator->();
        return device_frame_view{s.table.device.address, s.table.feedback.address + feedback_offset(s, slot),
                                 s.hole.blas.address, std::min(table_capacity, s.table.capacity), s.info.request_capacity,
                                 static_cast<std::uint32_t>(frame), 0};
    }

    std::optional<error> check_table_frame(const char* who, const frame_slot& slot) const {
        const state& s = *s_.operator->();
        if (!s.has_table_frame || s.table_frame != slot.frame || s.table_frame_abandoned || s.table_slot != slot.index)
            return make_error(errc::out_of_order, std::string(who) + ": frame " + std::to_string(slot.frame) +
                                                      " recorded no table (call record_table first)");
        return std::nullopt;
    }

    // The allocator's error with what was being allocated in front: "device_instances: <what> of <n> <unit>: ...".
    static error about(error e, const char* what, std::uint64_t n, const char* unit) {
        e.message = std::string("device_instances: ") + what + " of " + std::to_string(n) + " " + unit + ": " + e.message;
        return e;
    }

    // The table's device buffer, staging and feedback for `capacity` entries. Errors: the allocator's (naming the
    // buffer and the capacity), nothing left.
    static result<table_buffers> allocate_table(state& s, std::uint32_t capacity) {
        const std::uint32_t frames = s.info.frames_in_flight;
        table_buffers t;
        t.capacity = capacity;
        // 8-byte multiples, so every slot's feedback starts 8-aligned (the request list's uvec2).
        t.feedback_stride = rtas::detail::align_up(feedback_bytes(s.info.request_capacity, capacity), VkDeviceSize{8});
        const VkDeviceSize entries = VkDeviceSize{capacity} * sizeof(blas_table_entry);
        auto dev = s.alloc->allocate({entries, 16, memory_kind::device_instances});
        if (!dev) return about(std::move(dev).error(), "BLAS table", capacity, "entries");
        t.device = *dev;
        auto up = s.alloc->allocate({entries * frames, 16, memory_kind::upload});
        if (!up || up->mapped == nullptr) {
            s.alloc->free(t.device);
            if (up) s.alloc->free(*up);
            return up ? make_error(errc::invalid_argument, "device_instances: the allocator's upload memory is not mapped")
                      : about(std::move(up).error(), "BLAS table staging", capacity, "entries");
        }
        t.staging = *up;
        auto fb = s.alloc->allocate({t.feedback_stride * frames, 16, memory_kind::device_instances});
        if (!fb) {
            s.alloc->free(t.device);
            s.alloc->free(t.staging);
            return about(std::move(fb).error(), "feedback", capacity, "entries");
        }
        t.feedback = *fb;
        return t;
    }
    static result<allocation> allocate_instances(state& s, std::uint32_t capacity) {
        auto a = s.alloc->allocate({VkDeviceSize{capacity} * instance_record_size * s.info.frames_in_flight,
                                    detail::device_instance_range_alignment, memory_kind::device_instances});
        if (!a) return about(std::move(a).error(), "instance buffer", capacity, "records");
        return a;
    }
    static void name(const state& s) noexcept {
        detail::set_object_name(*s.d, VK_OBJECT_TYPE_BUFFER, detail::object_handle(s.table.device.buffer), "rtas device blas table");
        detail::set_object_name(*s.d, VK_OBJECT_TYPE_BUFFER, detail::object_handle(s.instances.buffer), "rtas device instances");
    }

    void parse(std::uint32_t slot, device_feedback& out) const {
        const state& s = *s_.operator->();
        const auto* base = static_cast<const std::byte*>(s.readback.mapped) + VkDeviceSize{slot} * readback_bytes(s.info);
        std::uint32_t counters[4];
        std::memcpy(counters, base, sizeof counters);
        out.frame = s.slot_frames[slot].frame;
        out.not_ready = counters[0];
        out.stale = counters[1];
        out.failed = counters[2];
        out.request_count = counters[3];
        out.overflowed = counters[3] > s.info.request_capacity;
        const std::uint32_t n = std::min(counters[3], s.info.request_capacity);
        out.requested.resize(n);
        for (std::uint32_t i = 0; i < n; ++i) {
            std::uint32_t h[2];
            std::memcpy(h, base + 16 + VkDeviceSize{8} * i, sizeof h);
            out.requested[i] = blas_handle{h[0], h[1]};
        }
    }

    struct release_state {
        void operator()(state& s) const {
            if (s.d == nullptr) return;
            s.hole.release(*s.d, *s.alloc);
            s.res.release();
            for (const allocation& a : {s.table.device, s.table.staging, s.table.feedback, s.readback, s.instances})
                if (a) s.alloc->free(a);
        }
    };
    rtas::detail::owned_state<state, release_state> s_;
};

// The common case: rtas's own sub-allocator.
using device_instances = basic_device_instances<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_DEVICE_INSTANCES_HPP
