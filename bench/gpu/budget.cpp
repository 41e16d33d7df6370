// bench_gpu section 7 (--sections budget): the manager's GPU-time budget (manager_create_info::device.gpu_time)
// against fixed triangle budgets, while a stream of meshes comes in.
//
// Goal (issue 14): with a 2 ms budget, the 95th percentile of the per-frame BLAS GPU time (timestamps around
// pump) while the meshes stream in is within 1.25x of the budget, and the frames until every mesh is ready are no
// more than with the best fixed triangle budget whose p95 meets the same cap. The meshes are all requested in the
// first frame; frames are synchronous (submit and wait), so the manager reads each frame's timestamps at the next
// begin_frame. Full mode: 1,000 meshes of 100..100k triangles (log-uniform, shuffled, the mixed set of [1b]);
// quick mode (lavapipe): 1,000 meshes of 100..2,000 triangles, since a mesh whose build alone takes longer than
// the budget goes alone and sets the percentile by itself (lavapipe builds about 2,000 triangles per ms).
#include "bench_gpu.hpp"

#include <rtas/vulkan/manager.hpp>

namespace bench_gpu {
namespace {
// One mesh of the stream: one surface of the benchmark's mesh set.
struct stream_mesh {
    std::uint64_t key = 0;
    const rtas::surface_desc* surface = nullptr;
};
} // namespace
} // namespace bench_gpu

template <>
struct rtas::mesh_traits<bench_gpu::stream_mesh> {
    static std::uint64_t key(const bench_gpu::stream_mesh& m) { return m.key; }
    static std::size_t surface_count(const bench_gpu::stream_mesh&) { return 1; }
    static rtas::surface_desc surface(const bench_gpu::stream_mesh& m, std::size_t) { return *m.surface; }
};

namespace bench_gpu {
namespace {

struct stream_result {
    int frames = 0;          // frames until every mesh was ready and nothing was left to record
    double p95_ms = 0, max_ms = 0, mean_ms = 0;
    double wall_ms = 0;      // host time of the whole stream
    int alone_over = 0;      // frames whose one build alone was over the cap
    rtas::vk::device_budget_stats device{};
};

double percentile(std::vector<double> v, double p) {
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    const std::size_t i = std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(p * double(v.size())) - 1));
    return v[i];
}

// Streams every mesh through one manager: frame 1 requests them all, then begin_frame / pump until all are ready.
stream_result run_stream(context& c, const std::vector<stream_mesh>& meshes, const rtas::build_budget& budget,
                         double frame_ns, double cap_ms) {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.budget = budget;
    info.device.gpu_time.frame_ns = frame_ns;
    info.device.gpu_time.queue_family_index = c.queue_family;
    auto mgr = must(rtas::vk::manager::create(c.d, info), "manager::create");
    stream_result r;
    std::vector<double> times;
    const auto t0 = clock_type::now();
    std::uint64_t frame = 0;
    for (;;) {
        ++frame;
        must(mgr.begin_frame(frame, frame - 1), "begin_frame");
        if (frame == 1)
            for (const auto& m : meshes) (void)must(mgr.request(m), "request");
        begin(c);
        ts_begin(c, 0);
        const auto rep = mgr.pump(c.cmd);
        ts_end(c, 0);
        submit_wait(c);
        if (rep.first_error) {
            std::fprintf(stderr, "bench_gpu: budget: %s\n", rep.first_error->message.c_str());
            std::exit(1);
        }
        const auto t = ts_read(c, 1);
        const double ms = ticks_ms(c, t[0], t[1]);
        const bool work = rep.built + rep.refit + rep.compaction.recorded > 0;
        if (work) {
            times.push_back(ms);
            r.frames = static_cast<int>(frame);
            if (rep.built == 1 && ms > cap_ms) ++r.alone_over;
        }
        const bool all_ready = mgr.queue().empty() && mgr.cache().size() == meshes.size() &&
                               mgr.stats().blas_built == meshes.size();
        if (all_ready && !work) break;
        if (frame > 200000) {
            std::fprintf(stderr, "bench_gpu: budget: the stream did not finish\n");
            std::exit(1);
        }
    }
    r.wall_ms = ms_since(t0);
    r.device = mgr.device_stats();
    vkDeviceWaitIdle(c.device);
    mgr.shutdown();
    r.p95_ms = percentile(times, 0.95);
    r.max_ms = percentile(times, 1.0);
    double sum = 0;
    for (double v : times) sum += v;
    r.mean_ms = times.empty() ? 0 : sum / double(times.size());
    return r;
}

} // namespace

