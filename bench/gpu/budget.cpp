// bench_gpu sections 7 and 8: budgets while meshes stream into a running frame loop through the manager. Both
// drive one loop (run_stream): frames are synchronous (submit and wait), so the manager reads each frame's
// timestamps at the next begin_frame; the per-frame BLAS GPU time is taken from timestamps around pump.
//
// 7 (--sections budget): the manager's GPU-time budget (manager_create_info::device.gpu_time) against fixed
// triangle budgets. Goal (issue 14): with a 2 ms budget, the 95th percentile of the per-frame BLAS GPU time while
// the meshes stream in is within 1.25x of the budget, and the frames until every mesh is ready are no more than
// with the best fixed triangle budget whose p95 meets the same cap. The meshes are all requested in the first
// frame. Full mode: 1,000 meshes of 100..100k triangles (log-uniform, shuffled, the mixed set of [1b]); quick mode
// (lavapipe): 1,000 meshes of 100..2,000 triangles, since a mesh whose build alone takes longer than the budget goes
// alone and sets the percentile by itself (lavapipe builds about 2,000 triangles per ms).
//
// 8 (--sections stream, P3 of issue 11): how five strategies spread the builds of a stream over frames. 1,000
// meshes of the mixed set arrive while the loop runs: a quarter in frame 1 (the level's first set), then bursts of
// 4..28 meshes every 4th frame; every 100th mesh is a hero far larger than the rest (4M triangles; quick: 12k), a
// job larger than the budget. Strategies: one mesh per frame (the seed's way), all at once (no budget: every
// request built in the frame it arrives), a triangle budget, a byte budget (the device's BLAS + build scratch size
// of each mesh as its byte estimate) and the GPU-time budget of section 7. The fixed budgets are the 2 ms budget
// converted at the device's measured rate: every mesh built once in batches of about the budget's size, its
// triangles and bytes per millisecond of GPU time (what an engine would calibrate). Per strategy: largest and p95
// frame against the budget, with frames that hold a single job larger than the budget (the queue's progress rule)
// counted and left out of the goal [largest other frame <= 1.25x the budget], and the frames until all are ready.
// The per-frame series go into the JSON (bench_report.py plots them). Quick mode: 100..3,000 triangles.
#include "bench_gpu.hpp"

#include <rtas/vulkan/manager.hpp>

namespace bench_gpu {
namespace {
// One mesh of the stream: one surface of the benchmark's mesh set.
struct stream_mesh {
    std::uint64_t key = 0;
    const rtas::surface_desc* surface = nullptr;
    std::uint64_t bytes = 0; // the byte estimate the build queue sees; 0: rtas's default (triangles x 128)
};

// One stream mesh per surface of `m` (keys 1..n), and the triangles of all of them in `total`.
std::vector<stream_mesh> stream_meshes(const mesh_set& m, std::uint64_t& total) {
    std::vector<stream_mesh> meshes(m.surfaces.size());
    total = 0;
    for (std::size_t i = 0; i < meshes.size(); ++i) {
        meshes[i] = {i + 1, &m.surfaces[i]};
        total += m.surfaces[i].triangle_count;
    }
    return meshes;
}
} // namespace
} // namespace bench_gpu

template <>
struct rtas::mesh_traits<bench_gpu::stream_mesh> {
    static std::uint64_t key(const bench_gpu::stream_mesh& m) { return m.key; }
    static std::size_t surface_count(const bench_gpu::stream_mesh&) { return 1; }
    static rtas::surface_desc surface(const bench_gpu::stream_mesh& m, std::size_t) { return *m.surface; }
    static std::uint64_t byte_estimate(const bench_gpu::stream_mesh& m) {
        return m.bytes != 0 ? m.bytes : std::uint64_t{m.surface->triangle_count} * rtas::default_bytes_per_triangle;
    }
};

namespace bench_gpu {
namespace {

double percentile(std::vector<double> v, double p) {
    if (v.empty()) return 0;
    std::sort(v.begin(), v.end());
    const std::size_t i = std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(p * double(v.size())) - 1));
    return v[i];
}

double mean(const std::vector<double>& v) {
    double sum = 0;
    for (double x : v) sum += x;
    return v.empty() ? 0 : sum / double(v.size());
}

