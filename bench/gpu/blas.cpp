// bench_gpu sections 1 (seed vs rtas BLAS builds) and 1b (rtas vs the raw-Vulkan limit, and the profile).
#include "bench_gpu.hpp"

namespace bench_gpu {

// What both hand-written paths (the seed's loop and the limit) record per mesh: one opaque triangle geometry with
// 32-bit indices, and a one-geometry fast-trace BLAS build of it.
namespace {
VkAccelerationStructureGeometryKHR raw_geometry(const rtas::surface_desc& s) {
    const VkAccelerationStructureGeometryTrianglesDataKHR t{
        .sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR,
        .pNext = nullptr,
        .vertexFormat = s.vertex_format,
        .vertexData = {.deviceAddress = s.vertex_address},
        .vertexStride = s.vertex_stride,
        .maxVertex = s.max_vertex,
        .indexType = VK_INDEX_TYPE_UINT32,
        .indexData = {.deviceAddress = s.index_address},
        .transformData = {}};
    return {.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR, .pNext = nullptr,
            .geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR, .geometry = {.triangles = t},
            .flags = VK_GEOMETRY_OPAQUE_BIT_KHR};
}
VkAccelerationStructureBuildGeometryInfoKHR raw_build_info(const VkAccelerationStructureGeometryKHR* g) {
    return {.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR,
            .pNext = nullptr,
            .type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR,
            .flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR,
            .mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR,
            .srcAccelerationStructure = VK_NULL_HANDLE,
            .dstAccelerationStructure = VK_NULL_HANDLE,
            .geometryCount = 1,
            .pGeometries = g,
            .ppGeometries = nullptr,
            .scratchData = {}};
}
} // namespace

// ------------------------------------------------------------------------------------------------- 1. BLAS builds

void bench_blas(context& c, const options& opt, std::uint32_t count, std::uint32_t triangles) {
    mesh_set m = make_meshes(c, count, triangles);
    const std::uint32_t tris = m.triangles_per_mesh;
    const int runs = opt.reps + 1; // first is a warm-up
    const VkDeviceSize scratch_align = std::max<VkDeviceSize>(c.features.as_properties.minAccelerationStructureScratchOffsetAlignment, 1);

    // (a) the seed's way: per mesh, create storage + AS, create a scratch buffer, record one build, submit, wait
    // for the fence, destroy the scratch buffer.
    std::vector<double> seed_cpu, seed_gpu_sum, seed_gpu_span;
    std::uint64_t seed_allocs = 0;
    for (int rep = 0; rep < runs; ++rep) {
        std::vector<raw_buffer> storage(count);
        std::vector<VkAccelerationStructureKHR> handles(count, VK_NULL_HANDLE);
        std::vector<std::uint64_t> ticks;
        double gpu_sum = 0.0;
        std::uint64_t first = 0, last = 0;
        const auto t0 = clock_type::now();
        for (std::uint32_t i = 0; i < count; ++i) {
            const rtas::surface_desc& s = m.surfaces[i];
            const VkAccelerationStructureGeometryKHR g = raw_geometry(s);
            auto bi = raw_build_info(&g);
            auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
            c.d.GetAccelerationStructureBuildSizesKHR(c.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi,
                                                      &s.triangle_count, &sizes);
            storage[i] = make_buffer(c, sizes.accelerationStructureSize, VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR, false);
            auto aci = make_info<VkAccelerationStructureCreateInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_CREATE_INFO_KHR);
            aci.buffer = storage[i].handle;
            aci.size = sizes.accelerationStructureSize;
            aci.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
            check(c.d.CreateAccelerationStructureKHR(c.device, &aci, nullptr, &handles[i]), "vkCreateAccelerationStructureKHR");
            raw_buffer scratch = make_buffer(c, sizes.buildScratchSize + scratch_align, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, false);
            seed_allocs += 2;
            bi.dstAccelerationStructure = handles[i];
            bi.scratchData.deviceAddress = (scratch.address + scratch_align - 1) / scratch_align * scratch_align;
            VkAccelerationStructureBuildRangeInfoKHR range{s.triangle_count, 0, 0, 0};
            const VkAccelerationStructureBuildRangeInfoKHR* pr = &range;
            begin(c);
            ts_begin(c, 0);
            c.d.CmdBuildAccelerationStructuresKHR(c.cmd, 1, &bi, &pr);
            ts_end(c, 0);
            submit_wait(c);
            destroy(c, scratch);
            if (c.has_timestamps) { // one pair per submit, read right away (the pool slot is reused)
                ticks = ts_read(c, 1);
                gpu_sum += ticks_ms(c, ticks[0], ticks[1]);
                if (i == 0) first = ticks[0];
                last = ticks[1];
            }
        }
        const double cpu = ms_since(t0);
        for (std::uint32_t i = 0; i < count; ++i) {
            c.d.DestroyAccelerationStructureKHR(c.device, handles[i], nullptr);
            destroy(c, storage[i]);
        }
        if (rep == 0) continue;
        seed_cpu.push_back(cpu);
        seed_gpu_sum.push_back(c.has_timestamps ? gpu_sum : nan_v);
        seed_gpu_span.push_back(c.has_timestamps ? ticks_ms(c, first, last) : nan_v);
    }
    seed_allocs /= static_cast<std::uint64_t>(runs);

