#ifndef RTAS_VULKAN_BLAS_BUILDER_HPP
#define RTAS_VULKAN_BLAS_BUILDER_HPP

// Batched bottom-level acceleration-structure builds recorded into the caller's command buffer.
//
//   record_builds       one vkCmdBuildAccelerationStructuresKHR for a whole batch of new BLAS, one persistent
//                       scratch buffer with each build at its own aligned offset, one barrier before and one after
//   record_refits       MODE_UPDATE (src = dst) of deformable BLAS, with a full rebuild every N updates
//   record_compactions  non-blocking compaction: polls the compacted-size queries written by earlier batches
//                       (never waits), copies ready ones with MODE_COMPACT into new, smaller structures
//   retire / release    hand objects and the builder's own resources to the engine's deferred-delete ring
//
// The builder never submits, never waits on a fence and never idles a queue. It never destroys anything the GPU may
// still use: whatever it drops goes to a garbage_ring (e.g. rtas::basic_deferred_delete<garbage,
// garbage_deleter<A>>) with the frame value passed in. `frame` is the value whose completion means the command
// buffer being recorded has finished executing (the value the engine will later pass as `completed`).
//
// Steady state (refits, builds that fit the scratch buffer) makes no Vulkan allocation and creates no Vulkan
// object other than the new acceleration structures themselves; the scratch buffer grows only when a batch needs
// more, and the query pool is created once. Not thread-safe: one recording thread.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/align.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/result.hpp"
#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk {

// One BLAS to build: one triangle geometry per surface with triangle_count > 0 (geometry index = position among
// those surfaces), OPAQUE for opaque surfaces, NO_DUPLICATE_ANY_HIT_INVOCATION for the others (alpha-tested
// surfaces are never forced opaque). The spans are read during the record_* call only.
struct blas_build_input {
    std::span<const surface_desc> surfaces;
    bool allow_compaction = false;  // ALLOW_COMPACTION; a compacted-size query is written (see record_compactions)
    bool allow_update = false;      // ALLOW_UPDATE: the BLAS may be refit (record_refits)
    bool prefer_fast_build = false; // PREFER_FAST_BUILD instead of the default PREFER_FAST_TRACE (deformables)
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
    std::uint32_t geometry_count = 0;  // surfaces with triangles
    std::uint32_t primitive_count = 0; // triangles over all geometries
    std::uint64_t topology_hash = 0;   // per-geometry counts, formats, index types, max_vertex, opacity (refit check)
    std::int32_t compaction_query = -1; // query slot of the pending compacted-size query, or -1
    std::uint32_t update_count = 0;    // refits since the last full build
    std::uint64_t built_frame = 0;     // frame value of the last build, refit or copy that wrote it
    bool compacted = false;            // produced by a MODE_COMPACT copy

    explicit operator bool() const noexcept { return handle != VK_NULL_HANDLE; }
};

// One refit: the object (built with allow_update) and its surfaces now. Addresses may differ from the build; the
// topology may not: same surfaces with triangles, triangle counts, vertex formats, index types, max_vertex and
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
    // A compaction that would save fewer bytes than this is skipped (no copy, the original stays). Lavapipe's
    // compacted size equals the original; set 0 to copy regardless.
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
    rtas::error last_error{};      // the last failure, if failed > 0
    std::size_t last_error_object = 0; // its index in the objects span (to name the mesh), if failed > 0

    VkDeviceSize bytes_saved() const noexcept { return bytes_before - bytes_after; }
};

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
};

// The device's limits for rtas::surface_validator: maxGeometryCount and maxPrimitiveCount of
// VkPhysicalDeviceAccelerationStructurePropertiesKHR, the mandatory vertex formats, and every other format of
// rtas::vertex_formats whose vkGetPhysicalDeviceFormatProperties bufferFeatures include
// VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR. Needs the instance functions of `d` and a device
// with VK_KHR_acceleration_structure.
inline surface_limits query_surface_limits(const dispatch& d) {
    auto as_props = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);
    auto props = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
    props.pNext = &as_props;
    d.GetPhysicalDeviceProperties2(d.physical_device, &props);
    surface_limits l;
    l.max_geometry_count = as_props.maxGeometryCount;
    l.max_primitive_count = as_props.maxPrimitiveCount;
    l.vertex_format_mask = mandatory_vertex_formats();
    for (std::size_t i = 0; i < vertex_formats.size(); ++i) {
        if (vertex_formats[i].mandatory) continue;
        VkFormatProperties fp{};
        d.GetPhysicalDeviceFormatProperties(d.physical_device, vertex_formats[i].format, &fp);
        if ((fp.bufferFeatures & VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR) != 0)
            l.vertex_format_mask |= 1u << i;
    }
    return l;
}