// The mixed set's sizes (100..100k triangles, log-uniform) mapped log-uniformly onto 100..top.
std::vector<std::uint32_t> squeezed_triangles(std::uint32_t count, double top) {
    std::vector<std::uint32_t> tris = mixed_triangles(count);
    const double e = std::log(top / 100.0) / std::log(1000.0);
    for (auto& t : tris) t = std::max<std::uint32_t>(100, static_cast<std::uint32_t>(std::lround(100.0 * std::pow(double(t) / 100.0, e))));
    return tris;
}

// One frame of a stream.
struct stream_frame {
    double gpu_ms = 0;             // timestamps around pump
    double cpu_ms = 0;             // host time of begin_frame, the frame's requests and pump
    std::uint32_t built = 0;       // builds pump recorded
    std::uint64_t triangles = 0;   // of those builds
    std::uint64_t bytes = 0;       // of those builds: their meshes' byte estimates
    std::uint32_t copies = 0;      // compaction copies recorded
    std::uint32_t ready = 0;       // meshes ready after this frame, in all
    bool work = false;             // BLAS work recorded (builds, refits, copies)
};

struct stream_run {
    std::vector<stream_frame> frames;         // frame k + 1 at [k]
    std::vector<std::uint64_t> ready_frame;   // per mesh: the frame whose pump recorded its build
    double wall_ms = 0;                       // host time of the whole stream
    rtas::vk::device_budget_stats device{};
};

// Streams `meshes` through one manager: mesh i is requested in frame arrival[i] (ascending; empty: all in frame 1),
// and every frame is begin_frame, the frame's requests, pump, submit and wait, until every mesh is ready and a
// frame records no BLAS work.
stream_run run_stream(context& c, std::span<const stream_mesh> meshes, std::span<const std::uint64_t> arrival,
                      const rtas::build_budget& budget, double frame_ns) {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.budget = budget;
    info.device.gpu_time.frame_ns = frame_ns;
    info.device.gpu_time.queue_family_index = c.queue_family;
    auto mgr = must(rtas::vk::manager::create(c.d, info), "manager::create");
    stream_run r;
    r.ready_frame.assign(meshes.size(), 0);
    std::vector<rtas::blas_handle> handles(meshes.size());
    std::vector<std::uint32_t> waiting; // requested, not ready yet
    std::size_t next = 0;
    std::uint32_t ready = 0;
    const auto t0 = clock_type::now();
    for (std::uint64_t frame = 1;; ++frame) {
        stream_frame f;
        const auto c0 = clock_type::now();
        must(mgr.begin_frame(frame, frame - 1), "begin_frame");
        const std::size_t first = next;
        for (; next < meshes.size() && (arrival.empty() || arrival[next] <= frame); ++next)
            handles[next] = must(mgr.request(meshes[next]), "request").handle;
        const double request_ms = ms_since(c0);
        begin(c);
        ts_begin(c, 0);
        const auto c1 = clock_type::now();
        const auto rep = mgr.pump(c.cmd);
        f.cpu_ms = request_ms + ms_since(c1);
        ts_end(c, 0);
        submit_wait(c);
        if (rep.first_error) {
            std::fprintf(stderr, "bench_gpu: stream: %s\n", rep.first_error->message.c_str());
            std::exit(1);
        }
        const auto t = ts_read(c, 1);
        f.gpu_ms = ticks_ms(c, t[0], t[1]);
        f.built = rep.built;
        f.triangles = rep.triangles;
        f.copies = rep.compaction.recorded;
        f.work = rep.built + rep.refit + rep.compaction.recorded > 0;
        for (std::size_t i = first; i < next; ++i) waiting.push_back(static_cast<std::uint32_t>(i));
        if (rep.built > 0) // which meshes this pump built: their byte estimates and the frame they became ready
            std::erase_if(waiting, [&](std::uint32_t i) {
                const auto* e = mgr.cache().get(handles[i]);
                if (e == nullptr || !rtas::is_ready(e->state)) return false;
                f.bytes += rtas::mesh_access<stream_mesh>::byte_estimate(meshes[i]);
                r.ready_frame[i] = frame;
                ++ready;
                return true;
            });
        f.ready = ready;
        r.frames.push_back(f);
        if (next == meshes.size() && ready == meshes.size() && !f.work) break;
        if (frame > 200000) {
            std::fprintf(stderr, "bench_gpu: stream: the stream did not finish\n");
            std::exit(1);
        }
    }
    r.wall_ms = ms_since(t0);
    r.device = mgr.device_stats();
    vkDeviceWaitIdle(c.device);
    mgr.shutdown();
    return r;
}

// ------------------------------------------------------------------------------------------------- section 7

