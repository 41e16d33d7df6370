#ifndef RTAS_VULKAN_BLAS_BATCH_HPP
#define RTAS_VULKAN_BLAS_BATCH_HPP

// Internal: the machinery one batch of BLAS builds or refits shares, used by basic_blas_builder.
//
//   fill                  the steps every batch shares: forget the last batch, add each input (a bad one fails
//                         alone), place the scratch; if that fails, the rollback: each job's output gets the error
//                         and its undo runs
//   open / discard / add  open() appends a job (built in place) and its geometries; discard() takes them back
//                         (the input failed after open), add() keeps the job in the batch
//   sizes                 vkGetAccelerationStructureBuildSizesKHR of an open job
//   place_scratch         every job gets its own range of one persistent scratch buffer, at
//                         minAccelerationStructureScratchOffsetAlignment (VUID-vkCmdBuildAccelerationStructuresKHR-
//                         pInfos-03710); the buffer grows (the old one retired into the ring) only when a batch
//                         needs more, at least doubling
//   record                barrier, one vkCmdBuildAccelerationStructuresKHR for every job not skipped, barrier
// The storage is kept from batch to batch and sized to the largest batch seen (jobs and geometries are counted, not
// pushed: a slot is written field by field where it lies, never value-initialised and copied): no host allocation
// in steady state.
//
// Not part of the public API.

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
#include "rtas/detail/owned_state.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/blas_types.hpp"
#include "rtas/vulkan/device_limits.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk::detail {

// One build or refit of a batch (its build info is the batch's, blas_batch::info: the infos are the array the build
// call reads, written in place).
struct blas_job {
    std::size_t output = 0;         // index of its input (and result)
    blas_object* object = nullptr;  // the object it writes (for refits; builds find theirs through `output`)
    std::uint32_t first_geometry = 0;
    std::uint32_t geometry_count = 0;
    std::uint32_t primitive_count = 0;
    std::uint64_t topology = 0;     // hash of per-geometry counts, formats, index types, max_vertex, opacity
    VkDeviceSize scratch_size = 0;
    bool needs_fresh = false;       // refit: rebuild of a compacted object into a new full-size structure
    bool skip = false;              // dropped after its scratch was placed (its range stays unused)
};

template <allocator Allocator>
class blas_batch {
public:
    // Reads minAccelerationStructureScratchOffsetAlignment and reserves `initial_scratch_size` bytes of scratch
    // (none when 0). `d` and `alloc` must outlive the batch.
    static result<blas_batch> create(const dispatch& d, Allocator& alloc, VkDeviceSize initial_scratch_size) {
        blas_batch b;
        b.s_->d = &d;
        b.s_->alloc = &alloc;
        b.s_->initial_scratch_size = initial_scratch_size;
        const auto as_props = query_acceleration_structure_properties(d);
        b.s_->scratch_alignment = std::max<VkDeviceSize>(as_props.minAccelerationStructureScratchOffsetAlignment, 1);
        if (initial_scratch_size > 0) {
            auto s = alloc.allocate({initial_scratch_size, b.s_->scratch_alignment, memory_kind::scratch});
            if (!s) return std::move(s).error();
            b.s_->scratch = *s;
            b.s_->scratch_size = initial_scratch_size;
            ++b.s_->scratch_growths;
        }
        return b;
    }

    // Move-only; the state moves whole (rtas/detail/owned_state.hpp). Destruction and move assignment free the
    // scratch held at once: the device must no longer use it. Move assignment is not noexcept: giving the scratch
    // back to the allocator may allocate (block_allocator keeps a sorted free list); std::bad_alloc then propagates.
    blas_batch() = default;