    // (b) rtas: one record_builds batch in one command buffer, one submit + wait. Builder, allocator and scratch are
    // persistent (as in an engine); the storage of each rep is retired and collected after the wait.
    auto alloc = must(rtas::vk::block_allocator::create(c.d), "block_allocator::create");
    std::vector<double> rtas_cpu, rtas_gpu, rtas_record;
    std::uint64_t rtas_allocs = 0;
    VkDeviceSize bytes = 0, scratch_bytes = 0;
    {
        auto ring = make_ring(c, alloc);
        auto builder = must(rtas::vk::blas_builder::create(c.d, alloc, {.compaction_query_capacity = 0}), "blas_builder::create");
        std::vector<rtas::vk::blas_build_input> inputs(count);
        for (std::uint32_t i = 0; i < count; ++i) inputs[i].surfaces = std::span<const rtas::surface_desc>(&m.surfaces[i], 1);
        for (int rep = 0; rep < runs; ++rep) {
            const std::uint64_t frame = static_cast<std::uint64_t>(rep) + 1;
            const std::uint64_t allocs0 = alloc.stats().allocate_memory_calls;
            const auto t0 = clock_type::now();
            begin(c);
            ts_begin(c, 0);
            const auto r0 = clock_type::now();
            auto objs = builder.record_builds(c.cmd, inputs, frame, ring);
            const double rec = ms_since(r0);
            ts_end(c, 0);
            submit_wait(c);
            const double cpu = ms_since(t0);
            const auto ticks = ts_read(c, 1);
            const std::uint64_t allocs = alloc.stats().allocate_memory_calls - allocs0;
            bytes = 0;
            for (auto& o : objs) {
                if (!o) { std::fprintf(stderr, "bench_gpu: record_builds: %s\n", o.error().message.c_str()); std::exit(1); }
                bytes += o->size;
                builder.retire(*o, frame, ring);
            }
            ring.collect(frame);
            scratch_bytes = builder.stats().scratch_capacity;
            if (rep == 0) continue;
            rtas_allocs += allocs;
            rtas_cpu.push_back(cpu);
            rtas_record.push_back(rec);
            rtas_gpu.push_back(c.has_timestamps ? ticks_ms(c, ticks[0], ticks[1]) : nan_v);
        }
        ring.flush();
    }
    rtas_allocs /= static_cast<std::uint64_t>(opt.reps);