struct budget_result {
    int frames = 0;          // frames until every mesh was ready and nothing was left to record
    double p95_ms = 0, max_ms = 0, mean_ms = 0;
    double wall_ms = 0;      // host time of the whole stream
    int alone_over = 0;      // frames whose one build alone was over the cap
    rtas::vk::device_budget_stats device{};
};

// Section 7's view of a stream: the frames with BLAS work, all meshes requested in frame 1.
budget_result run_budget(context& c, std::span<const stream_mesh> meshes, const rtas::build_budget& budget,
                         double frame_ns, double cap_ms) {
    const stream_run s = run_stream(c, meshes, {}, budget, frame_ns);
    budget_result r;
    std::vector<double> times;
    for (std::size_t k = 0; k < s.frames.size(); ++k) {
        const stream_frame& f = s.frames[k];
        if (!f.work) continue;
        times.push_back(f.gpu_ms);
        r.frames = static_cast<int>(k + 1);
        if (f.built == 1 && f.gpu_ms > cap_ms) ++r.alone_over;
    }
    r.wall_ms = s.wall_ms;
    r.device = s.device;
    r.p95_ms = percentile(times, 0.95);
    r.max_ms = percentile(times, 1.0);
    r.mean_ms = mean(times);
    return r;
}

// ------------------------------------------------------------------------------------------------- section 8 (P3)

// The frame at which each of `count` meshes is requested: a quarter in frame 1, then bursts of 4..28 meshes (a
// fixed pseudo-random sequence, the same on every machine) every 4th frame from frame 5.
std::vector<std::uint64_t> stream_arrivals(std::uint32_t count) {
    std::vector<std::uint64_t> a(count, 1);
    std::uint32_t i = count / 4, x = 12345;
    for (std::uint64_t frame = 5; i < count; frame += 4) {
        x = x * 1664525u + 1013904223u;
        for (std::uint32_t k = 4 + (x >> 16) % 25; k > 0 && i < count; --k) a[i++] = frame;
    }
    return a;
}

// What the device builds per millisecond of GPU time, in triangles and in the meshes' byte estimates.
struct device_rate {
    double triangles_per_ms = 0, bytes_per_ms = 0;
    std::uint64_t batch_triangles = 0; // the calibration batches' target size
};

// Builds every mesh once through one blas_builder in consecutive batches of at least `target` triangles (a mesh
// larger than that alone), GPU-timed, and sets each mesh's byte estimate to its BLAS + build scratch size. Rates:
// triangles and bytes over the batches' summed GPU time. Every BLAS is kept until the end, as the stream keeps
// them: lavapipe builds into fresh memory several times slower than into memory just freed and reused (its device
// memory is host memory: page faults, cold caches), so a rate measured while retiring each batch would overstate
// what the stream gets (docs/PERFORMANCE.md, P3).
device_rate measure_rate(context& c, std::vector<stream_mesh>& meshes, std::uint64_t target) {
    auto alloc = must(rtas::vk::block_allocator::create(c.d), "block_allocator::create");
    auto ring = make_ring(c, alloc);
    auto builder = must(rtas::vk::blas_builder::create(c.d, alloc, {.compaction_query_capacity = 0}), "blas_builder::create");
    device_rate rate;
    rate.batch_triangles = target;
    double ms = 0, tris = 0, bytes = 0;
    std::uint64_t frame = 0;
    std::vector<rtas::vk::blas_build_input> inputs;
    std::vector<rtas::vk::blas_object> kept;
    for (std::size_t i = 0; i < meshes.size();) {
        const std::size_t first = i;
        inputs.clear();
        for (std::uint64_t sum = 0; i < meshes.size() && sum < target; ++i) {
            inputs.push_back({.surfaces = std::span<const rtas::surface_desc>(meshes[i].surface, 1)});
            sum += meshes[i].surface->triangle_count;
        }
        ++frame;
        begin(c);
        ts_begin(c, 0);
        auto res = builder.record_builds(c.cmd, inputs, frame, ring);
        ts_end(c, 0);
        submit_wait(c);
        const auto t = ts_read(c, 1);
        ms += ticks_ms(c, t[0], t[1]);
        for (std::size_t k = 0; k < res.size(); ++k) {
            rtas::vk::blas_object o = must(std::move(res[k]), "record_builds");
            meshes[first + k].bytes = o.build_size + o.build_scratch_size;
            tris += meshes[first + k].surface->triangle_count;
            bytes += double(meshes[first + k].bytes);
            kept.push_back(o);
        }
    }
    for (auto& o : kept) builder.retire(o, frame, ring);
    ring.flush();
    rate.triangles_per_ms = tris / ms;
    rate.bytes_per_ms = bytes / ms;
    return rate;
}

