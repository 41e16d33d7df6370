#ifndef RTAS_VULKAN_MANAGER_TYPES_HPP
#define RTAS_VULKAN_MANAGER_TYPES_HPP

// The manager's vocabulary (rtas/vulkan/manager.hpp): its create-info, what one pump() and one build_tlas()
// recorded, and its lifetime counters.

#include <cstdint>
#include <optional>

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
};

// What one pump() recorded.
struct pump_report {
    std::uint32_t built = 0;            // BLAS builds recorded (one vkCmdBuildAccelerationStructuresKHR)
    std::uint32_t failed = 0;           // builds that failed this frame (re-queued, backed off, or given up)
    std::uint32_t backed_off = 0;       // of which out of memory: retried after a backoff (queue.backoff_frames)
    std::uint32_t gave_up = 0;          // of which the queue gave up on (entry marked failed)
    std::uint32_t refit = 0;            // deformable BLAS refit (MODE_UPDATE) or rebuilt
    std::uint64_t refit_triangles = 0;  // triangles of those refits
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
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_MANAGER_TYPES_HPP
