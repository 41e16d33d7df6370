#ifndef RTAS_VULKAN_BLAS_BUILDER_HPP
#define RTAS_VULKAN_BLAS_BUILDER_HPP

// Batched bottom-level acceleration-structure builds recorded into the caller's command buffer.
//
//   record_builds       one vkCmdBuildAccelerationStructuresKHR for a whole batch of new BLAS, one persistent
//                       scratch buffer with each build at its own aligned offset, one barrier before and one after;
//                       the results returned, or appended to the caller's vector (kept across batches: no allocation)
//   record_refits       MODE_UPDATE (src = dst) of deformable BLAS, with a full rebuild every N updates
//   record_compactions  non-blocking compaction (basic_blas_compactor, rtas/vulkan/blas_compactor.hpp): polls the
//                       compacted-size queries of earlier batches, copies ready ones with MODE_COMPACT
//   retire              hands an object back to the engine's deferred-delete ring
//
// The builder never submits, never waits on a fence and never idles a queue. It never destroys anything the GPU may
// still use: whatever it drops goes to a garbage_ring (e.g. rtas::basic_deferred_delete<garbage,
// garbage_deleter<A>>) with the frame value passed in. `frame` is the value whose completion means the command
// buffer being recorded has finished executing (the value the engine will later pass as `completed`). Inputs are
// checked by rtas::surface_validator with this device's limits, the same rules the cache applies at request time.
//
// Steady state (refits, builds that fit the scratch buffer) makes no Vulkan allocation and creates no Vulkan
// object other than the new acceleration structures themselves; the scratch buffer grows only when a batch needs
// more, and the query pool is created once. Not thread-safe: one recording thread.
//
// The types (inputs, objects, reports, create_info, stats) are in rtas/vulkan/blas_types.hpp; this header includes
// them and every other piece, and is the one to include.

#include <charconv>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/acceleration_structure.hpp"
#include "rtas/vulkan/blas_batch.hpp"
#include "rtas/vulkan/blas_compactor.hpp"
#include "rtas/vulkan/blas_types.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/device_limits.hpp"