// How a strategy limits a frame, for telling a frame held by one job larger than the limit from the others.
enum class limit_kind { none, triangles, bytes, time };

struct strategy {
    const char* key;  // JSON
    const char* name; // for people
    rtas::build_budget budget;
    double frame_ns;  // device.gpu_time.frame_ns (0: none)
    limit_kind limit;
};

// A frame's BLAS builds in the strategy's own unit, relative to its per-frame limit (triangles / max_triangles,
// bytes / max_bytes); for a strategy limited by builds, by time or not at all: the builds' GPU time predicted at
// the calibrated rate, relative to the time budget.
double frame_load(const strategy& s, const stream_frame& f, const device_rate& rate, double budget_ms) {
    switch (s.limit) {
    case limit_kind::triangles: return double(f.triangles) / double(s.budget.max_triangles);
    case limit_kind::bytes: return double(f.bytes) / double(s.budget.max_bytes);
    case limit_kind::none:
    case limit_kind::time: break;
    }
    return double(f.triangles) / rate.triangles_per_ms / budget_ms;
}

struct stream_summary {
    int ready_frame = 0;            // the frame the last mesh became ready
    int work_frames = 0;            // frames with BLAS work
    double max_ms = 0, p95_ms = 0, mean_ms = 0;   // GPU, frames with work
    double max_cpu_ms = 0, p95_cpu_ms = 0;        // library CPU, every frame
    int lone = 0;                   // frames holding one job larger than the limit
    double max_other_ms = 0, p95_other_ms = 0; // over the frames with work that are not such frames
    double max_other_load = 0;      // its load (frame_load), the largest over those frames
    double mean_wait = 0, max_wait = 0; // frames from request to ready, per mesh
};

stream_summary summarize(const strategy& s, const stream_run& r, std::span<const std::uint64_t> arrival,
                         const device_rate& rate, double budget_ms) {
    stream_summary m;
    std::vector<double> gpu, other, cpu;
    for (std::size_t k = 0; k < r.frames.size(); ++k) {
        const stream_frame& f = r.frames[k];
        cpu.push_back(f.cpu_ms);
        if (!f.work) continue;
        gpu.push_back(f.gpu_ms);
        ++m.work_frames;
        const double load = frame_load(s, f, rate, budget_ms);
        if (f.built == 1 && load > 1.0) {
            ++m.lone;
            continue;
        }
        other.push_back(f.gpu_ms);
        m.max_other_load = std::max(m.max_other_load, load);
    }
    m.max_other_ms = percentile(other, 1.0);
    m.p95_other_ms = percentile(other, 0.95);
    m.max_ms = percentile(gpu, 1.0);
    m.p95_ms = percentile(gpu, 0.95);
    m.mean_ms = mean(gpu);
    m.max_cpu_ms = percentile(cpu, 1.0);
    m.p95_cpu_ms = percentile(cpu, 0.95);
    std::vector<double> wait(arrival.size());
    for (std::size_t i = 0; i < arrival.size(); ++i) {
        wait[i] = double(r.ready_frame[i] - arrival[i]);
        m.ready_frame = std::max(m.ready_frame, static_cast<int>(r.ready_frame[i]));
    }
    m.mean_wait = mean(wait);
    m.max_wait = percentile(wait, 1.0);
    return m;
}

// The per-frame series of one run, for the JSON.
json_writer series_json(const stream_run& r, const stream_summary& m, double budget_ms) {
    json_writer w;
    w.nums({{"ready_frame", m.ready_frame}, {"work_frames", m.work_frames}, {"max_ms", m.max_ms}, {"p95_ms", m.p95_ms},
            {"mean_ms", m.mean_ms}, {"max_over_budget", m.max_ms / budget_ms}, {"p95_over_budget", m.p95_ms / budget_ms},
            {"lone_frames", m.lone}, {"max_other_ms", m.max_other_ms}, {"max_other_over_budget", m.max_other_ms / budget_ms},
            {"p95_other_ms", m.p95_other_ms}, {"p95_other_over_budget", m.p95_other_ms / budget_ms},
            {"max_other_load", m.max_other_load}, {"max_cpu_ms", m.max_cpu_ms}, {"p95_cpu_ms", m.p95_cpu_ms},
            {"mean_wait_frames", m.mean_wait}, {"max_wait_frames", m.max_wait}, {"wall_ms", r.wall_ms}});
    std::vector<double> gpu, cpu, built, tris, bytes, copies, ready;
    for (const stream_frame& f : r.frames) {
        gpu.push_back(f.gpu_ms);
        cpu.push_back(f.cpu_ms);
        built.push_back(f.built);
        tris.push_back(double(f.triangles));
        bytes.push_back(double(f.bytes));
        copies.push_back(f.copies);
        ready.push_back(f.ready);
    }
    w.array("gpu_ms", gpu);
    w.array("cpu_ms", cpu);
    w.array("built", built);
    w.array("triangles", tris);
    w.array("bytes", bytes);
    w.array("copies", copies);
    w.array("ready", ready);
    return w;
}

} // namespace

