#ifndef RTAS_VULKAN_MANAGER_TYPES_HPP
#define RTAS_VULKAN_MANAGER_TYPES_HPP

// The manager's vocabulary (rtas/vulkan/manager.hpp): its create-info, what one pump() and one build_tlas()
// recorded, what went wrong in a frame (frame_problems), what BLAS work is still to come (pending_work), and its
// lifetime counters.

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>

#include <vulkan/vulkan_core.h>

#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/config.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/instance_set.hpp"
#include "rtas/result.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/device_budgets.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_builder.hpp"

namespace rtas::vk {

// The device path (manager::record_blas_table, device_instance_buffer, build_tlas_device; rtas/vulkan/
// device_instances.hpp): the engine's compute pass writes the TLAS instances through shaders/rtas/instances.glsl.
struct device_instances_options {
    // Create it with the manager (the cache then keeps its device BLAS table). false: the device calls answer
    // errc::invalid_argument.
    bool enabled = false;
    // Pending handles the shader's request list holds per frame (1 to 2^24); more are counted (overflowed).
    std::uint32_t request_capacity = 1024;
    // Table entries (cache slots) the device table holds before its first growth.
    std::uint32_t initial_table_capacity = 256;
    // Records per frame of rtas's own instance buffer (device_instance_buffer) before its first growth.
    std::uint32_t initial_instance_capacity = 256;
    // Build with ALLOW_UPDATE and update when build_tlas_device's input says may_update and the count is the last
    // build's. false by default: a culled list changes meaning every frame, so an update would refit over
    // unrelated instances.
    bool allow_update = false;
    // A full rebuild after this many consecutive updates. 0: no limit.
    std::uint32_t rebuild_every = 8;
    // Stages of the engine's pass that resolves handles and writes the instances.
    VkPipelineStageFlags writer_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
};

// Everything the manager is made of, each with its own documented defaults.
struct manager_create_info {
    // Frames the engine has in flight; the TLAS builder keeps one TLAS and instance buffer per frame in flight.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    // The default per-pump() budget, by builds, triangles and bytes, so one huge mesh cannot hitch more than the
    // budget allows (a job larger than the budget still goes alone).
    build_budget budget{.max_builds = 64, .max_triangles = 1u << 20, .max_bytes = 128ull << 20};
    // Build static meshes with ALLOW_COMPACTION and compact them a few frames later without waiting.
    bool compaction = true;
    // Priority of a mesh requested by build_tlas (it is on screen) against one requested ahead by request().
    std::uint32_t visible_priority = 1;
    blas_cache_create_info cache{};
    // Retries: out of memory backs off and retries in smaller slices, bad input fails at once, other errors get
    // max_attempts (backoff_frames, max_backoff_frames, max_transient_failures: see build_queue_create_info).
    build_queue_create_info queue{};
    blas_builder_create_info blas{};
    tlas_options tlas{};                  // the TLAS builder's, for frames_in_flight frames
    // The retained path (instances(), build_tlas_retained), created on first use with `tlas`'s options:
    // initial_capacity (0: tlas.initial_instance_capacity) and the update policy. hole_address is not read.
    instance_set_create_info retained{};
    // Morton order is on: a builder that keeps input order traces spatially unordered instances far slower
    // (docs/ARCHITECTURE.md, "Instance order").
    tlas_packer_create_info packer{.coalesce = true, .spatial_order = true};
    block_allocator_create_info memory{}; // used when the manager owns its allocator
    deferred_delete_create_info deletes{};
    // Budgets that follow the device: a GPU-time budget, the byte budget from VK_EXT_memory_budget, compaction
    // only where it saves memory (on by default), builds on a second queue (rtas/vulkan/device_budgets.hpp).
    device_budget_options device{};
    // The device path: GPU-written instances (off by default).
    device_instances_options device_instances{};
};

// What one pump() recorded.
struct pump_report {
    std::uint32_t built = 0;            // BLAS builds recorded (one vkCmdBuildAccelerationStructuresKHR)
    std::uint32_t failed = 0;           // builds that failed this frame (re-queued, backed off, or given up)
    std::uint32_t backed_off = 0;       // of which out of memory: retried after a backoff (queue.backoff_frames)
    std::uint32_t gave_up = 0;          // of which the queue gave up on (entry marked failed)
    std::uint32_t refit = 0;            // deformable BLAS refit (MODE_UPDATE) or rebuilt
    std::uint64_t refit_triangles = 0;  // triangles of those refits
    std::uint32_t refit_failed = 0;     // refits that failed this frame (the BLAS keeps its last geometry)
    std::uint32_t refit_retried = 0;    // of which out of memory: still pending, recorded by the next pump
    std::uint64_t triangles = 0;        // triangles of the builds recorded
    blas_compaction_report compaction{}; // compaction copies recorded this frame
    std::optional<error> first_error;   // the first failure's error, if any
};

// What one build_tlas() recorded.
struct tlas_report {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
    bool updated = false;               // refit of the previous frame's TLAS rather than a full build
    pack_stats pack{};                  // written, coalesced, skipped_not_ready, rejected, ...
    std::uint32_t bad_meshes = 0;       // objects whose mesh the cache rejected (invalid geometry)
    std::uint32_t failed_meshes = 0;    // objects whose BLAS build was given up on (remove and request again)
    std::optional<error> first_error;   // the first bad mesh's error (invalid geometry)
    std::optional<error> first_rejection; // the first rejected object's error (bad transform or field)
};

// What went wrong in one frame, as the frame's reports say it in band (errors that pump() and build_tlas() carry
// rather than return). manager::problems() answers the current frame's; or build one from the reports. Sources:
//   pump_report  first_error: a build, refit or compaction that failed (failed, gave_up count the builds), or pump()
//                called out of order
//   tlas_report  bad_meshes / first_error: objects whose mesh has invalid geometry (never requested again until
//                the mesh changes); pack.rejected / first_rejection: objects with a bad transform or field (skipped);
//                failed_meshes: objects whose mesh's build was given up on (manager::failed_meshes() lists them)
//   begin_frame  timing_error: reading the GPU-time budget's timestamps failed (device.gpu_time; a lost device)
// Not in it: errors build_tlas() or build_tlas_retained() return (no report), and meshes merely not ready yet.
struct frame_problems {
    std::uint32_t failed_builds = 0;      // pump_report::failed: re-queued, backed off or given up
    std::uint32_t gave_up = 0;            // pump_report::gave_up: of which given up on (now failed meshes)
    std::uint32_t failed_refits = 0;      // pump_report::refit_failed
    std::uint32_t bad_meshes = 0;         // tlas_report::bad_meshes
    std::size_t rejected = 0;             // tlas_report::pack.rejected
    std::uint32_t failed_meshes = 0;      // tlas_report::failed_meshes
    std::optional<error> pump_error;      // pump_report::first_error
    std::optional<error> mesh_error;      // tlas_report::first_error
    std::optional<error> rejection;       // tlas_report::first_rejection
    std::optional<error> timing_error;    // begin_frame's read of the GPU-time budget's timestamps failed