    // A job for input `output` with one triangle geometry per surface (appended to the batch), its
    // topology hash and primitive count, and a BLAS build info of `flags` and `mode` (no structures set yet).
    // The job is written in place at the end of the batch; the reference stays valid until the next open(), and the
    // job is in the batch until discard() takes it back.
    blas_job& open(std::size_t output, std::span<const surface_desc> surfaces, VkBuildAccelerationStructureFlagsKHR flags,
                   VkBuildAccelerationStructureModeKHR mode) {
        state& s = st();
        if (s.job_count == s.jobs.size()) {
            const std::size_t n = std::max<std::size_t>(16, s.jobs.size() * 2);
            s.jobs.resize(n);
            s.infos.resize(n);
            s.range_ptrs.resize(n);
        }
        VkAccelerationStructureBuildGeometryInfoKHR& i = s.infos[s.job_count];
        blas_job& j = s.jobs[s.job_count++];
        j.output = output;
        j.object = nullptr;
        j.first_geometry = s.geometry_count;
        j.primitive_count = 0;
        j.topology = append_geometries(surfaces, j.primitive_count);
        j.geometry_count = s.geometry_count - j.first_geometry;
        j.scratch_size = 0;
        j.needs_fresh = false;
        j.skip = false;
        i.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR;
        i.pNext = nullptr;
        i.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
        i.flags = flags;
        i.mode = mode;
        i.srcAccelerationStructure = VK_NULL_HANDLE;
        i.dstAccelerationStructure = VK_NULL_HANDLE;
        i.geometryCount = 0;
        i.pGeometries = nullptr;
        i.ppGeometries = nullptr;
        i.scratchData.deviceAddress = 0;
        return j;
    }
    // Takes back the last job opened and its geometries (it must not have been added).
    void discard(const blas_job& j) {
        RTAS_ASSERT(s_->job_count > 0 && &j == &s_->jobs[s_->job_count - 1], "blas_batch::discard: not the job opened last");
        s_->geometry_count = j.first_geometry;
        --s_->job_count;
    }
    // Keeps the job opened last in the batch (it already is: open() placed it).
    void add(const blas_job& j) {
        RTAS_ASSERT(s_->job_count > 0 && &j == &s_->jobs[s_->job_count - 1], "blas_batch::add: not the job opened last");
        (void)j;
    }
    std::span<blas_job> jobs() noexcept { return {s_->jobs.data(), s_->job_count}; }
    // The build info of a job of this batch (its structures are the caller's to set).
    VkAccelerationStructureBuildGeometryInfoKHR& info(const blas_job& j) noexcept {
        const auto k = static_cast<std::size_t>(&j - s_->jobs.data());
        RTAS_ASSERT(k < s_->job_count, "blas_batch::info: not a job of this batch");
        return s_->infos[k];
    }