void bench_budget(context& c, const options& opt, std::uint32_t count, double budget_ms) {
    std::printf("\n[7] GPU-time budget vs fixed triangle budgets: %u meshes streaming in, budget %.2f ms\n", count, budget_ms);
    if (!c.has_timestamps) {
        std::printf("  skipped: the queue has no timestamps\n");
        return;
    }
    // The mixed set's sizes, scaled down in quick mode (see the header comment).
    const std::vector<std::uint32_t> tris = opt.quick ? squeezed_triangles(count, 2000) : mixed_triangles(count);
    mesh_set m = make_meshes(c, tris);
    std::uint64_t total = 0;
    std::vector<stream_mesh> meshes = stream_meshes(m, total);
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
        const auto r = run_budget(c, meshes, {.max_triangles = t}, 0, cap);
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
    const auto r = run_budget(c, meshes, {.max_triangles = 4000}, budget_ms * 1e6, cap);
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

void bench_stream(context& c, const options& opt, std::uint32_t count, double budget_ms) {
    std::printf("\n[8] P3 streaming: %u meshes arriving in a running frame loop, five strategies, budget %.2f ms\n", count,
                budget_ms);
    if (!c.has_timestamps) {
        std::printf("  skipped: the queue has no timestamps\n");
        return;
    }
    std::vector<std::uint32_t> tris = opt.quick ? squeezed_triangles(count, 3000) : mixed_triangles(count);
    const std::uint32_t hero = opt.quick ? 12000 : 4000000;
    std::uint32_t heroes = 0;
    for (std::uint32_t i = 50; i < count; i += 100, ++heroes) tris[i] = hero;
    mesh_set set = make_meshes(c, tris);
    std::uint64_t total = 0;
    std::vector<stream_mesh> meshes = stream_meshes(set, total);
    const std::vector<std::uint64_t> arrival = stream_arrivals(count);
    const double cap = 1.25 * budget_ms;

    // The device's rate: a first guess from batches of 16 meshes' size, then every mesh in batches of about the
    // budget's size at that guess (which also sets every mesh's byte estimate).
    std::uint64_t guess = 0;
    for (std::uint32_t i = 0; i < std::min(count, 16u); ++i) guess += set.surfaces[i].triangle_count;
    std::vector<stream_mesh> probe(meshes.begin(), meshes.begin() + std::min<std::size_t>(count, 64));
    const device_rate first = measure_rate(c, probe, guess);
    const device_rate rate =
        measure_rate(c, meshes, std::max<std::uint64_t>(1, static_cast<std::uint64_t>(budget_ms * first.triangles_per_ms)));
    const auto budget_triangles = static_cast<std::uint64_t>(budget_ms * rate.triangles_per_ms);
    const auto budget_bytes = static_cast<std::uint64_t>(budget_ms * rate.bytes_per_ms);
    std::printf("  %" PRIu64 " triangles in all, %u..%u per mesh (%u heroes of %u); %u requested in frame 1, the rest in "
                "bursts until frame %" PRIu64 "\n", total, *std::min_element(tris.begin(), tris.end()),
                *std::max_element(tris.begin(), tris.end()), heroes, hero, count / 4, arrival.back());
    std::printf("  device rate (every mesh built once, batches of ~%" PRIu64 " triangles): %.0f triangles/ms, %.2f MiB/ms "
                "-> %.2f ms = %" PRIu64 " triangles = %s\n", rate.batch_triangles, rate.triangles_per_ms,
                rate.bytes_per_ms / 1048576.0, budget_ms, budget_triangles, fmt_mib(double(budget_bytes)).c_str());

    const strategy strategies[] = {
        {"one_per_frame", "one per frame (seed)", {.max_builds = 1}, 0, limit_kind::none},
        {"all_at_once", "all at once", {}, 0, limit_kind::none},
        {"triangle_budget", "triangle budget", {.max_triangles = budget_triangles}, 0, limit_kind::triangles},
        {"byte_budget", "byte budget", {.max_bytes = budget_bytes}, 0, limit_kind::bytes},
        // warm-up slices of the triangle budget until the build fit has its samples, then the time
        {"time_budget", "GPU-time budget", {.max_triangles = budget_triangles}, budget_ms * 1e6, limit_kind::time},
    };
    section s("stream_" + std::to_string(count));
    s.w.nums({{"meshes", count}, {"triangles", double(total)}, {"heroes", heroes}, {"hero_triangles", hero},
              {"first_frame_requests", count / 4}, {"last_arrival_frame", double(arrival.back())},
              {"budget_ms", budget_ms}, {"cap_ms", cap}, {"rate_triangles_per_ms", rate.triangles_per_ms},
              {"rate_bytes_per_ms", rate.bytes_per_ms}, {"rate_batch_triangles", double(rate.batch_triangles)},
              {"budget_triangles", double(budget_triangles)}, {"budget_bytes", double(budget_bytes)}});
    std::vector<double> requested(arrival.back(), 0.0);
    for (const std::uint64_t a : arrival) requested[a - 1] += 1;
    s.w.array("requested", requested);
    json_writer runs_json; // strategy key -> its figures and per-frame series, in the order run
    std::printf("  %-21s %6s %8s %8s %5s %9s %9s %6s %8s %9s  %s\n", "strategy", "ready@", "max ms", "p95 ms", "lone",
                "other/B", "p95 oth/B", "load", "cpu p95", "mean wait", "other/B over reps");
    for (const strategy& st : strategies) {
        // --reps runs; the one whose largest other frame is the median stands for the strategy (one stall of a
        // shared machine sets a run's largest frame; the spread over the runs is reported beside it).
        std::vector<stream_run> runs;
        std::vector<stream_summary> sums;
        std::vector<double> other_ms, other_load;
        for (int k = 0; k < opt.reps; ++k) {
            runs.push_back(run_stream(c, meshes, arrival, st.budget, st.frame_ns));
            sums.push_back(summarize(st, runs.back(), arrival, rate, budget_ms));
            other_ms.push_back(sums.back().max_other_ms);
            other_load.push_back(sums.back().max_other_load);
        }
        std::vector<std::size_t> by(runs.size());
        std::iota(by.begin(), by.end(), std::size_t{0});
        std::sort(by.begin(), by.end(), [&](std::size_t a, std::size_t b) { return other_ms[a] < other_ms[b]; });
        const std::size_t mid = by[by.size() / 2];
        const stream_summary& m = sums[mid];
        const bool goal = m.max_other_ms <= cap;
        std::printf("  %-21s %6d %8.3f %8.3f %5d %8.2fx %8.2fx %5.2fx %8.4f %9.1f  %5.2f..%.2fx%s\n", st.name,
                    m.ready_frame, m.max_ms, m.p95_ms, m.lone, m.max_other_ms / budget_ms, m.p95_other_ms / budget_ms,
                    m.max_other_load, m.p95_cpu_ms, m.mean_wait, other_ms[by.front()] / budget_ms,
                    other_ms[by.back()] / budget_ms, st.limit == limit_kind::none ? "" : goal ? "  meets 1.25x" : "  over 1.25x");
        json_writer w = series_json(runs[mid], m, budget_ms);
        w.str("name", st.name);
        w.num("goal_met", st.limit == limit_kind::none ? nan_v : goal ? 1 : 0);
        w.array("reps_max_other_ms", other_ms);
        w.array("reps_max_other_load", other_load); // a slice over its limit, or a frame the machine slowed down
        runs_json.object(st.key, w);
    }
    s.w.object("strategies", runs_json);
    std::printf("  ready@: frame the last mesh was ready; max, p95: GPU ms over the frames with BLAS work; lone: frames "
                "holding one job larger than the limit; other/B, p95 oth/B: the largest and the p95 of the other frames "
                "over the budget (the goal: other/B <= 1.25x); load: the largest other frame in the strategy's own "
                "unit / its limit (predicted time where it has none); cpu p95: library CPU ms per frame; mean wait: "
                "frames from request to ready; the run of median other/B of %d shown\n", opt.reps);
    destroy(c, set.vertices);
    destroy(c, set.indices);
}

} // namespace bench_gpu