template <allocator Allocator>
class basic_blas_builder {
public:
    using allocator_type = Allocator;

    // Reads VkPhysicalDeviceAccelerationStructurePropertiesKHR (scratch offset alignment) and the device's surface
    // limits (query_surface_limits), and creates the query pool. `d` and `alloc` must outlive the builder (pointers
    // are kept).
    static result<basic_blas_builder> create(const dispatch& d, Allocator& alloc, const blas_builder_create_info& info = {}) {
        if (d.device == VK_NULL_HANDLE || d.CmdBuildAccelerationStructuresKHR == nullptr)
            return make_error(errc::invalid_argument, "blas_builder::create: the dispatch table is not loaded");
        basic_blas_builder b;
        b.d_ = &d;
        b.alloc_ = &alloc;
        b.info_ = info;
        auto as_props = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
            VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);
        auto props = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
        props.pNext = &as_props;
        d.GetPhysicalDeviceProperties2(d.physical_device, &props);
        b.scratch_alignment_ = std::max<VkDeviceSize>(as_props.minAccelerationStructureScratchOffsetAlignment, 1);
        b.validator_ = surface_validator(query_surface_limits(d));
        if (info.compaction_query_capacity > 0) {
            auto qci = make_info<VkQueryPoolCreateInfo>(VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO);
            qci.queryType = VK_QUERY_TYPE_ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR;
            qci.queryCount = info.compaction_query_capacity;
            if (VkResult r = d.CreateQueryPool(d.device, &qci, d.allocation_callbacks, &b.query_pool_); r != VK_SUCCESS)
                return make_vk_error(r, "blas_builder::create: vkCreateQueryPool failed");
            b.free_slots_.reserve(info.compaction_query_capacity);
            for (std::uint32_t s = info.compaction_query_capacity; s-- > 0;) b.free_slots_.push_back(static_cast<std::int32_t>(s));
        }
        if (info.initial_scratch_size > 0) {
            auto s = b.alloc_->allocate({info.initial_scratch_size, b.scratch_alignment_, memory_kind::scratch});
            if (!s) return std::move(s).error();
            b.scratch_ = *s;
            b.scratch_size_ = info.initial_scratch_size;
            ++b.stats_.scratch_growths;
        }
        return b;
    }

    basic_blas_builder() = default;
    basic_blas_builder(const basic_blas_builder&) = delete;
    basic_blas_builder& operator=(const basic_blas_builder&) = delete;
    basic_blas_builder(basic_blas_builder&& o) noexcept { swap(o); }
    // Not noexcept: destroying this builder's resources gives its scratch back to the allocator, which may allocate
    // (block_allocator::free keeps a sorted free list); std::bad_alloc then propagates.
    basic_blas_builder& operator=(basic_blas_builder&& o) {
        if (this != &o) {
            destroy_now();
            swap(o);
        }
        return *this;
    }
    // Destroys the query pool and frees the scratch at once: the device must be idle, or release() called first.
    // Objects handed out are the caller's and are not touched.
    ~basic_blas_builder() { destroy_now(); }

    // Checks one input without recording anything, by the rules of rtas::surface_validator with this device's
    // limits (the same the cache applies at request time). Errors name "blas input <index>" and the surface.
    result<void> validate(const blas_build_input& input, std::size_t index = 0) const {
        return validator_.check(input.surfaces, "blas input " + std::to_string(index));
    }
    // The validator with this device's limits (hand it to the cache: blas_cache::set_surface_limits).
    const surface_validator& validator() const noexcept { return validator_; }

    // Records one batch of new BLAS into cmd: [query resets] barrier, one vkCmdBuildAccelerationStructuresKHR,
    // barrier (AS write -> AS read at the AS-build stage, for TLAS builds, copies and the compaction queries),
    // [compacted-size query writes]. Returns one result per input, in order: a bad input fails alone with its
    // error while the others build. Nothing is recorded when no input is valid. When the scratch buffer must grow,
    // the old one is retired into `ring` at `frame`. The vertex and index data must be written and visible to the
    // AS-build stage before cmd reaches the build (host writes before submit are).
    template <garbage_ring Ring>
    std::vector<result<blas_object>> record_builds(VkCommandBuffer cmd, std::span<const blas_build_input> inputs,
                                                   std::uint64_t frame, Ring& ring) {
        RTAS_ASSERT(d_ != nullptr, "blas_builder used before create()");
        const dispatch& d = *d_;
        std::vector<result<blas_object>> out;
        out.reserve(inputs.size());
        begin_batch();
        for (std::size_t i = 0; i < inputs.size(); ++i) {
            const blas_build_input& in = inputs[i];
            if (auto v = validate(in, i); !v) {
                out.emplace_back(std::move(v).error());
                continue;
            }
            job j;
            j.output = i;
            j.first_geometry = static_cast<std::uint32_t>(geometries_.size());
            j.topology = append_geometries(in.surfaces);
            j.geometry_count = static_cast<std::uint32_t>(geometries_.size()) - j.first_geometry;
            j.info = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(
                VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
            j.info.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
            j.info.flags = in.prefer_fast_build ? VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_BUILD_BIT_KHR
                                                : VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
            if (in.allow_compaction) j.info.flags |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_COMPACTION_BIT_KHR;
            if (in.allow_update) j.info.flags |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR;
            j.info.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
            const auto sizes = query_sizes(j);
            blas_object obj;
            obj.flags = j.info.flags;
            obj.geometry_count = j.geometry_count;
            obj.primitive_count = 0;
            for (std::uint32_t g = 0; g < j.geometry_count; ++g) obj.primitive_count += ranges_[j.first_geometry + g].primitiveCount;
            obj.topology_hash = j.topology;
            obj.build_size = sizes.accelerationStructureSize;
            obj.build_scratch_size = sizes.buildScratchSize;
            obj.update_scratch_size = sizes.updateScratchSize;
            if (auto c = create_structure(obj, sizes.accelerationStructureSize, "blas input " + std::to_string(i)); !c) {
                geometries_.resize(j.first_geometry);
                ranges_.resize(j.first_geometry);
                counts_.resize(j.first_geometry);
                out.emplace_back(std::move(c).error());
                continue;
            }
            if (in.allow_compaction) {
                if (!free_slots_.empty()) {
                    obj.compaction_query = free_slots_.back();
                    free_slots_.pop_back();
                } else {
                    ++stats_.compaction_queries_exhausted;
                }
            }
            j.info.dstAccelerationStructure = obj.handle;
            j.scratch_size = sizes.buildScratchSize;
            obj.built_frame = frame;
            out.emplace_back(obj);
            jobs_.push_back(j);
        }
        if (jobs_.empty()) return out;

        if (auto s = place_scratch(frame, ring); !s) {
            // Nothing was recorded: the new structures were never used by the GPU and go at once.
            for (const job& j : jobs_) {
                blas_object& obj = *out[j.output];
                release_slot(obj);
                destroy_structure_now(obj);
                out[j.output] = rtas::error(s.error());
            }
            jobs_.clear();
            return out;
        }
        for (const job& j : jobs_)
            if (out[j.output]->compaction_query >= 0)
                d.CmdResetQueryPool(cmd, query_pool_, static_cast<std::uint32_t>(out[j.output]->compaction_query), 1);
        record_batch(cmd, false);
        for (const job& j : jobs_) {
            const blas_object& obj = *out[j.output];
            if (obj.compaction_query >= 0)
                d.CmdWriteAccelerationStructuresPropertiesKHR(cmd, 1, &obj.handle,
                                                              VK_QUERY_TYPE_ACCELERATION_STRUCTURE_COMPACTED_SIZE_KHR,
                                                              query_pool_, static_cast<std::uint32_t>(obj.compaction_query));
        }
        stats_.builds += jobs_.size();
        jobs_.clear();
        return out;
    }

    // Records one batch of refits: barrier (refit_src_stages -> AS build), one vkCmdBuildAccelerationStructuresKHR
    // holding a MODE_UPDATE (src = dst, updateScratchSize) per object, or a full MODE_BUILD when the object reached
    // rebuild_after_updates refits, then the AS write -> AS read barrier. Objects are updated in place (update_count,
    // built_frame; a compacted object that needs a rebuild gets a new full-size structure, its old one retired
    // into `ring` at `frame`, so its address changes: the TLAS must be built with the new one). Any TLAS that
    // references a refit BLAS must be rebuilt or updated after this. Errors per input: invalid_argument (null or
    // empty object, bad surfaces), update_not_allowed (no ALLOW_UPDATE, changed topology).
    template <garbage_ring Ring>
    std::vector<result<blas_refit_outcome>> record_refits(VkCommandBuffer cmd, std::span<const blas_refit_input> inputs,
                                                          std::uint64_t frame, Ring& ring) {
        RTAS_ASSERT(d_ != nullptr, "blas_builder used before create()");
        std::vector<result<blas_refit_outcome>> out;
        out.reserve(inputs.size());
        begin_batch();
        for (std::size_t i = 0; i < inputs.size(); ++i) {
            const blas_refit_input& in = inputs[i];
            const std::string what = "blas refit " + std::to_string(i);
            if (in.object == nullptr || !*in.object) {
                out.emplace_back(make_error(errc::invalid_argument, what + ": object is null or empty"));
                continue;
            }
            blas_object& obj = *in.object;
            // One build call may not write one structure twice (VUID-vkCmdBuildAccelerationStructuresKHR-
            // dstAccelerationStructure-03698): a repeated object is rejected, the first one is refit.
            bool repeated = false;
            for (const job& earlier : jobs_) repeated |= earlier.object == &obj;
            if (repeated) {
                out.emplace_back(make_error(errc::invalid_argument, what + ": the same BLAS appears twice in one batch"));
                continue;
            }
            if ((obj.flags & VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR) == 0) {
                out.emplace_back(make_error(errc::update_not_allowed, what + ": the BLAS was built without allow_update"));
                continue;
            }
            if (auto v = validator_.check(in.surfaces, what); !v) {
                out.emplace_back(std::move(v).error());
                continue;
            }
            job j;
            j.output = i;
            j.object = &obj;
            j.first_geometry = static_cast<std::uint32_t>(geometries_.size());
            j.topology = append_geometries(in.surfaces);
            j.geometry_count = static_cast<std::uint32_t>(geometries_.size()) - j.first_geometry;
            if (j.topology != obj.topology_hash) {
                geometries_.resize(j.first_geometry);
                ranges_.resize(j.first_geometry);
                counts_.resize(j.first_geometry);
                out.emplace_back(make_error(errc::update_not_allowed,
                                            what + ": the surfaces differ from the build (triangle counts, formats, "
                                                   "index types, max_vertex or opacity); rebuild instead"));
                continue;
            }
            j.info = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(
                VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
            j.info.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
            j.info.flags = obj.flags;
            const bool rebuild = info_.rebuild_after_updates > 0 && obj.update_count >= info_.rebuild_after_updates;
            if (rebuild) {
                j.info.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
                j.scratch_size = obj.build_scratch_size;
                // A compacted structure is too small for a full build: a full-size one is made once the scratch
                // is placed (so that a scratch failure leaves the object untouched).
                j.needs_fresh = obj.size < obj.build_size;
                j.info.dstAccelerationStructure = obj.handle;
            } else {
                j.info.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR;
                j.info.srcAccelerationStructure = obj.handle;
                j.info.dstAccelerationStructure = obj.handle;
                j.scratch_size = obj.update_scratch_size;
            }
            out.emplace_back(rebuild ? blas_refit_outcome::rebuilt : blas_refit_outcome::updated);
            jobs_.push_back(j);
        }
        if (jobs_.empty()) return out;
        if (auto s = place_scratch(frame, ring); !s) {
            for (const job& j : jobs_) out[j.output] = rtas::error(s.error());
            jobs_.clear();
            return out;
        }
        for (job& j : jobs_) {
            if (!j.needs_fresh) continue;
            blas_object& obj = *j.object;
            blas_object fresh = obj;
            if (auto c = create_structure(fresh, obj.build_size, "blas refit " + std::to_string(j.output)); !c) {
                out[j.output] = std::move(c).error();
                j.skip = true;
                continue;
            }
            detail::retire_to(ring, garbage{obj.handle, obj.storage, VK_NULL_HANDLE}, frame);
            obj.handle = fresh.handle;
            obj.address = fresh.address;
            obj.storage = fresh.storage;
            obj.size = fresh.size;
            obj.compacted = false;
            j.info.dstAccelerationStructure = obj.handle;
        }
        record_batch(cmd, true);
        for (const job& j : jobs_) {
            if (j.skip) continue;
            blas_object& obj = *j.object;
            obj.built_frame = frame;
            if (j.info.mode == VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR) {
                obj.update_count = 0;
                ++stats_.rebuilds;
            } else {
                ++obj.update_count;
                ++stats_.updates;
            }
        }
        jobs_.clear();
        return out;
    }

    // Non-blocking compaction, once per frame. For each object with a pending query (compaction_query >= 0) whose
    // build frame has completed (built_frame <= completed), reads the compacted size with vkGetQueryPoolResults
    // (VK_QUERY_RESULT_64_BIT, no WAIT: VK_NOT_READY leaves it for the next frame); if it saves at least
    // min_compaction_saving, records vkCmdCopyAccelerationStructureKHR(MODE_COMPACT) into a new structure, swaps
    // it into *objects[i] and retires the original into `ring` at `frame` (the copy reads it in this frame; TLAS
    // of earlier frames reference it). At most max_compactions_per_frame copies; one barrier (AS write -> AS read)
    // after the copies. Call it before this frame's TLAS is packed so that the TLAS uses the new addresses.
    // Null pointers and objects without a pending query are ignored.
    template <garbage_ring Ring>
    blas_compaction_report record_compactions(VkCommandBuffer cmd, std::span<blas_object* const> objects,
                                              std::uint64_t frame, std::uint64_t completed, Ring& ring) {
        RTAS_ASSERT(d_ != nullptr, "blas_builder used before create()");
        const dispatch& d = *d_;
        blas_compaction_report rep;
        for (blas_object* const& p : objects) {
            if (p == nullptr || !*p || p->compaction_query < 0) continue;
            blas_object& obj = *p;
            if (obj.built_frame > completed) {
                ++rep.not_ready;
                continue;
            }
            if (rep.recorded >= info_.max_compactions_per_frame) {
                ++rep.deferred;
                continue;
            }
            std::uint64_t compacted_size = 0;
            const VkResult qr = d.GetQueryPoolResults(d.device, query_pool_, static_cast<std::uint32_t>(obj.compaction_query),
                                                      1, sizeof(compacted_size), &compacted_size, sizeof(compacted_size),
                                                      VK_QUERY_RESULT_64_BIT);
            if (qr == VK_NOT_READY) {
                ++rep.not_ready;
                continue;
            }
            if (qr != VK_SUCCESS) {
                ++rep.failed;
                rep.last_error = make_vk_error(qr, "blas_builder::record_compactions: vkGetQueryPoolResults failed");
                rep.last_error_object = static_cast<std::size_t>(&p - objects.data());
                continue;
            }
            if (compacted_size == 0 || compacted_size > obj.size || obj.size - compacted_size < info_.min_compaction_saving) {
                release_slot(obj);
                ++rep.skipped;
                continue;
            }
            blas_object fresh = obj;
            if (auto c = create_structure(fresh, compacted_size, "blas compaction"); !c) {
                ++rep.failed;
                rep.last_error = std::move(c).error();
                rep.last_error_object = static_cast<std::size_t>(&p - objects.data());
                continue;
            }
            auto ci = make_info<VkCopyAccelerationStructureInfoKHR>(VK_STRUCTURE_TYPE_COPY_ACCELERATION_STRUCTURE_INFO_KHR);
            ci.src = obj.handle;
            ci.dst = fresh.handle;
            ci.mode = VK_COPY_ACCELERATION_STRUCTURE_MODE_COMPACT_KHR;
            d.CmdCopyAccelerationStructureKHR(cmd, &ci);
            release_slot(obj);
            rep.bytes_before += obj.size;
            rep.bytes_after += fresh.size;
            detail::retire_to(ring, garbage{obj.handle, obj.storage, VK_NULL_HANDLE}, frame);
            fresh.compaction_query = -1;
            fresh.compacted = true;
            fresh.built_frame = frame;
            obj = fresh;
            ++rep.recorded;
        }
        if (rep.recorded > 0) {
            post_barrier(cmd);
            stats_.compactions += rep.recorded;
            stats_.compaction_bytes_saved += rep.bytes_saved();
        }
        return rep;
    }

    // Gives an object back: releases its query slot and retires its structure and storage into `ring` at `frame`
    // (the last frame that may use it, e.g. through a TLAS). The object is reset to empty. Empty objects are ignored.
    template <garbage_ring Ring>
    void retire(blas_object& object, std::uint64_t frame, Ring& ring) {
        if (!object) return;
        release_slot(object);
        detail::retire_to(ring, garbage{object.handle, object.storage, VK_NULL_HANDLE}, frame);
        object = blas_object{};
    }

    // Hands the scratch buffer and the query pool to `ring` at `frame` (shutdown or re-creation without an idle
    // wait). Pending compaction queries are lost (their objects keep working uncompacted: compaction_query is not
    // cleared on them, so call this only when those objects are retired too or never compacted). The builder is
    // empty afterwards: create a new one to build again.
    template <garbage_ring Ring>
    void release(std::uint64_t frame, Ring& ring) {
        if (scratch_) detail::retire_to(ring, garbage{VK_NULL_HANDLE, scratch_, VK_NULL_HANDLE}, frame);
        if (query_pool_ != VK_NULL_HANDLE) detail::retire_to(ring, garbage{VK_NULL_HANDLE, allocation{}, query_pool_}, frame);
        scratch_ = {};
        scratch_size_ = 0;
        query_pool_ = VK_NULL_HANDLE;
        free_slots_.clear();
        d_ = nullptr;
    }

    // Scratch ranges of the builds of the last recorded batch, in batch order (for tests: disjoint and aligned).
    std::span<const blas_scratch_range> last_scratch_ranges() const noexcept { return scratch_ranges_; }
    // The scratch allocation now in use (its address is aligned to scratch_alignment()).
    const allocation& scratch() const noexcept { return scratch_; }
    // minAccelerationStructureScratchOffsetAlignment of the device.
    VkDeviceSize scratch_alignment() const noexcept { return scratch_alignment_; }
    VkQueryPool query_pool() const noexcept { return query_pool_; }
    const blas_builder_create_info& create_info() const noexcept { return info_; }

    blas_builder_stats stats() const noexcept {
        blas_builder_stats s = stats_;
        s.scratch_capacity = scratch_size_;
        s.compaction_queries_in_use = info_.compaction_query_capacity - static_cast<std::uint32_t>(free_slots_.size());
        if (query_pool_ == VK_NULL_HANDLE) s.compaction_queries_in_use = 0;
        return s;
    }

private:
    struct job {
        std::size_t output = 0;
        blas_object* object = nullptr; // refits
        VkAccelerationStructureBuildGeometryInfoKHR info{};
        std::uint32_t first_geometry = 0;
        std::uint32_t geometry_count = 0;
        std::uint64_t topology = 0;
        VkDeviceSize scratch_size = 0;
        bool needs_fresh = false; // refit: rebuild of a compacted object into a new full-size structure
        bool skip = false;        // dropped after its scratch was placed (its range stays unused)
    };

    // Appends one geometry per surface with triangles; returns the topology hash.
    std::uint64_t append_geometries(std::span<const surface_desc> surfaces) {
        std::uint64_t h = 0x9e3779b97f4a7c15ull;
        auto mix = [&h](std::uint64_t v) { h = rtas::detail::mix64(h ^ (v + 0x9e3779b97f4a7c15ull + (h << 6) + (h >> 2))); };
        for (const surface_desc& sd : surfaces) {
            if (sd.triangle_count == 0) continue;
            auto g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
            g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
            g.flags = sd.opaque ? VK_GEOMETRY_OPAQUE_BIT_KHR : VK_GEOMETRY_NO_DUPLICATE_ANY_HIT_INVOCATION_BIT_KHR;
            auto& t = g.geometry.triangles;
            t.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR;
            t.vertexFormat = sd.vertex_format;
            t.vertexData.deviceAddress = sd.vertex_address;
            t.vertexStride = sd.vertex_stride;
            t.maxVertex = sd.max_vertex;
            t.indexType = sd.index == index_type::u16   ? VK_INDEX_TYPE_UINT16
                          : sd.index == index_type::u32 ? VK_INDEX_TYPE_UINT32
                                                        : VK_INDEX_TYPE_NONE_KHR;
            t.indexData.deviceAddress = sd.index == index_type::none ? 0 : sd.index_address;
            geometries_.push_back(g);
            ranges_.push_back(VkAccelerationStructureBuildRangeInfoKHR{sd.triangle_count, 0, 0, 0});
            counts_.push_back(sd.triangle_count);
            mix(sd.triangle_count);
            mix(sd.max_vertex);
            mix(static_cast<std::uint64_t>(sd.vertex_format));
            mix(static_cast<std::uint64_t>(sd.index));
            mix(sd.opaque ? 1u : 0u);
        }
        return h;
    }

    VkAccelerationStructureBuildSizesInfoKHR query_sizes(job& j) {
        const dispatch& d = *d_;
        j.info.geometryCount = j.geometry_count;
        j.info.pGeometries = geometries_.data() + j.first_geometry;
        auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &j.info,
                                                counts_.data() + j.first_geometry, &sizes);
        j.info.pGeometries = nullptr; // geometries_ may still move; fixed up in record_batch
        return sizes;
    }

    // Allocates storage and creates a BLAS of `size` bytes into obj (handle, address, storage, size).
    result<void> create_structure(blas_object& obj, VkDeviceSize size, const std::string& what) {
        auto c = detail::create_structure(*d_, *alloc_, size, VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR, what);
        if (!c) return std::move(c).error();
        obj.handle = c->handle;
        obj.address = c->address;
        obj.storage = c->storage;
        obj.size = c->size;
        return {};
    }

    // For objects never used by the GPU (nothing was recorded).
    void destroy_structure_now(blas_object& obj) {
        const dispatch& d = *d_;
        if (obj.handle != VK_NULL_HANDLE) d.DestroyAccelerationStructureKHR(d.device, obj.handle, d.allocation_callbacks);
        if (obj.storage) alloc_->free(obj.storage);
        obj = blas_object{};
    }

    void release_slot(blas_object& obj) {
        if (obj.compaction_query >= 0 && query_pool_ != VK_NULL_HANDLE) free_slots_.push_back(obj.compaction_query);
        obj.compaction_query = -1;
    }

    void begin_batch() {
        jobs_.clear();
        geometries_.clear();
        ranges_.clear();
        counts_.clear();
    }


    // Gives every job its scratch range; grows the scratch buffer if the batch needs more.
    template <class Ring>
    result<void> place_scratch(std::uint64_t frame, Ring& ring) {
        scratch_ranges_.clear();
        VkDeviceSize cursor = 0;
        for (const job& j : jobs_) {
            const VkDeviceSize off = rtas::detail::align_up(cursor, scratch_alignment_);
            scratch_ranges_.push_back({off, j.scratch_size, 0});
            cursor = off + std::max<VkDeviceSize>(j.scratch_size, 1);
        }
        if (cursor > scratch_size_) {
            const VkDeviceSize want = std::max({cursor, scratch_size_ * 2, info_.initial_scratch_size});
            auto s = alloc_->allocate({want, scratch_alignment_, memory_kind::scratch});
            if (!s) {
                scratch_ranges_.clear();
                rtas::error e = std::move(s).error();
                e.message = "blas_builder: scratch of " + std::to_string(want) + " bytes: " + e.message;
                return e;
            }
            if (scratch_) detail::retire_to(ring, garbage{VK_NULL_HANDLE, scratch_, VK_NULL_HANDLE}, frame);
            scratch_ = *s;
            scratch_size_ = want;
            ++stats_.scratch_growths;
        }
        for (blas_scratch_range& r : scratch_ranges_) r.address = scratch_.address + r.offset;
        return {};
    }

    // Barrier, one build call for every job, barrier.
    void record_batch(VkCommandBuffer cmd, bool refit) {
        const dispatch& d = *d_;
        infos_.clear();
        range_ptrs_.clear();
        for (std::size_t k = 0; k < jobs_.size(); ++k) {
            job& j = jobs_[k];
            if (j.skip) continue;
            j.info.geometryCount = j.geometry_count;
            j.info.pGeometries = geometries_.data() + j.first_geometry;
            j.info.scratchData.deviceAddress = scratch_ranges_[k].address;
            infos_.push_back(j.info);
            range_ptrs_.push_back(ranges_.data() + j.first_geometry);
        }
        if (infos_.empty()) return;
        // Scratch reuse across batches and frames (build writes -> build writes), and for refits whatever earlier
        // work reads the BLAS or writes its vertices.
        // Builds also wait for GPU writes of their input data (input_src_*): build inputs are read as SHADER_READ at
        // the AS-build stage.
        auto pre = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        pre.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR |
                            (refit ? info_.refit_src_access : info_.input_src_access);
        pre.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR |
                            VK_ACCESS_SHADER_READ_BIT;
        const VkPipelineStageFlags src_stage =
            VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR | (refit ? info_.refit_src_stages : info_.input_src_stages);
        d.CmdPipelineBarrier(cmd, src_stage, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &pre, 0,
                             nullptr, 0, nullptr);
        d.CmdBuildAccelerationStructuresKHR(cmd, static_cast<std::uint32_t>(infos_.size()), infos_.data(), range_ptrs_.data());
        post_barrier(cmd);
        ++stats_.batches;
    }

    // AS writes -> AS reads at the AS-build stage (TLAS builds, copies, property queries).
    void post_barrier(VkCommandBuffer cmd) {
        const dispatch& d = *d_;
        auto post = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        post.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
        post.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
        d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                             VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &post, 0, nullptr, 0, nullptr);
    }

    void destroy_now() {
        if (d_ == nullptr) return;
        const dispatch& d = *d_;
        if (query_pool_ != VK_NULL_HANDLE) d.DestroyQueryPool(d.device, query_pool_, d.allocation_callbacks);
        if (scratch_) alloc_->free(scratch_);
        query_pool_ = VK_NULL_HANDLE;
        scratch_ = {};
        scratch_size_ = 0;
        d_ = nullptr;
    }

    void swap(basic_blas_builder& o) noexcept {
        std::swap(d_, o.d_);
        std::swap(alloc_, o.alloc_);
        std::swap(info_, o.info_);
        std::swap(scratch_alignment_, o.scratch_alignment_);
        std::swap(validator_, o.validator_);
        std::swap(query_pool_, o.query_pool_);
        std::swap(free_slots_, o.free_slots_);
        std::swap(scratch_, o.scratch_);
        std::swap(scratch_size_, o.scratch_size_);
        std::swap(stats_, o.stats_);
        std::swap(jobs_, o.jobs_);
        std::swap(geometries_, o.geometries_);
        std::swap(ranges_, o.ranges_);
        std::swap(counts_, o.counts_);
        std::swap(infos_, o.infos_);
        std::swap(range_ptrs_, o.range_ptrs_);
        std::swap(scratch_ranges_, o.scratch_ranges_);
    }

    const dispatch* d_ = nullptr;
    Allocator* alloc_ = nullptr;
    blas_builder_create_info info_{};
    VkDeviceSize scratch_alignment_ = 1;
    surface_validator validator_{};
    VkQueryPool query_pool_ = VK_NULL_HANDLE;
    std::vector<std::int32_t> free_slots_;
    allocation scratch_{};
    VkDeviceSize scratch_size_ = 0;
    blas_builder_stats stats_{};
    // Per-batch working storage, kept to avoid host allocations in steady state.
    std::vector<job> jobs_;
    std::vector<VkAccelerationStructureGeometryKHR> geometries_;
    std::vector<VkAccelerationStructureBuildRangeInfoKHR> ranges_;
    std::vector<std::uint32_t> counts_;
    std::vector<VkAccelerationStructureBuildGeometryInfoKHR> infos_;
    std::vector<const VkAccelerationStructureBuildRangeInfoKHR*> range_ptrs_;
    std::vector<blas_scratch_range> scratch_ranges_;
};

using blas_builder = basic_blas_builder<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_BLAS_BUILDER_HPP