    frame_problems() = default;
    explicit frame_problems(const pump_report& p) { add(p); }
    frame_problems(const pump_report& p, const tlas_report& t) {
        add(p);
        add(t);
    }
    // Adds one report's problems (the first error of each kind is kept).
    void add(const pump_report& p) {
        failed_builds += p.failed;
        gave_up += p.gave_up;
        failed_refits += p.refit_failed;
        if (!pump_error && p.first_error) pump_error = p.first_error;
    }
    void add(const tlas_report& t) {
        bad_meshes += t.bad_meshes;
        rejected += t.pack.rejected;
        failed_meshes += t.failed_meshes;
        if (!mesh_error && t.first_error) mesh_error = t.first_error;
        if (!rejection && t.first_rejection) rejection = t.first_rejection;
    }
    // Whether anything of the above went wrong.
    bool any() const noexcept {
        return pump_error.has_value() || mesh_error.has_value() || rejection.has_value() || timing_error.has_value() ||
               bad_meshes != 0 || rejected != 0 || failed_meshes != 0;
    }
    // One line naming each source with its count and first error, "" when nothing went wrong; e.g.
    // "pump: 1 failed build (1 given up on): mesh 7: ...; 2 objects with a bad mesh: mesh 9: ...". Allocates.
    std::string message() const {
        std::string m;
        auto part = [&m](const std::string& what, const std::optional<error>& e) {
            if (!m.empty()) m += "; ";
            m += what;
            if (e) m += ": " + e->message;
        };
        if (failed_builds != 0 || failed_refits != 0 || pump_error) {
            std::string what = "pump";
            if (failed_builds != 0)
                what += ": " + std::to_string(failed_builds) + " failed build" + (failed_builds == 1 ? "" : "s") + " (" +
                        std::to_string(gave_up) + " given up on)";
            if (failed_refits != 0)
                what += (failed_builds != 0 ? ", " : ": ") + std::to_string(failed_refits) + " failed refit" +
                        (failed_refits == 1 ? "" : "s");
            part(what, pump_error);
        }
        if (bad_meshes != 0 || mesh_error)
            part(std::to_string(bad_meshes) + " object" + (bad_meshes == 1 ? "" : "s") + " with a bad mesh", mesh_error);
        if (rejected != 0 || rejection)
            part(std::to_string(rejected) + " object" + (rejected == 1 ? "" : "s") + " rejected", rejection);
        if (failed_meshes != 0)
            part(std::to_string(failed_meshes) + " object" + (failed_meshes == 1 ? "" : "s") +
                     " of meshes given up on (failed_meshes())",
                 std::nullopt);
        if (timing_error) part("begin_frame: GPU timestamps", timing_error);
        return m;
    }
};

// The BLAS work still to come for the meshes asked for (manager::pending()); settled() when there is none:
//   builds        meshes queued for a build: new, retried after a failure, or waiting out an out-of-memory backoff
//                 (a mesh given up on is not pending: nothing retries it; manager::failed_meshes() lists it)
//   compactions   BLAS built for compaction whose compacted copy is still to be recorded or decided against (their
//                 address changes when it is)
//   refits        mark_deformed calls pump() has not recorded yet
//   gpu_pending   the newest frame whose pump() wrote a BLAS (last_write_frame) has not completed
// Not counted: objects retired to the deferred-delete ring (manager::deletes()), the TLAS, and the retained set's
// pending changes.
struct pending_work {
    std::size_t builds = 0;
    std::size_t compactions = 0;
    std::size_t refits = 0;
    std::uint64_t last_write_frame = 0; // 0: no BLAS written yet
    bool gpu_pending = false;           // last_write_frame > the manager's completed_frame()

    bool settled() const noexcept { return builds == 0 && compactions == 0 && refits == 0 && !gpu_pending; }
};

// Counters over the manager's lifetime.
struct manager_stats {
    std::uint64_t frames = 0;
    std::uint64_t blas_built = 0;
    std::uint64_t blas_failed = 0;
    std::uint64_t blas_refit = 0;
    std::uint64_t blas_compacted = 0;
    std::uint64_t blas_removed = 0;
    std::uint64_t blas_evicted = 0;
    std::uint64_t objects_destroyed = 0; // garbage destroyed by the deferred-delete ring
    std::uint64_t tlas_builds = 0;
    std::uint64_t tlas_updates = 0;
    std::uint64_t tlas_skipped = 0;      // build_tlas_retained calls that recorded nothing (nothing changed)
    std::uint64_t device_requests_raised = 0; // device-path requests that raised a queued mesh to visible priority
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_MANAGER_TYPES_HPP