    const double sc = median(seed_cpu), rc = median(rtas_cpu);
    const double sg = median(seed_gpu_sum), sspan = median(seed_gpu_span), rg = median(rtas_gpu);
    std::printf("\n[1] BLAS builds: %u meshes x %u triangles (%.2f M triangles), median of %d\n", count, tris,
                count * double(tris) * 1e-6, opt.reps);
    std::printf("  %-44s %12s %12s %12s\n", "", "CPU wall ms", "GPU ms", "vkAllocMem");
    std::printf("  %-44s %12s %12s %12" PRIu64 "\n", "seed: per mesh submit+wait, scratch per build", fmt_ms(sc).c_str(),
                fmt_ms(sg).c_str(), seed_allocs);
    std::printf("  %-44s %12s %12s\n", "  (GPU first start .. last end, incl. idle)", "", fmt_ms(sspan).c_str());
    std::printf("  %-44s %12s %12s %12" PRIu64 "\n", "rtas: one record_builds batch, one submit", fmt_ms(rc).c_str(),
                fmt_ms(rg).c_str(), rtas_allocs);
    std::printf("  %-44s %12s\n", "  (of which record_builds on the CPU)", fmt_ms(median(rtas_record)).c_str());
    std::printf("  %-44s %12s %12s\n", "speed-up seed / rtas", fmt_x(sc / rc).c_str(), fmt_x(sg / rg).c_str());
    std::printf("  BLAS storage %s, rtas scratch %s (%.1f M triangles/s batched, GPU)\n", fmt_mib(double(bytes)).c_str(),
                fmt_mib(double(scratch_bytes)).c_str(), count * double(tris) / (rg * 1e-3) * 1e-6);

    section s("blas_" + std::to_string(count) + "x" + std::to_string(tris));
    s.w.num("meshes", count);
    s.w.num("triangles_per_mesh", tris);
    s.w.num("seed_cpu_ms", sc);
    s.w.num("seed_gpu_sum_ms", sg);
    s.w.num("seed_gpu_span_ms", sspan);
    s.w.num("seed_allocate_memory_calls", double(seed_allocs));
    s.w.num("rtas_cpu_ms", rc);
    s.w.num("rtas_record_cpu_ms", median(rtas_record));
    s.w.num("rtas_gpu_ms", rg);
    s.w.num("rtas_allocate_memory_calls", double(rtas_allocs));
    s.w.num("speedup_cpu", sc / rc);
    s.w.num("speedup_gpu", sg / rg);
    s.w.num("blas_bytes", double(bytes));
    s.w.num("rtas_scratch_bytes", double(scratch_bytes));

    destroy(c, m.vertices);
    destroy(c, m.indices);
}

// ------------------------------------------------------------------------------------------------- 1b. BLAS vs limit

// Driver time inside the calls a batch of BLAS builds makes, for the profile of where record time goes. A copy of
// the dispatch table whose entries for these calls time the real ones (the driver's own CPU work: on lavapipe the
// size query and the create are CPU work that any implementation pays, the limit included).
struct driver_clock {
    double sizes = 0, create = 0, address = 0, record = 0; // ms: size queries, creates, device addresses, vkCmd*
    std::uint64_t size_calls = 0, create_calls = 0;
};
const rtas::vk::dispatch* g_real = nullptr;
driver_clock g_drv;