void bench_budget(context& c, const options& opt, std::uint32_t count, double budget_ms) {
    std::printf("\n[7] GPU-time budget vs fixed triangle budgets: %u meshes streaming in, budget %.2f ms\n", count, budget_ms);
    if (!c.has_timestamps) {
        std::printf("  skipped: the queue has no timestamps\n");
        return;
    }
    // The mixed set's sizes, scaled down in quick mode (see the header comment).
    std::vector<std::uint32_t> tris = mixed_triangles(count);
    if (opt.quick)
        for (auto& t : tris) t = std::max<std::uint32_t>(100, static_cast<std::uint32_t>(std::lround(100.0 * std::pow(double(t) / 100.0, std::log(20.0) / std::log(1000.0)))));
    mesh_set m = make_meshes(c, tris);
    std::vector<stream_mesh> meshes(count);
    std::uint64_t total = 0;
    for (std::uint32_t i = 0; i < count; ++i) {
        meshes[i] = {i + 1, &m.surfaces[i]};
        total += m.surfaces[i].triangle_count;
    }
    const double cap = 1.25 * budget_ms;
    std::printf("  %" PRIu64 " triangles in all, %u..%u per mesh; cap = 1.25 x budget = %.2f ms (p95 of frames with BLAS work)\n",
                total, *std::min_element(tris.begin(), tris.end()), *std::max_element(tris.begin(), tris.end()), cap);
    section s("budget_" + std::to_string(count));
    s.w.num("meshes", count);
    s.w.num("triangles", double(total));
    s.w.num("budget_ms", budget_ms);
    s.w.num("cap_ms", cap);

    // Fixed triangle budgets, doubling.
    const std::vector<std::uint64_t> fixed = opt.quick ? std::vector<std::uint64_t>{1000, 2000, 4000, 8000, 16000, 32000}
                                                       : std::vector<std::uint64_t>{16000, 64000, 256000, 1000000, 4000000};
    int best_frames = -1;
    std::uint64_t best_budget = 0;
    std::printf("  %-22s %7s %9s %9s %9s %8s %9s\n", "budget", "frames", "p95 ms", "max ms", "mean ms", "alone>", "wall ms");
    for (const std::uint64_t t : fixed) {
        const auto r = run_stream(c, meshes, {.max_triangles = t}, 0, cap);
        const bool meets = r.p95_ms <= cap;
        std::printf("  %-22s %7d %9.3f %9.3f %9.3f %8d %9.1f%s\n", (std::to_string(t) + " triangles").c_str(), r.frames,
                    r.p95_ms, r.max_ms, r.mean_ms, r.alone_over, r.wall_ms, meets ? "  meets the cap" : "");
        const std::string k = "fixed_" + std::to_string(t);
        s.w.num(k + "_frames", r.frames);
        s.w.num(k + "_p95_ms", r.p95_ms);
        s.w.num(k + "_max_ms", r.max_ms);
        if (meets && (best_frames < 0 || r.frames < best_frames)) {
            best_frames = r.frames;
            best_budget = t;
        }
    }
    // The time budget: warm-up slices of 4,000 triangles until the build fit has samples, then the time.
    const auto r = run_stream(c, meshes, {.max_triangles = 4000}, budget_ms * 1e6, cap);
    const bool meets = r.p95_ms <= cap;
    std::printf("  %-22s %7d %9.3f %9.3f %9.3f %8d %9.1f%s\n", "time budget", r.frames, r.p95_ms, r.max_ms, r.mean_ms,
                r.alone_over, r.wall_ms, meets ? "  meets the cap" : "");
    const auto& e = r.device.estimate[0];
    std::printf("  model: build %.0f ns + %.1f ns/triangle (%" PRIu64 " samples), refit %.0f + %.1f, copy %.0f + %.4f ns/byte\n",
                e.per_item, e.per_unit, r.device.samples[0], r.device.estimate[1].per_item, r.device.estimate[1].per_unit,
                r.device.estimate[2].per_item, r.device.estimate[2].per_unit);
    std::printf("  build fit: spread (relative prediction error) %.3f, 95th percentile of measured / predicted %.2f: "
                "slices aimed at %.3f ms\n", r.device.spread[0], r.device.ratio_quantile[0],
                budget_ms / std::max(1.0, r.device.ratio_quantile[0]));
    std::printf("  compaction: %s, measured saving %.1f%% over %" PRIu64 " queries\n",
                r.device.compaction_enabled ? "on" : "off", 100.0 * r.device.compaction_saving, r.device.compaction_samples);
    std::printf("  goal: p95 %.3f ms %s cap %.2f ms; frames %d vs best fixed (%" PRIu64 " triangles) %d: %s\n", r.p95_ms,
                meets ? "<=" : ">", cap, r.frames, best_budget, best_frames,
                best_frames < 0 ? "no fixed budget meets the cap" : r.frames <= best_frames ? "no worse" : "worse");
    s.w.num("time_frames", r.frames);
    s.w.num("time_p95_ms", r.p95_ms);
    s.w.num("time_max_ms", r.max_ms);
    s.w.num("time_mean_ms", r.mean_ms);
    s.w.num("time_alone_over", r.alone_over);
    s.w.num("best_fixed_triangles", double(best_budget));
    s.w.num("best_fixed_frames", best_frames);
    s.w.num("p95_over_budget", r.p95_ms / budget_ms);
    s.w.num("frames_over_best_fixed", best_frames > 0 ? double(r.frames) / best_frames : nan_v);
    s.w.num("model_build_ns_per_build", e.per_item);
    s.w.num("model_build_ns_per_triangle", e.per_unit);
    s.w.num("compaction_saving", r.device.compaction_saving);
    s.w.num("model_build_spread", r.device.spread[0]);
    s.w.num("model_build_ratio_p95", r.device.ratio_quantile[0]);
    destroy(c, m.vertices);
    destroy(c, m.indices);
}

} // namespace bench_gpu
