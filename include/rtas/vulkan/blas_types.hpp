#ifndef RTAS_VULKAN_BLAS_TYPES_HPP
#define RTAS_VULKAN_BLAS_TYPES_HPP

// The values the BLAS builder and compactor take and give back (rtas/vulkan/blas_builder.hpp):
//
//   blas_build_input, blas_refit_input   what to build or refit: the mesh's surfaces and the build flags
//   blas_object                          a built BLAS, a plain value the caller owns and gives back with retire()
//   blas_refit_outcome                   what a refit recorded (update in place, or a full rebuild)
//   blas_scratch_range                   where one build of a batch put its scratch
//   blas_builder_create_info             builder parameters: compaction queries, refit policy, barriers, scratch
//   blas_compaction_report               what one record_compactions call did
//   blas_compactor_stats, blas_builder_stats   counters, plain snapshots
//
// Besides the types, one internal helper: the barrier that follows every batch that writes BLAS.

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// One BLAS to build: one triangle geometry per surface (geometry index = surface index; a surface without triangles
// is a geometry without primitives), OPAQUE for opaque surfaces, NO_DUPLICATE_ANY_HIT_INVOCATION for the others
// (alpha-tested surfaces are never forced opaque). The spans are read during the record_* call only.
struct blas_build_input {
    std::span<const surface_desc> surfaces;
    bool allow_compaction = false;  // ALLOW_COMPACTION; a compacted-size query is written (see record_compactions)
    bool allow_update = false;      // ALLOW_UPDATE: the BLAS may be refit (record_refits)
    bool prefer_fast_build = false; // PREFER_FAST_BUILD instead of the default PREFER_FAST_TRACE (deformables)
    // Debug name of the structure (VK_EXT_debug_utils; the manager passes "rtas blas <mesh_traits::name>" or
    // "rtas blas mesh <key>"). Empty: unnamed. Ignored while the dispatch table has no SetDebugUtilsObjectNameEXT.
    std::string_view name{};
};

// A built BLAS. Plain value owned by the caller: copying it does not duplicate the structure; give it back exactly
// once with basic_blas_builder::retire (or by retiring garbage{handle, storage} yourself after releasing its query).
struct blas_object {
    VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;       // for VkAccelerationStructureInstanceKHR::accelerationStructureReference
    allocation storage{};              // the range holding it (storage.size may exceed `size`)
    VkDeviceSize size = 0;             // bytes the structure was created with (accelerationStructureSize or compacted)
    VkDeviceSize build_size = 0;       // accelerationStructureSize of a full build (for a rebuild after compaction)
    VkDeviceSize build_scratch_size = 0;
    VkDeviceSize update_scratch_size = 0;
    VkBuildAccelerationStructureFlagsKHR flags = 0;
    std::uint32_t geometry_count = 0;  // surfaces (an empty one is a geometry without primitives)
    std::uint32_t primitive_count = 0; // triangles over all geometries
    std::uint64_t topology_hash = 0;   // per-geometry counts, formats, index types, max_vertex, opacity (refit check)
    std::int32_t compaction_query = -1; // query slot of the pending compacted-size query, or -1
    std::uint32_t update_count = 0;    // refits since the last full build
    std::uint64_t built_frame = 0;     // frame value of the last build, refit or copy that wrote it
    bool compacted = false;            // produced by a MODE_COMPACT copy
    // blas_build_input::name, kept only while the dispatch table has SetDebugUtilsObjectNameEXT (empty otherwise):
    // the structures that replace this one (compaction copy, full-size rebuild of a compacted object) get it too.
    std::string name;

    // User-provided so that a value-initialised object (the builder makes each result in place) runs the member
    // initialisers above and nothing else: an implicit one would first zero all of it, then initialise the members.
    blas_object() noexcept {}

    explicit operator bool() const noexcept { return handle != VK_NULL_HANDLE; }
};

// One refit: the object (built with allow_update) and its surfaces now. Addresses may differ from the build; the
// topology may not: same surfaces, triangle counts, vertex formats, index types, max_vertex and
// opacity (errc::update_not_allowed otherwise).
struct blas_refit_input {
    blas_object* object = nullptr;
    std::span<const surface_desc> surfaces;
};

enum class blas_refit_outcome : std::uint8_t {
    updated, // MODE_UPDATE recorded
    rebuilt, // a full MODE_BUILD was due (rebuild_after_updates); a compacted object got a new, full-size structure
};

// Where one build of the last batch put its scratch: [offset, offset + size) of the scratch allocation.
struct blas_scratch_range {
    VkDeviceSize offset = 0;
    VkDeviceSize size = 0;
    VkDeviceAddress address = 0;
};