template <class F, class... A>
auto timed(double& acc, F f, A... a) {
    const auto t0 = clock_type::now();
    if constexpr (std::is_void_v<decltype(f(a...))>) {
        f(a...);
        acc += ms_since(t0);
    } else {
        auto r = f(a...);
        acc += ms_since(t0);
        return r;
    }
}
VKAPI_ATTR void VKAPI_CALL timed_sizes(VkDevice d, VkAccelerationStructureBuildTypeKHR t,
                                       const VkAccelerationStructureBuildGeometryInfoKHR* i, const std::uint32_t* m,
                                       VkAccelerationStructureBuildSizesInfoKHR* s) {
    ++g_drv.size_calls;
    timed(g_drv.sizes, g_real->GetAccelerationStructureBuildSizesKHR, d, t, i, m, s);
}
VKAPI_ATTR VkResult VKAPI_CALL timed_create(VkDevice d, const VkAccelerationStructureCreateInfoKHR* ci,
                                            const VkAllocationCallbacks* cb, VkAccelerationStructureKHR* out) {
    ++g_drv.create_calls;
    return timed(g_drv.create, g_real->CreateAccelerationStructureKHR, d, ci, cb, out);
}
VKAPI_ATTR VkDeviceAddress VKAPI_CALL timed_address(VkDevice d, const VkAccelerationStructureDeviceAddressInfoKHR* i) {
    return timed(g_drv.address, g_real->GetAccelerationStructureDeviceAddressKHR, d, i);
}
VKAPI_ATTR void VKAPI_CALL timed_build(VkCommandBuffer c, std::uint32_t n, const VkAccelerationStructureBuildGeometryInfoKHR* i,
                                       const VkAccelerationStructureBuildRangeInfoKHR* const* r) {
    timed(g_drv.record, g_real->CmdBuildAccelerationStructuresKHR, c, n, i, r);
}
VKAPI_ATTR void VKAPI_CALL timed_barrier(VkCommandBuffer c, VkPipelineStageFlags s, VkPipelineStageFlags d2, VkDependencyFlags f,
                                         std::uint32_t mc, const VkMemoryBarrier* m, std::uint32_t bc,
                                         const VkBufferMemoryBarrier* b, std::uint32_t ic, const VkImageMemoryBarrier* im) {
    timed(g_drv.record, g_real->CmdPipelineBarrier, c, s, d2, f, mc, m, bc, b, ic, im);
}

rtas::vk::dispatch timed_dispatch(const rtas::vk::dispatch& real) {
    g_real = &real;
    rtas::vk::dispatch t = real;
    t.GetAccelerationStructureBuildSizesKHR = timed_sizes;
    t.CreateAccelerationStructureKHR = timed_create;
    t.GetAccelerationStructureDeviceAddressKHR = timed_address;
    t.CmdBuildAccelerationStructuresKHR = timed_build;
    t.CmdPipelineBarrier = timed_barrier;
    return t;
}

// The block allocator with the time spent in allocate() (rtas's sub-allocation of each structure's storage).
struct timed_allocator {
    rtas::vk::block_allocator* a = nullptr;
    double* ms = nullptr;
    rtas::result<rtas::vk::allocation> allocate(const rtas::vk::allocation_request& r) {
        const auto t0 = clock_type::now();
        auto out = a->allocate(r);
        *ms += ms_since(t0);
        return out;
    }
    void free(const rtas::vk::allocation& al) { a->free(al); }
    rtas::result<void> flush(const rtas::vk::allocation& al, VkDeviceSize off, VkDeviceSize size) {
        return a->flush(al, off, size);
    }
};

// The limit: hand-written raw Vulkan for one batch, nothing but what the driver requires. Per mesh: the geometry,
// the size query, the structure created at the next 256-aligned offset of one pre-allocated buffer, its device
// address; then every build at its aligned offset of one pre-allocated scratch buffer, one
// vkCmdBuildAccelerationStructuresKHR, and the AS write -> AS read barrier that makes the result usable. The working
// vectors are kept across calls (as an engine would). Returns false when the pre-allocated memory is too small.
struct limit_state {
    raw_buffer storage, scratch;
    std::vector<VkAccelerationStructureGeometryKHR> geoms;
    std::vector<VkAccelerationStructureBuildGeometryInfoKHR> infos;
    std::vector<VkAccelerationStructureBuildRangeInfoKHR> ranges;
    std::vector<const VkAccelerationStructureBuildRangeInfoKHR*> range_ptrs;
    std::vector<VkAccelerationStructureKHR> handles;
    std::vector<VkDeviceAddress> addresses;
    VkDeviceSize storage_needed = 0, scratch_needed = 0;
};