namespace rtas::vk {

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
        b.s_.d = &d;
        b.s_.alloc = &alloc;
        b.s_.info = info;
        b.s_.validator = surface_validator(query_surface_limits(d));
        auto compactor = basic_blas_compactor<Allocator>::create(d, alloc, info);
        if (!compactor) return std::move(compactor).error();
        b.s_.compactor = std::move(*compactor);
        auto batch = detail::blas_batch<Allocator>::create(d, alloc, info.initial_scratch_size);
        if (!batch) return std::move(batch).error();
        b.s_.batch = std::move(*batch);
        return b;
    }

    basic_blas_builder() = default;
    basic_blas_builder(const basic_blas_builder&) = delete;
    basic_blas_builder& operator=(const basic_blas_builder&) = delete;
    basic_blas_builder(basic_blas_builder&& o) noexcept : s_(std::exchange(o.s_, state{})) {}
    // Not noexcept: destroying this builder's resources gives its scratch back to the allocator, which may allocate
    // (block_allocator::free keeps a sorted free list); std::bad_alloc then propagates.
    basic_blas_builder& operator=(basic_blas_builder&& o) {
        if (this != &o) s_ = std::exchange(o.s_, state{});
        return *this;
    }
    // Destroys the query pool and frees the scratch at once: the device must no longer use them (after the engine's
    // device-idle wait at shutdown). Objects handed out are the caller's and are not touched.
    ~basic_blas_builder() = default;

    // Checks one input without recording anything, by the rules of rtas::surface_validator with this device's
    // limits (the same the cache applies at request time). Errors name "blas input <index>" and the surface.
    result<void> validate(const blas_build_input& input, std::size_t index = 0) const {
        if (const surface_fault f = s_.validator.find(input.surfaces))
            return s_.validator.explain(f, input.surfaces, input_name(build_prefix, index).view());
        return {};
    }
    // The validator with this device's limits (hand it to the cache: blas_cache::set_surface_limits).
    const surface_validator& validator() const noexcept { return s_.validator; }

    // Records one batch of new BLAS into cmd: [query resets] barrier, one vkCmdBuildAccelerationStructuresKHR,
    // barrier (AS write -> AS read at the AS-build stage, for TLAS builds, copies and the compaction queries),
    // [compacted-size query writes]. Returns one result per input, in order: a bad input fails alone with its
    // error while the others build. Nothing is recorded when no input is valid. When the scratch buffer must grow,
    // the old one is retired into `ring` at `frame`. The vertex and index data must be written and visible to the
    // AS-build stage before cmd reaches the build (host writes before submit are; GPU writes are waited for as
    // input_src_stages / input_src_access say).
    template <garbage_ring Ring>
    std::vector<result<blas_object>> record_builds(VkCommandBuffer cmd, std::span<const blas_build_input> inputs,
                                                   std::uint64_t frame, Ring& ring) {
        std::vector<result<blas_object>> out;
        record_builds(cmd, inputs, frame, ring, out);
        return out;
    }
    // The same, with the results appended to `out` (one per input, in order, after what `out` already holds, which
    // is not touched) instead of returned in a new vector. A caller that keeps `out` from batch to batch and clears
    // it once it has taken the objects makes no host allocation for the results in steady state. (A fresh vector
    // of a batch's results is a heap allocation of over a kilobyte, which glibc's malloc serves only after merging
    // every small block freed since the last such request, the driver's destroyed objects included.)
    template <garbage_ring Ring>
    void record_builds(VkCommandBuffer cmd, std::span<const blas_build_input> inputs, std::uint64_t frame, Ring& ring,
                       std::vector<result<blas_object>>& out) {
        RTAS_ASSERT(s_.d != nullptr, "blas_builder used before create()");
        const std::size_t base = out.size();
        auto add = [&](std::size_t i, blas_object& obj) { return add_build(inputs[i], i, frame, obj); };
        // On failure nothing was recorded: the new structures were never used by the GPU and go at once.
        auto undo = [&](const detail::blas_job& j) { destroy_unused(*out[base + j.output]); };
        if (!s_.batch.fill(out, inputs.size(), add, undo, frame, ring)) return;
        for (const detail::blas_job& j : s_.batch.jobs()) s_.compactor.record_reset(cmd, *out[base + j.output]);
        s_.batch.record(cmd, s_.info.input_src_stages, s_.info.input_src_access);
        for (const detail::blas_job& j : s_.batch.jobs()) s_.compactor.record_size_query(cmd, *out[base + j.output]);
        s_.builds += s_.batch.jobs().size();
    }

    // Records one batch of refits: barrier (refit_src_stages -> AS build), one vkCmdBuildAccelerationStructuresKHR
    // holding a MODE_UPDATE (src = dst, updateScratchSize) per object, or a full MODE_BUILD when the object reached
    // rebuild_after_updates refits, then the AS write -> AS read barrier. Objects are updated in place (update_count,
    // built_frame; a compacted object is always rebuilt, never updated: it gets a new full-size structure, its old
    // one retired into `ring` at `frame`, so its address changes: the TLAS must be built with the new one). A refit
    // object gives up a compaction still pending (its query measured the old build). Any TLAS that references a
    // refit BLAS must be rebuilt or updated after this. Errors per input: invalid_argument (null or empty object, the
    // same object twice, bad surfaces), update_not_allowed (no ALLOW_UPDATE, changed topology).
    template <garbage_ring Ring>
    std::vector<result<blas_refit_outcome>> record_refits(VkCommandBuffer cmd, std::span<const blas_refit_input> inputs,
                                                          std::uint64_t frame, Ring& ring) {
        std::vector<result<blas_refit_outcome>> out;
        record_refits(cmd, inputs, frame, ring, out);
        return out;
    }
    // The same, with the results appended to `out` after what it already holds (untouched), as record_builds'
    // appending overload does: a caller that refits every frame and keeps `out` makes no allocation for them.
    template <garbage_ring Ring>
    void record_refits(VkCommandBuffer cmd, std::span<const blas_refit_input> inputs, std::uint64_t frame, Ring& ring,
                       std::vector<result<blas_refit_outcome>>& out) {
        RTAS_ASSERT(s_.d != nullptr, "blas_builder used before create()");
        const std::size_t base = out.size();
        auto add = [&](std::size_t i, blas_refit_outcome& o) { return add_refit(inputs[i], i, o); };
        auto undo = [](const detail::blas_job&) {}; // no object is changed before the scratch is placed
        if (!s_.batch.fill(out, inputs.size(), add, undo, frame, ring)) return;
        for (detail::blas_job& j : s_.batch.jobs())
            if (j.needs_fresh)
                if (auto fresh = give_full_size(j, frame, ring); !fresh) {
                    out[base + j.output] = std::move(fresh).error();
                    j.skip = true;
                }
        s_.batch.record(cmd, s_.info.refit_src_stages, s_.info.refit_src_access);
        for (const detail::blas_job& j : s_.batch.jobs())
            if (!j.skip) count_refit(j, frame);
    }

    // Non-blocking compaction, once per frame: basic_blas_compactor::record_compactions (read its contract). Call it
    // before this frame's TLAS is packed so that the TLAS uses the new addresses.
    template <garbage_ring Ring>
    blas_compaction_report record_compactions(VkCommandBuffer cmd, std::span<blas_object* const> objects,
                                              std::uint64_t frame, std::uint64_t completed, Ring& ring) {
        RTAS_ASSERT(s_.d != nullptr, "blas_builder used before create()");
        return s_.compactor.record_compactions(cmd, objects, frame, completed, ring);
    }

    // Gives an object back: releases its query slot and retires its structure and storage into `ring` at `frame`
    // (the last frame that may use it, e.g. through a TLAS). The object is reset to empty. Empty objects are ignored.
    template <garbage_ring Ring>
    void retire(blas_object& object, std::uint64_t frame, Ring& ring) {
        if (!object) return;
        s_.compactor.release_slot(object);
        detail::retire_to(ring, garbage{object.handle, object.storage, VK_NULL_HANDLE}, frame);
        object = blas_object{};
    }

    // Scratch ranges of the builds of the last recorded batch, in batch order (for tests: disjoint and aligned).
    std::span<const blas_scratch_range> last_scratch_ranges() const noexcept { return s_.batch.scratch_ranges(); }
    // The scratch allocation now in use (its address is aligned to scratch_alignment()).
    const allocation& scratch() const noexcept { return s_.batch.scratch(); }
    // minAccelerationStructureScratchOffsetAlignment of the device.
    VkDeviceSize scratch_alignment() const noexcept { return s_.batch.scratch_alignment(); }
    VkQueryPool query_pool() const noexcept { return s_.compactor.query_pool(); }
    const blas_builder_create_info& create_info() const noexcept { return s_.info; }

    blas_builder_stats stats() const noexcept {
        const blas_compactor_stats c = s_.compactor.stats();
        blas_builder_stats st;
        st.batches = s_.batch.batches();
        st.builds = s_.builds;
        st.updates = s_.updates;
        st.rebuilds = s_.rebuilds;
        st.compactions = c.compactions;
        st.compaction_bytes_saved = c.bytes_saved;
        st.scratch_growths = s_.batch.scratch_growths();
        st.scratch_capacity = s_.batch.scratch_capacity();
        st.compaction_queries_in_use = c.queries_in_use;
        st.compaction_queries_exhausted = c.queries_exhausted;
        st.compactions_given_up = c.given_up;
        return st;
    }