    // Build sizes of an open job (its geometries as appended by open()).
    VkAccelerationStructureBuildSizesInfoKHR sizes(const blas_job& j) {
        const dispatch& d = *s_->d;
        VkAccelerationStructureBuildGeometryInfoKHR& i = info(j);
        i.geometryCount = j.geometry_count;
        i.pGeometries = s_->geometries.data() + j.first_geometry;
        auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &i,
                                                s_->counts.data() + j.first_geometry, &sizes);
        i.pGeometries = nullptr; // the geometry storage may still move; set again in record()
        return sizes;
    }

    // Gives every job its scratch range; grows the scratch buffer if the batch needs more (the old one retired into
    // `ring` at `frame`). On failure nothing changed and the error names the size.
    template <class Ring>
    result<void> place_scratch(std::uint64_t frame, Ring& ring) {
        state& s = st();
        s.scratch_ranges.resize(s.job_count); // the same size as the last batch's: nothing to do
        VkDeviceSize cursor = 0;
        for (std::size_t k = 0; k < s.job_count; ++k) {
            const VkDeviceSize off = rtas::detail::align_up(cursor, s.scratch_alignment);
            s.scratch_ranges[k] = {off, s.jobs[k].scratch_size, 0};
            cursor = off + std::max<VkDeviceSize>(s.jobs[k].scratch_size, 1);
        }
        if (cursor > s.scratch_size) {
            const VkDeviceSize want = std::max({cursor, s.scratch_size * 2, s.initial_scratch_size});
            auto a = s.alloc->allocate({want, s.scratch_alignment, memory_kind::scratch});
            if (!a) {
                s.scratch_ranges.clear();
                rtas::error e = std::move(a).error();
                e.message = "blas_builder: scratch of " + std::to_string(want) + " bytes: " + e.message;
                return e;
            }
            if (s.scratch) retire_to(ring, garbage{VK_NULL_HANDLE, s.scratch, VK_NULL_HANDLE}, frame);
            s.scratch = *a;
            s.scratch_size = want;
            ++s.scratch_growths;
        }
        for (blas_scratch_range& r : s.scratch_ranges) r.address = s.scratch.address + r.offset;
        return {};
    }

    // Fills a batch of `count` inputs: forgets the last one; for each input a value-initialised T is appended to
    // `out` at out[base + i] (base: out's size on entry; what it held is not touched) and add(i, that T) fills it,
    // returning result<void> (a bad input fails alone: its result becomes the error; add opens and adds its job);
    // then place_scratch. `out` grows at least geometrically, so a vector kept and cleared between batches stops
    // allocating. Returns whether there is anything to record: false when no input was valid, or when the scratch
    // could not be had; then every added job's result gets that error after undo(job) ran (the batch's rollback),
    // and the batch is empty.
    template <class T, class Add, class Undo, class Ring>
    bool fill(std::vector<result<T>>& out, std::size_t count, Add&& add, Undo&& undo, std::uint64_t frame, Ring& ring) {
        const std::size_t base = out.size();
        if (out.capacity() - base < count) out.reserve(std::max(base + count, 2 * out.capacity()));
        begin();
        for (std::size_t i = 0; i < count; ++i) {
            result<T>& r = out.emplace_back(std::in_place);
            if (result<void> a = add(i, *r); !a) r = std::move(a).error();
        }
        if (s_->job_count == 0) return false;
        auto placed = place_scratch(frame, ring);
        if (placed) return true;
        for (blas_job& j : jobs()) {
            undo(j);
            out[base + j.output] = rtas::error(placed.error());
        }
        s_->job_count = 0;
        s_->geometry_count = 0;
        return false;
    }

    // Barrier (src_stages/src_access and earlier AS builds -> AS build), one build call for every job not skipped,
    // barrier (AS write -> AS read). Nothing when every job was skipped. Scratch must have been placed.
    void record(VkCommandBuffer cmd, VkPipelineStageFlags src_stages, VkAccessFlags src_access) {
        state& s = st();
        const dispatch& d = *s.d;
        bool skipped = false;
        for (std::size_t k = 0; k < s.job_count; ++k) {
            const blas_job& j = s.jobs[k];
            VkAccelerationStructureBuildGeometryInfoKHR& i = s.infos[k];
            i.geometryCount = j.geometry_count;
            i.pGeometries = s.geometries.data() + j.first_geometry;
            i.scratchData.deviceAddress = s.scratch_ranges[k].address;
            s.range_ptrs[k] = s.ranges.data() + j.first_geometry;
            skipped |= j.skip;
        }
        const VkAccelerationStructureBuildGeometryInfoKHR* infos = s.infos.data();
        const VkAccelerationStructureBuildRangeInfoKHR* const* range_ptrs = s.range_ptrs.data();
        auto n = static_cast<std::uint32_t>(s.job_count);
        if (skipped) { // a refit whose fresh structure failed: the others go in a copy (infos stay the jobs')
            s.kept_infos.clear();
            s.kept_range_ptrs.clear();
            for (std::size_t k = 0; k < s.job_count; ++k)
                if (!s.jobs[k].skip) {
                    s.kept_infos.push_back(s.infos[k]);
                    s.kept_range_ptrs.push_back(s.range_ptrs[k]);
                }
            infos = s.kept_infos.data();
            range_ptrs = s.kept_range_ptrs.data();
            n = static_cast<std::uint32_t>(s.kept_infos.size());
        }
        if (n == 0) return;
        // Scratch reuse across batches and frames (build writes -> build writes), and whatever the caller names:
        // for refits the work that reads the BLAS or writes its vertices, for builds GPU writes of their input data
        // (build inputs are read as SHADER_READ at the AS-build stage).
        auto pre = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        pre.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR | src_access;
        pre.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR |
                            VK_ACCESS_SHADER_READ_BIT;
        d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR | src_stages,
                             VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &pre, 0, nullptr, 0, nullptr);
        d.CmdBuildAccelerationStructuresKHR(cmd, n, infos, range_ptrs);
        record_blas_write_barrier(d, cmd);
        ++s.batches;
    }

    std::span<const blas_scratch_range> scratch_ranges() const noexcept { return s_->scratch_ranges; }
    const allocation& scratch() const noexcept { return s_->scratch; }
    VkDeviceSize scratch_alignment() const noexcept { return s_->scratch_alignment; }
    VkDeviceSize scratch_capacity() const noexcept { return s_->scratch_size; }
    std::uint64_t scratch_growths() const noexcept { return s_->scratch_growths; }
    std::uint64_t batches() const noexcept { return s_->batches; }