bool limit_record(const rtas::vk::dispatch& d, VkCommandBuffer cmd, const std::vector<rtas::surface_desc>& surfaces,
                  VkDeviceSize scratch_align, limit_state& L) {
    const std::size_t n = surfaces.size();
    L.geoms.resize(n);
    L.infos.resize(n);
    L.ranges.resize(n);
    L.range_ptrs.resize(n);
    L.handles.assign(n, VK_NULL_HANDLE);
    L.addresses.resize(n);
    VkDeviceSize storage_at = 0, scratch_at = 0;
    for (std::size_t i = 0; i < n; ++i) {
        const rtas::surface_desc& s = surfaces[i];
        L.geoms[i] = raw_geometry(s);
        auto& bi = L.infos[i];
        bi = raw_build_info(&L.geoms[i]);
        auto sizes = make_info<VkAccelerationStructureBuildSizesInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR);
        d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi,
                                                &s.triangle_count, &sizes);
        storage_at = (storage_at + 255) / 256 * 256; // VUID-VkAccelerationStructureCreateInfoKHR-offset-03734
        scratch_at = (scratch_at + scratch_align - 1) / scratch_align * scratch_align;
        const VkDeviceSize storage_end = storage_at + sizes.accelerationStructureSize;
        const VkDeviceSize scratch_end = scratch_at + sizes.buildScratchSize;
        if (storage_end <= L.storage.size && scratch_end <= L.scratch.size) {
            auto aci = make_info<VkAccelerationStructureCreateInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_CREATE_INFO_KHR);
            aci.buffer = L.storage.handle;
            aci.offset = storage_at;
            aci.size = sizes.accelerationStructureSize;
            aci.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
            check(d.CreateAccelerationStructureKHR(d.device, &aci, nullptr, &L.handles[i]), "vkCreateAccelerationStructureKHR");
            auto ai = make_info<VkAccelerationStructureDeviceAddressInfoKHR>(
                VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_DEVICE_ADDRESS_INFO_KHR);
            ai.accelerationStructure = L.handles[i];
            L.addresses[i] = d.GetAccelerationStructureDeviceAddressKHR(d.device, &ai);
        }
        bi.dstAccelerationStructure = L.handles[i];
        bi.scratchData.deviceAddress = L.scratch.address + scratch_at;
        L.ranges[i] = VkAccelerationStructureBuildRangeInfoKHR{s.triangle_count, 0, 0, 0};
        L.range_ptrs[i] = &L.ranges[i];
        storage_at = storage_end;
        scratch_at = scratch_end;
    }
    L.storage_needed = storage_at;
    L.scratch_needed = scratch_at;
    if (storage_at > L.storage.size || scratch_at > L.scratch.size) return false; // sizing pass: nothing recorded
    d.CmdBuildAccelerationStructuresKHR(cmd, static_cast<std::uint32_t>(n), L.infos.data(), L.range_ptrs.data());
    auto post = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
    post.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    post.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &post, 0, nullptr, 0, nullptr);
    return true;
}

void limit_release(const context& c, limit_state& L) {
    for (VkAccelerationStructureKHR h : L.handles)
        if (h != VK_NULL_HANDLE) c.d.DestroyAccelerationStructureKHR(c.device, h, nullptr);
    L.handles.clear();
}

// Where one record call's CPU time went (ms, medians over the reps).
struct record_profile {
    double total = 0, sizes = 0, create = 0, address = 0, record = 0, suballoc = 0;
    double driver() const { return sizes + create + address + record; }
    double own() const { return total - driver(); } // the caller's own work (rtas: its overhead), sub-allocation included
};

record_profile median_profile(const std::vector<record_profile>& v) {
    auto pick = [&](double record_profile::*m) {
        std::vector<double> x;
        for (const auto& p : v) x.push_back(p.*m);
        return median(x);
    };
    record_profile out;
    out.total = pick(&record_profile::total);
    out.sizes = pick(&record_profile::sizes);
    out.create = pick(&record_profile::create);
    out.address = pick(&record_profile::address);
    out.record = pick(&record_profile::record);
    out.suballoc = pick(&record_profile::suballoc);
    return out;
}