private:
    // One build input into the batch, into `obj` (a value-initialised object where the result lies): validated,
    // sized, its structure created, a query slot taken when it asks for compaction. A failure leaves the batch and
    // the allocator as they were (obj is then overwritten by the error).
    result<void> add_build(const blas_build_input& in, std::size_t index, std::uint64_t frame, blas_object& obj) {
        if (auto v = validate(in, index); !v) return v;
        VkBuildAccelerationStructureFlagsKHR flags = in.prefer_fast_build
                                                         ? VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_BUILD_BIT_KHR
                                                         : VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
        if (in.allow_compaction) flags |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_COMPACTION_BIT_KHR;
        if (in.allow_update) flags |= VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR;
        detail::blas_job& j = s_.batch.open(index, in.surfaces, flags, VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR);
        const auto sizes = s_.batch.sizes(j);
        if (s_.d->SetDebugUtilsObjectNameEXT != nullptr && !in.name.empty()) obj.name = in.name;
        if (auto c = create_structure(obj, sizes.accelerationStructureSize, build_prefix, index); !c) {
            s_.batch.discard(j);
            return c;
        }
        obj.flags = flags;
        obj.geometry_count = j.geometry_count;
        obj.primitive_count = j.primitive_count;
        obj.topology_hash = j.topology;
        obj.build_size = sizes.accelerationStructureSize;
        obj.build_scratch_size = sizes.buildScratchSize;
        obj.update_scratch_size = sizes.updateScratchSize;
        if (in.allow_compaction) obj.compaction_query = s_.compactor.acquire_slot();
        obj.built_frame = frame;
        s_.batch.info(j).dstAccelerationStructure = obj.handle;
        j.scratch_size = sizes.buildScratchSize;
        s_.batch.add(j);
        return {};
    }

    // The refit-only rules (the surfaces themselves go through the validator).
    result<void> check_refit(const blas_refit_input& in, std::size_t index) {
        auto fail = [&](errc code, std::string_view problem) { return input_error(code, refit_prefix, index, problem); };
        if (in.object == nullptr || !*in.object) return fail(errc::invalid_argument, ": object is null or empty");
        // One build call may not write one structure twice (VUID-vkCmdBuildAccelerationStructuresKHR-
        // dstAccelerationStructure-03698): a repeated object is rejected, the first one is refit.
        for (const detail::blas_job& earlier : s_.batch.jobs())
            if (earlier.object == in.object) return fail(errc::invalid_argument, ": the same BLAS appears twice in one batch");
        if ((in.object->flags & VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR) == 0)
            return fail(errc::update_not_allowed, ": the BLAS was built without allow_update");
        if (const surface_fault f = s_.validator.find(in.surfaces))
            return s_.validator.explain(f, in.surfaces, input_name(refit_prefix, index).view());
        return {};
    }

    // One refit input into the batch: an update, or a full build once rebuild_after_updates refits are reached or
    // when the object was compacted. A failure leaves the batch as it was; the object is not touched until the batch
    // is recorded.
    result<void> add_refit(const blas_refit_input& in, std::size_t index, blas_refit_outcome& outcome) {
        if (auto c = check_refit(in, index); !c) return c;
        blas_object& obj = *in.object;
        // An update writes its destination as a build does: a compacted structure is smaller than the
        // accelerationStructureSize both need (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03675), so it is
        // rebuilt into a full-size one instead.
        const bool compacted = obj.size < obj.build_size;
        const bool rebuild =
            compacted || (s_.info.rebuild_after_updates > 0 && obj.update_count >= s_.info.rebuild_after_updates);
        detail::blas_job& j = s_.batch.open(index, in.surfaces, obj.flags,
                                           rebuild ? VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR
                                                   : VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR);
        if (j.topology != obj.topology_hash) {
            s_.batch.discard(j);
            return input_error(errc::update_not_allowed, refit_prefix, index,
                               ": the surfaces differ from the build (triangle counts, formats, index types, "
                               "max_vertex or opacity); rebuild instead");
        }
        j.object = &obj;
        s_.batch.info(j).dstAccelerationStructure = obj.handle;
        if (rebuild) {
            j.scratch_size = obj.build_scratch_size;
            // A full-size structure is made for a compacted one once the scratch is placed (so that a scratch
            // failure leaves the object untouched).
            j.needs_fresh = compacted;
        } else {
            s_.batch.info(j).srcAccelerationStructure = obj.handle;
            j.scratch_size = obj.update_scratch_size;
        }
        s_.batch.add(j);
        outcome = rebuild ? blas_refit_outcome::rebuilt : blas_refit_outcome::updated;
        return {};
    }

    // A rebuild of a compacted object: a new full-size structure replaces its own, which is retired into `ring`.
    template <class Ring>
    result<void> give_full_size(detail::blas_job& j, std::uint64_t frame, Ring& ring) {
        blas_object& obj = *j.object;
        blas_object fresh = obj;
        if (auto c = create_structure(fresh, obj.build_size, refit_prefix, j.output); !c) return c;
        detail::retire_to(ring, garbage{obj.handle, obj.storage, VK_NULL_HANDLE}, frame);
        obj.handle = fresh.handle;
        obj.address = fresh.address;
        obj.storage = fresh.storage;
        obj.size = fresh.size;
        obj.compacted = false;
        s_.batch.info(j).dstAccelerationStructure = obj.handle;
        return {};
    }

    void count_refit(const detail::blas_job& j, std::uint64_t frame) {
        blas_object& obj = *j.object;
        obj.built_frame = frame;
        // A pending compacted-size query measured the build before this refit: a copy sized by it could be too
        // small for what the structure holds now, so the object gives up its compaction. (The slot's next user
        // resets it in a later submission on the queue that builds, after the old write.)
        s_.compactor.release_slot(obj);
        if (s_.batch.info(j).mode == VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR) {
            obj.update_count = 0;
            ++s_.rebuilds;
        } else {
            ++obj.update_count;
            ++s_.updates;
        }
    }

    // "blas input <index>" / "blas refit <index>" in a fixed buffer, made only when an error names the input: a
    // valid input formats nothing.
    static constexpr std::string_view build_prefix = "blas input ";
    static constexpr std::string_view refit_prefix = "blas refit ";
    struct input_name {
        char text[40];
        std::size_t size = 0;
        input_name(std::string_view prefix, std::size_t index) noexcept {
            prefix.copy(text, prefix.size());
            size = static_cast<std::size_t>(std::to_chars(text + prefix.size(), text + sizeof text, index).ptr - text);
        }
        std::string_view view() const noexcept { return {text, size}; }
    };

    // An error naming the input: "<prefix><index><problem>".
    static rtas::error input_error(errc code, std::string_view prefix, std::size_t index, std::string_view problem) {
        std::string m(input_name(prefix, index).view());
        m += problem;
        return make_error(code, std::move(m));
    }

    // Allocates storage and creates a BLAS of `size` bytes into obj (handle, address, storage, size), named
    // obj.name. The error message starts with `prefix` and `index` (formatted only on failure).
    result<void> create_structure(blas_object& obj, VkDeviceSize size, std::string_view prefix, std::size_t index) {
        detail::created_structure c;
        if (auto r = detail::create_structure(*s_.d, *s_.alloc, size, VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR, {},
                                              obj.name, c);
            !r) {
            rtas::error e = std::move(r).error();
            e.message.insert(0, input_name(prefix, index).view());
            return e;
        }
        obj.handle = c.handle;
        obj.address = c.address;
        obj.storage = c.storage;
        obj.size = c.size;
        return {};
    }

    // For objects never used by the GPU (nothing was recorded): slot released, structure and storage gone at once.
    void destroy_unused(blas_object& obj) {
        const dispatch& d = *s_.d;
        s_.compactor.release_slot(obj);
        if (obj.handle != VK_NULL_HANDLE) d.DestroyAccelerationStructureKHR(d.device, obj.handle, d.allocation_callbacks);
        if (obj.storage) s_.alloc->free(obj.storage);
        obj = blas_object{};
    }

    // Everything the builder owns, in one value so that a move takes all of it (the compactor and the batch move
    // their own resources).
    struct state {
        const dispatch* d = nullptr;
        Allocator* alloc = nullptr;
        blas_builder_create_info info{};
        surface_validator validator{};
        basic_blas_compactor<Allocator> compactor;
        detail::blas_batch<Allocator> batch;
        std::uint64_t builds = 0;
        std::uint64_t updates = 0;
        std::uint64_t rebuilds = 0;
    };
    state s_{};
};

using blas_builder = basic_blas_builder<block_allocator>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_BLAS_BUILDER_HPP