struct blas_builder_create_info {
    // Compacted-size query slots (one VkQueryPool created at create() time). A slot is held from the build until
    // its compaction is recorded or skipped, or the object is retired. When all are in use, further
    // allow_compaction builds get no query (compaction_query = -1) and are counted in
    // stats().compaction_queries_exhausted. 0: no query pool, compaction disabled.
    std::uint32_t compaction_query_capacity = 1024;
    // Compaction copies one record_compactions call records at most (call it once per frame). Keep it at least the
    // builds per frame, or query slots fill up while meshes stream in and later builds are never compacted.
    std::uint32_t max_compactions_per_frame = 64;
    // A compaction that would save fewer bytes than this is skipped (no copy, the original stays). Some drivers
    // report a compacted size equal to the original; set 0 to copy regardless.
    VkDeviceSize min_compaction_saving = acceleration_structure_alignment;
    // A full rebuild instead of a refit after this many refits (refit quality degrades; O3DE: 8). 0: never.
    std::uint32_t rebuild_after_updates = 8;
    // Scratch bytes reserved at create() time (0: on the first batch). The buffer grows to the largest batch,
    // at least doubling each time.
    VkDeviceSize initial_scratch_size = 0;
    // What a refit batch waits for before writing the BLAS in place: earlier work on the queue that reads it
    // (shaders of frames in flight, TLAS builds) or writes its vertices (compute skinning, transfers). The default
    // is safe for any engine on one queue but drains all earlier work first; an engine that knows its readers and
    // writers (e.g. fragment shaders and a compute skinning pass) narrows it.
    VkPipelineStageFlags refit_src_stages = VK_PIPELINE_STAGE_ALL_COMMANDS_BIT;
    VkAccessFlags refit_src_access = VK_ACCESS_MEMORY_WRITE_BIT;
    // What a build batch waits for before reading its vertex and index data: GPU writes of that data earlier on the
    // queue (uploads with vkCmdCopyBuffer, compute). Host writes before the submit need nothing. 0: no such wait.
    VkPipelineStageFlags input_src_stages = VK_PIPELINE_STAGE_TRANSFER_BIT | VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    VkAccessFlags input_src_access = VK_ACCESS_TRANSFER_WRITE_BIT | VK_ACCESS_SHADER_WRITE_BIT;
};

struct blas_compaction_report {
    std::uint32_t recorded = 0;  // copies recorded into the command buffer (objects swapped in place)
    std::uint32_t not_ready = 0; // queries not available yet (frame not completed or VK_NOT_READY): next frame
    std::uint32_t deferred = 0;  // ready or maybe ready, but over max_compactions_per_frame: next frame
    std::uint32_t skipped = 0;   // saving below min_compaction_saving: query released, original kept
    std::uint32_t failed = 0;    // allocation or creation failed: original kept, query kept (retried next call)
    VkDeviceSize bytes_before = 0; // sizes of the recorded originals
    VkDeviceSize bytes_after = 0;  // sizes of their compacted copies
    // Every compacted size read this call (recorded or skipped): how many, their originals' and compacted sizes
    // (what compaction would save on this device; rtas::compaction_advisor learns from it).
    std::uint32_t queried = 0;
    VkDeviceSize queried_bytes_before = 0;
    VkDeviceSize queried_bytes_after = 0;
    rtas::error last_error{};      // the last failure, if failed > 0
    std::size_t last_error_object = 0; // its index in the objects span (to name the mesh), if failed > 0

    VkDeviceSize bytes_saved() const noexcept { return bytes_before - bytes_after; }
};

// Counters of a basic_blas_compactor. Plain snapshot.
struct blas_compactor_stats {
    std::uint64_t compactions = 0;        // MODE_COMPACT copies recorded
    VkDeviceSize bytes_saved = 0;         // original sizes minus compacted sizes of those copies
    std::uint32_t queries_in_use = 0;     // query slots held by objects whose compaction is pending
    std::uint64_t queries_exhausted = 0;  // allow_compaction builds that got no slot (all in use, or no pool)
    std::uint64_t given_up = 0;           // compactions abandoned after a failure that is not out of memory
};

// Counters of a basic_blas_builder, its compactor's included. Plain snapshot.
struct blas_builder_stats {
    std::uint64_t batches = 0;          // vkCmdBuildAccelerationStructuresKHR calls recorded
    std::uint64_t builds = 0;           // BLAS built (MODE_BUILD of new structures)
    std::uint64_t updates = 0;          // MODE_UPDATE refits
    std::uint64_t rebuilds = 0;         // full rebuilds in place of a refit
    std::uint64_t compactions = 0;      // MODE_COMPACT copies
    VkDeviceSize compaction_bytes_saved = 0;
    std::uint64_t scratch_growths = 0;  // scratch (re)allocations
    VkDeviceSize scratch_capacity = 0;
    std::uint32_t compaction_queries_in_use = 0;
    std::uint64_t compaction_queries_exhausted = 0;
    std::uint64_t compactions_given_up = 0; // after a failure that is not out of memory (the BLAS stays as built)
};

namespace detail {
// AS writes -> AS reads at the AS-build stage: after a build batch or compaction copies, for TLAS builds, copies and
// compacted-size queries that read the structures.
inline void record_blas_write_barrier(const dispatch& d, VkCommandBuffer cmd) {
    auto post = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
    post.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    post.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &post, 0, nullptr, 0, nullptr);
}
} // namespace detail

} // namespace rtas::vk

#endif // RTAS_VULKAN_BLAS_TYPES_HPP