// rtas's record_builds against the limit on the same batch, reps interleaved (rtas, limit, rtas, limit, ...) so that
// the VM's drift hits both alike. Pass 1 measures plain calls (the headline ratios); pass 2 the same through the
// timed dispatch table and allocator (the profile; its timers add a little to both).
void bench_blas_limit(context& c, const options& opt, const std::string& name, std::span<const std::uint32_t> tris) {
    mesh_set m = make_meshes(c, tris);
    const std::uint32_t count = static_cast<std::uint32_t>(m.surfaces.size());
    std::uint64_t total_tris = 0;
    for (const auto& s : m.surfaces) total_tris += s.triangle_count;
    const int runs = opt.reps + 1; // first is a warm-up
    const VkDeviceSize scratch_align =
        std::max<VkDeviceSize>(c.features.as_properties.minAccelerationStructureScratchOffsetAlignment, 1);

    limit_state L;
    limit_record(c.d, c.cmd, m.surfaces, scratch_align, L); // sizing pass: creates nothing, records nothing
    L.storage = make_buffer(c, L.storage_needed, VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR, false);
    L.scratch = make_buffer(c, L.scratch_needed + scratch_align, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, false);
    {   // the scratch address aligned: pretend the buffer starts at the aligned address
        const VkDeviceAddress aligned = (L.scratch.address + scratch_align - 1) / scratch_align * scratch_align;
        L.scratch.size -= aligned - L.scratch.address;
        L.scratch.address = aligned;
    }

    const rtas::vk::dispatch td = timed_dispatch(c.d);
    // The allocators keep their emptied blocks between reps, as the limit keeps its buffer (by default one empty
    // block per kind is kept: every rep would then allocate, and fault in, fresh memory for most of the batch).
    const rtas::vk::block_allocator_create_info keep_blocks{.empty_blocks_kept = 1024};
    auto alloc = must(rtas::vk::block_allocator::create(c.d, keep_blocks), "block_allocator::create");
    auto talloc_block = must(rtas::vk::block_allocator::create(td, keep_blocks), "block_allocator::create");
    double suballoc_ms = 0;
    timed_allocator talloc{&talloc_block, &suballoc_ms};
    std::vector<rtas::vk::blas_build_input> inputs(count);
    for (std::uint32_t i = 0; i < count; ++i) inputs[i].surfaces = std::span<const rtas::surface_desc>(&m.surfaces[i], 1);

    std::vector<double> r_rec, r_gpu, l_rec, l_gpu;
    std::vector<record_profile> r_prof, l_prof;
    std::vector<double> ro_rtas, ro_limit;
    // rtas's results go into one vector kept across calls (the overload that appends), as the limit keeps its
    // working vectors: a fresh vector per call would be the first large heap allocation after the driver's
    // destroys, and glibc's malloc merges every small block freed since then before it serves it.
    std::vector<rtas::result<rtas::vk::blas_object>> objs;
    std::uint64_t frame = 1;
    {
        auto ring = make_ring(c, alloc);
        auto tring = make_ring(c, talloc_block);
        auto builder = must(rtas::vk::blas_builder::create(c.d, alloc, {.compaction_query_capacity = 0}), "blas_builder::create");
        auto tbuilder = must(rtas::vk::basic_blas_builder<timed_allocator>::create(td, talloc, {.compaction_query_capacity = 0}),
                             "blas_builder::create (timed)");
        for (int pass = 0; pass < 2; ++pass)
            for (int rep = 0; rep < runs; ++rep) {
                const bool keep = rep > 0;
                // rtas
                {
                    begin(c);
                    ts_begin(c, 0);
                    g_drv = {};
                    suballoc_ms = 0;
                    objs.clear();
                    const auto r0 = clock_type::now();
                    if (pass == 0) builder.record_builds(c.cmd, inputs, frame, ring, objs);
                    else tbuilder.record_builds(c.cmd, inputs, frame, tring, objs);
                    const double rec = ms_since(r0);
                    ts_end(c, 0);
                    submit_wait(c);
                    const auto ticks = ts_read(c, 1);
                    for (auto& o : objs) {
                        if (!o) { std::fprintf(stderr, "bench_gpu: record_builds: %s\n", o.error().message.c_str()); std::exit(1); }
                        if (pass == 0) builder.retire(*o, frame, ring);
                        else tbuilder.retire(*o, frame, tring);
                    }
                    ring.collect(frame);
                    tring.collect(frame);
                    ++frame;
                    if (keep && pass == 0) {
                        r_rec.push_back(rec);
                        r_gpu.push_back(c.has_timestamps ? ticks_ms(c, ticks[0], ticks[1]) : nan_v);
                    }
                    if (keep && pass == 1)
                        r_prof.push_back({rec, g_drv.sizes, g_drv.create, g_drv.address, g_drv.record, suballoc_ms});
                }
                // limit
                {
                    begin(c);
                    ts_begin(c, 0);
                    g_drv = {};
                    const auto r0 = clock_type::now();
                    const bool ok = limit_record(pass == 0 ? c.d : td, c.cmd, m.surfaces, scratch_align, L);
                    const double rec = ms_since(r0);
                    ts_end(c, 0);
                    submit_wait(c);
                    const auto ticks = ts_read(c, 1);
                    limit_release(c, L);
                    if (!ok) { std::fprintf(stderr, "bench_gpu: limit: pre-allocated memory too small\n"); std::exit(1); }
                    if (keep && pass == 0) {
                        l_rec.push_back(rec);
                        l_gpu.push_back(c.has_timestamps ? ticks_ms(c, ticks[0], ticks[1]) : nan_v);
                    }
                    if (keep && pass == 1) l_prof.push_back({rec, g_drv.sizes, g_drv.create, g_drv.address, g_drv.record, 0});
                }
            }
        // Record only: the same record calls into a command buffer that is never submitted (then reset), many
        // rounds, for a CPU median that the lavapipe build between two records does not disturb. Nothing recorded
        // is ever executed, so the structures go at once.
        for (int round = 0; round < opt.record_rounds + 1; ++round) {
            begin(c);
            objs.clear();
            const auto r0 = clock_type::now();
            builder.record_builds(c.cmd, inputs, frame, ring, objs);
            const double rec = ms_since(r0);
            check(vkEndCommandBuffer(c.cmd), "vkEndCommandBuffer");
            for (auto& o : objs)
                if (o) builder.retire(*o, frame, ring);
            ring.collect(frame);
            ++frame;
            begin(c);
            const auto l0 = clock_type::now();
            limit_record(c.d, c.cmd, m.surfaces, scratch_align, L);
            const double lrec = ms_since(l0);
            check(vkEndCommandBuffer(c.cmd), "vkEndCommandBuffer");
            limit_release(c, L);
            if (round == 0) continue;
            ro_rtas.push_back(rec);
            ro_limit.push_back(lrec);
        }
        ring.flush();
        tring.flush();
    }
    destroy(c, L.storage);
    destroy(c, L.scratch);

    const double rr = median(r_rec), lr = median(l_rec), rg = median(r_gpu), lg = median(l_gpu);
    const record_profile rp = median_profile(r_prof), lp = median_profile(l_prof);
    std::printf("\n[1b] BLAS batch vs the limit (raw Vulkan): %s, %u meshes, %.2f M triangles, median of %d\n", name.c_str(),
                count, double(total_tris) * 1e-6, opt.reps);
    std::printf("  %-40s %12s %12s %12s\n", "", "rtas", "limit", "rtas/limit");
    std::printf("  %-40s %12s %12s %12s\n", "record CPU ms", fmt_ms(rr).c_str(), fmt_ms(lr).c_str(), fmt_x(rr / lr).c_str());
    const double ror = median(ro_rtas), rol = median(ro_limit);
    std::printf("  %-40s %12s %12s %12s\n", ("record only, " + std::to_string(opt.record_rounds) + " rounds").c_str(),
                fmt_ms(ror).c_str(), fmt_ms(rol).c_str(), fmt_x(ror / rol).c_str());
    std::printf("  %-40s %12s %12s %12s\n", "GPU ms (timestamps)", fmt_ms(rg).c_str(), fmt_ms(lg).c_str(), fmt_x(rg / lg).c_str());
    std::printf("  profile (timed dispatch, ms):\n");
    std::printf("  %-40s %12s %12s\n", "  record total", fmt_ms(rp.total).c_str(), fmt_ms(lp.total).c_str());
    std::printf("  %-40s %12s %12s\n", "  driver: vkGetAccelerationStructureBuildSizesKHR", fmt_ms(rp.sizes).c_str(), fmt_ms(lp.sizes).c_str());
    std::printf("  %-40s %12s %12s\n", "  driver: vkCreateAccelerationStructureKHR", fmt_ms(rp.create).c_str(), fmt_ms(lp.create).c_str());
    std::printf("  %-40s %12s %12s\n", "  driver: AS device address", fmt_ms(rp.address).c_str(), fmt_ms(lp.address).c_str());
    std::printf("  %-40s %12s %12s\n", "  driver: vkCmd* (build, barriers)", fmt_ms(rp.record).c_str(), fmt_ms(lp.record).c_str());
    std::printf("  %-40s %12s %12s\n", "  own work (total - driver)", fmt_ms(rp.own()).c_str(), fmt_ms(lp.own()).c_str());
    std::printf("  %-40s %12s\n", "    of which sub-allocation", fmt_ms(rp.suballoc).c_str());
    std::printf("  own work per mesh: rtas %.2f us, limit %.2f us\n", rp.own() * 1e3 / count, lp.own() * 1e3 / count);

    section s("limit_" + name);
    s.w.num("meshes", count);
    s.w.num("triangles", double(total_tris));
    s.w.nums({{"rtas_record_cpu_ms", rr}, {"limit_record_cpu_ms", lr}, {"cpu_ratio", rr / lr},
              {"record_rounds", double(opt.record_rounds)},
              {"rtas_record_only_ms", ror}, {"limit_record_only_ms", rol}, {"record_only_ratio", ror / rol},
              {"rtas_gpu_ms", rg}, {"limit_gpu_ms", lg}, {"gpu_ratio", rg / lg}});
    for (auto [who, p] : {std::pair<const char*, const record_profile*>{"rtas", &rp}, {"limit", &lp}}) {
        const std::string k = std::string("profile_") + who + "_";
        s.w.num(k + "total_ms", p->total);
        s.w.num(k + "driver_sizes_ms", p->sizes);
        s.w.num(k + "driver_create_ms", p->create);
        s.w.num(k + "driver_address_ms", p->address);
        s.w.num(k + "driver_cmd_ms", p->record);
        s.w.num(k + "own_ms", p->own());
    }
    s.w.num("profile_rtas_suballoc_ms", rp.suballoc);

    destroy(c, m.vertices);
    destroy(c, m.indices);
}

// A mixed set: `count` meshes from 100 to 100k triangles, log-uniform, in a fixed shuffled order.
std::vector<std::uint32_t> mixed_triangles(std::uint32_t count) {
    std::vector<std::uint32_t> t(count);
    for (std::uint32_t i = 0; i < count; ++i)
        t[i] = static_cast<std::uint32_t>(std::lround(100.0 * std::pow(1000.0, count > 1 ? double(i) / (count - 1) : 0.0)));
    std::uint64_t state = 0x2545F4914F6CDD1Dull;
    for (std::uint32_t i = count; i > 1; --i) { // Fisher-Yates with xorshift: the same set on every machine
        state ^= state << 13, state ^= state >> 7, state ^= state << 17;
        std::swap(t[i - 1], t[state % i]);
    }
    return t;
}

} // namespace bench_gpu