private:
    // Forgets the previous batch; its storage is kept.
    void begin() noexcept {
        s_->job_count = 0;
        s_->geometry_count = 0;
    }

    // Appends one geometry per surface, each written field by field where it lies (a value-initialised slot, or a
    // stack copy pushed back, would be read as 16-byte loads right after narrower stores: a store-forwarding stall
    // per field); returns the topology hash and adds up the triangles. A surface without triangles is a geometry
    // too (primitiveCount 0), so a hit's geometry index is always its surface's index; its vertex description is
    // the mesh's first non-empty surface's (the engine's may be anything, the validator skips it), since even a
    // geometry without primitives must name a valid vertex address, a supported format and a stride that fits it
    // (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03804, VUID-VkAccelerationStructureGeometryTrianglesDataKHR-
    // vertexFormat-03797, -vertexStride-03735); its index type is none (no index address), its topology-hash step
    // fixed (the engine's other fields of an empty surface never make an update incompatible).
    std::uint64_t append_geometries(std::span<const surface_desc> surfaces, std::uint32_t& primitives) {
        state& s = st();
        if (s.geometry_count + surfaces.size() > s.geometries.size()) {
            const std::size_t n = std::max<std::size_t>({16, s.geometries.size() * 2, s.geometry_count + surfaces.size()});
            s.geometries.resize(n);
            s.ranges.resize(n);
            s.counts.resize(n);
        }
        const surface_desc* vertices = nullptr; // the first surface with triangles (the validator ensures one)
        for (const surface_desc& sd : surfaces)
            if (sd.triangle_count != 0) {
                vertices = &sd;
                break;
            }
        RTAS_ASSERT(vertices != nullptr, "blas_batch: a BLAS without triangles reached the builder");
        std::uint64_t h = 0x9e3779b97f4a7c15ull;
        for (const surface_desc& in : surfaces) {
            const bool empty = in.triangle_count == 0;
            const surface_desc& sd = empty ? *vertices : in;
            const std::uint32_t k = s.geometry_count++;
            VkAccelerationStructureGeometryKHR& g = s.geometries[k];
            g.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR;
            g.pNext = nullptr;
            g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
            g.flags = in.opaque ? VK_GEOMETRY_OPAQUE_BIT_KHR : VK_GEOMETRY_NO_DUPLICATE_ANY_HIT_INVOCATION_BIT_KHR;
            auto& t = g.geometry.triangles; // the union's largest member: the whole union is written
            t.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR;
            t.pNext = nullptr;
            t.vertexFormat = sd.vertex_format;
            t.vertexData.deviceAddress = sd.vertex_address;
            t.vertexStride = sd.vertex_stride;
            t.maxVertex = sd.max_vertex;
            const index_type it = empty ? index_type::none : sd.index;
            t.indexType = it == index_type::u16   ? VK_INDEX_TYPE_UINT16
                          : it == index_type::u32 ? VK_INDEX_TYPE_UINT32
                                                  : VK_INDEX_TYPE_NONE_KHR;
            t.indexData.deviceAddress = it == index_type::none ? 0 : sd.index_address;
            t.transformData.deviceAddress = 0;
            s.ranges[k] = VkAccelerationStructureBuildRangeInfoKHR{in.triangle_count, 0, 0, 0};
            s.counts[k] = in.triangle_count;
            primitives += in.triangle_count;
            h = topology_step(h, empty ? surface_desc{.triangle_count = 0, .opaque = in.opaque} : in);
        }
        return h;
    }

    // One surface into the topology hash: its triangle count, max_vertex, vertex format, index type and opacity as
    // two words, one 64x64 -> 128-bit multiply with the halves folded (wyhash's step) chained through h.
    static std::uint64_t topology_step(std::uint64_t h, const surface_desc& sd) noexcept {
        const std::uint64_t a = std::uint64_t{sd.triangle_count} | std::uint64_t{sd.max_vertex} << 32;
        const std::uint64_t b = std::uint64_t{static_cast<std::uint32_t>(sd.vertex_format)} |
                                std::uint64_t{static_cast<std::uint8_t>(sd.index)} << 32 |
                                std::uint64_t{sd.opaque ? 1u : 0u} << 40;
        const std::uint64_t x = a ^ h ^ 0xa0761d6478bd642full;
        const std::uint64_t y = b ^ (h >> 32 | h << 32) ^ 0xe7037ed1a0b428dbull;
#if defined(__SIZEOF_INT128__)
        __extension__ typedef unsigned __int128 u128;
        const u128 p = static_cast<u128>(x) * y;
        return static_cast<std::uint64_t>(p) ^ static_cast<std::uint64_t>(p >> 64);
#else
        return rtas::detail::mix64(x ^ rtas::detail::mix64(y));
#endif
    }

    // Everything the batch owns, in one value so that a move takes all of it.
    struct state {
        const dispatch* d = nullptr;
        Allocator* alloc = nullptr;
        VkDeviceSize scratch_alignment = 1;
        VkDeviceSize initial_scratch_size = 0;
        allocation scratch{};
        VkDeviceSize scratch_size = 0;
        std::uint64_t scratch_growths = 0;
        std::uint64_t batches = 0;
        // Per-batch working storage, kept to avoid host allocations in steady state. jobs and geometries (with
        // ranges and counts) hold the largest batch seen; the current batch is the first job_count / geometry_count.
        std::size_t job_count = 0;
        std::uint32_t geometry_count = 0;
        std::vector<blas_job> jobs;
        std::vector<VkAccelerationStructureGeometryKHR> geometries;
        std::vector<VkAccelerationStructureBuildRangeInfoKHR> ranges;
        std::vector<std::uint32_t> counts;
        std::vector<VkAccelerationStructureBuildGeometryInfoKHR> infos; // one per job, as the build call reads them
        std::vector<const VkAccelerationStructureBuildRangeInfoKHR*> range_ptrs;
        std::vector<VkAccelerationStructureBuildGeometryInfoKHR> kept_infos; // a batch with skipped jobs: the others
        std::vector<const VkAccelerationStructureBuildRangeInfoKHR*> kept_range_ptrs;
        std::vector<blas_scratch_range> scratch_ranges;
    };
    struct release_state {
        void operator()(state& s) const {
            if (s.d != nullptr && s.scratch) s.alloc->free(s.scratch);
        }
    };
    rtas::detail::owned_state<state, release_state> s_;
    state& st() noexcept { return *s_.operator->(); }
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_BLAS_BATCH_HPP
