// bench_gpu section 3: compaction.
#include "bench_gpu.hpp"

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 3. compaction

void bench_compaction(context& c, const options& opt, std::uint32_t count, std::uint32_t triangles) {
    (void)opt;
    mesh_set m = make_meshes(c, count, triangles);
    auto alloc = must(rtas::vk::block_allocator::create(c.d), "block_allocator::create");
    rtas::vk::blas_compaction_report rep;
    double gpu_build = nan_v, gpu_copy = nan_v;
    std::uint32_t pending = 0;
    {
        auto ring = make_ring(c, alloc);
        auto builder = must(rtas::vk::blas_builder::create(c.d, alloc, {.compaction_query_capacity = count,
                                                                        .max_compactions_per_frame = count,
                                                                        .min_compaction_saving = 0}),
                            "blas_builder::create");
        std::vector<rtas::vk::blas_build_input> inputs(count);
        for (std::uint32_t i = 0; i < count; ++i) {
            inputs[i].surfaces = std::span<const rtas::surface_desc>(&m.surfaces[i], 1);
            inputs[i].allow_compaction = true;
        }
        begin(c);
        ts_begin(c, 0);
        auto results = builder.record_builds(c.cmd, inputs, 1, ring);
        ts_end(c, 0);
        submit_wait(c);
        auto t = ts_read(c, 1);
        if (c.has_timestamps) gpu_build = ticks_ms(c, t[0], t[1]);
        std::vector<rtas::vk::blas_object> objs;
        for (auto& r : results) {
            if (!r) { std::fprintf(stderr, "bench_gpu: record_builds: %s\n", r.error().message.c_str()); std::exit(1); }
            objs.push_back(*r);
            if (r->compaction_query >= 0) ++pending;
        }
        std::vector<rtas::vk::blas_object*> ptrs;
        for (auto& o : objs) ptrs.push_back(&o);
        begin(c);
        ts_begin(c, 0);
        rep = builder.record_compactions(c.cmd, ptrs, 2, 1, ring);
        ts_end(c, 0);
        submit_wait(c);
        t = ts_read(c, 1);
        if (c.has_timestamps) gpu_copy = ticks_ms(c, t[0], t[1]);
        ring.collect(2);
        for (auto& o : objs) builder.retire(o, 2, ring);
        ring.flush();
    }
    const double ratio = rep.bytes_before ? double(rep.bytes_after) / double(rep.bytes_before) : nan_v;
    std::printf("\n[3] Compaction: %u meshes x %u triangles (record_compactions, min_compaction_saving = 0)\n", count,
                m.triangles_per_mesh);
    std::printf("  queries %u, copies recorded %u, skipped %u, not ready %u, failed %u\n", pending, rep.recorded,
                rep.skipped, rep.not_ready, rep.failed);
    std::printf("  bytes before %s, after %s: after/before %.3f (saves %.1f%%)\n", fmt_mib(double(rep.bytes_before)).c_str(),
                fmt_mib(double(rep.bytes_after)).c_str(), ratio, (1.0 - ratio) * 100.0);
    std::printf("  GPU: build (ALLOW_COMPACTION) %s ms, compacting copies %s ms\n", fmt_ms(gpu_build).c_str(), fmt_ms(gpu_copy).c_str());
    section s("compaction_" + std::to_string(count) + "x" + std::to_string(m.triangles_per_mesh));
    s.w.num("meshes", count);
    s.w.num("triangles_per_mesh", m.triangles_per_mesh);
    s.w.num("copies_recorded", rep.recorded);
    s.w.num("skipped", rep.skipped);
    s.w.num("not_ready", rep.not_ready);
    s.w.num("bytes_before", double(rep.bytes_before));
    s.w.num("bytes_after", double(rep.bytes_after));
    s.w.num("after_over_before", ratio);
    s.w.num("gpu_build_ms", gpu_build);
    s.w.num("gpu_compact_copy_ms", gpu_copy);
    destroy(c, m.vertices);
    destroy(c, m.indices);
}

} // namespace bench_gpu
