// bench_gpu section 6: the whole frame through the manager (P6): begin_frame + pump + the frame's TLAS, on the
// draw-list path (build_tlas over the engine's draw list, with the manager's default packer and with the plain one)
// and on the retained path (build_tlas_retained; movers through set_transforms, or every transform through
// set_all_transforms), static, 1% and 100% moving, against the GPU time of what the frame recorded.
#include "bench_gpu.hpp"

#include <rtas/vulkan/manager.hpp>

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 6. frame

namespace {

// retained: movers through set_transforms (handle, transform) pairs; retained_all: every transform through
// set_all_transforms (the engine keeps one transform per handle index and hands all of them over).
enum class frame_path { draw_list_defaults, draw_list_plain, retained, retained_all };

struct path_names {
    const char* name; // for people
    const char* key;  // JSON
};
constexpr path_names names_of[] = {{"draw list, defaults", "draw_list_defaults"},
                                   {"draw list, plain packer", "draw_list_plain"},
                                   {"retained", "retained"},
                                   {"retained, set_all_transforms", "retained_all"}};
const char* path_name(frame_path p) { return names_of[static_cast<int>(p)].name; }
const char* path_key(frame_path p) { return names_of[static_cast<int>(p)].key; }

struct frame_sample {
    double cpu = 0, gpu = 0;
    double thread = 0; // the thread's CPU time over the same interval as cpu
    const char* action = "";
};

} // namespace

void bench_frame(context& c, const options& opt, std::uint32_t n, std::uint32_t mesh_count, std::uint64_t& frame) {
    std::vector<std::uint32_t> tris(mesh_count, 64);
    mesh_set ms = make_meshes(c, tris);
    std::vector<frame_mesh> meshes(mesh_count);
    for (std::uint32_t k = 0; k < mesh_count; ++k) meshes[k] = {k + 1, {ms.surfaces[k]}};
    // Placements: the grid of make_instances (Morton order of cells), meshes round-robin.
    const std::vector<VkDeviceAddress> no_blas(1, 0);
    const instance_field field = make_instances(n, no_blas);
    std::vector<rtas::transform3x4> base(n);
    for (std::uint32_t i = 0; i < n; ++i) std::memcpy(&base[i], field.records[i].transform.matrix, sizeof(rtas::transform3x4));

    std::printf("  %7u instances over %u meshes of 64 triangles:\n", n, mesh_count);
    std::printf("    %-30s %-8s %14s %14s %12s %10s %10s\n", "path", "moving", "library CPU ms", "thread CPU ms", "GPU ms",
                "CPU / GPU", "TLAS u/b/n");
    section s("frame_" + std::to_string(n));
    s.w.num("instances", n);
    s.w.num("meshes", mesh_count);
    for (frame_path path :
         {frame_path::draw_list_defaults, frame_path::draw_list_plain, frame_path::retained, frame_path::retained_all}) {
        const bool retained = path == frame_path::retained || path == frame_path::retained_all;
        rtas::vk::manager_create_info info = steady_manager_info(c, n);
        if (path == frame_path::draw_list_plain) info.packer = {.coalesce = false, .spatial_order = false};
        auto rt = must(rtas::vk::manager::create(c.d, info), "manager::create");
        frame_draw_list draw;
        std::vector<rtas::instance_handle> handles;
        if (!retained) {
            draw.objects.resize(n);
            for (std::uint32_t i = 0; i < n; ++i) draw.objects[i] = {&meshes[i % mesh_count], base[i], i & 0xffffffu};
        }
        // One frame: library CPU from begin_frame to the TLAS call's return (moves included on the retained path:
        // the engine's set_transforms / set_all_transforms is the library's work there; on the draw-list path the
        // engine writes its own list), wall clock and the thread's CPU time (which leaves out time the thread was
        // not running: this machine is shared), GPU from timestamps around everything recorded.
        auto one_frame = [&](std::span<const rtas::instance_handle> movers, std::span<const rtas::transform3x4> to,
                             std::span<const rtas::transform3x4> all = {}) {
            frame_sample out;
            ++frame;
            begin(c);
            ts_begin(c, 0);
            const double th0 = thread_ms();
            const auto t0 = clock_type::now();
            must(rt.begin_frame(frame, frame - 1), "begin_frame");
            if (retained && handles.empty()) {
                handles.resize(n);
                for (std::uint32_t i = 0; i < n; ++i)
                    handles[i] = must(rt.instances().add(meshes[i % mesh_count], base[i], {.custom_index = i & 0xffffffu}),
                                      "instances().add");
            }
            if (!movers.empty()) must(rt.instances().set_transforms(movers, to), "set_transforms");
            if (!all.empty()) must(rt.instances().set_all_transforms(all), "set_all_transforms");
            const auto pumped = rt.pump(c.cmd);
            if (pumped.first_error) {
                std::fprintf(stderr, "bench_gpu: pump: %s\n", pumped.first_error->message.c_str());
                std::exit(1);
            }
            if (retained) {
                const auto r = must(rt.build_tlas_retained(c.cmd), "build_tlas_retained");
                out.action = r.decision.action == rtas::build_action::none ? "none" : r.updated ? "update" : "build";
            } else {
                const auto r = must(rt.build_tlas(c.cmd, draw), "build_tlas");
                out.action = r.updated ? "update" : "build";
            }
            out.cpu = ms_since(t0);
            out.thread = thread_ms() - th0;
            ts_end(c, 0);
            submit_wait(c);
            const auto t = ts_read(c, 1);
            out.gpu = c.has_timestamps ? ticks_ms(c, t[0], t[1]) : nan_v;
            return out;
        };
        // Until every BLAS is built and the TLAS has settled.
        for (int guard = 0; rt.stats().blas_built < mesh_count && guard < 1000; ++guard) one_frame({}, {});
        for (int k = 0; k < 3; ++k) one_frame({}, {});

        std::vector<rtas::transform3x4> all(base); // retained_all: the engine's transform per handle index (add order)
        for (double fraction : {0.0, 0.01, 1.0}) {
            const std::uint32_t moving = static_cast<std::uint32_t>(fraction * n);
            const std::uint32_t stride = moving ? n / moving : 1;
            std::vector<rtas::instance_handle> movers;
            std::vector<rtas::transform3x4> to;
            std::vector<double> cpu, gpu, thread;
            int builds = 0, updates = 0, nothing = 0; // what the measured frames recorded
            for (int rep = 0; rep < opt.reps + 1; ++rep) {
                const float dz = (rep % 2 ? 0.25f : -0.25f);
                movers.clear();
                to.clear();
                for (std::uint32_t m = 0; m < moving; ++m) {
                    const std::uint32_t i = m * stride;
                    rtas::transform3x4 t = base[i];
                    t.m[2][3] += dz;
                    if (path == frame_path::retained) {
                        movers.push_back(handles[i]);
                        to.push_back(t);
                    } else if (path == frame_path::retained_all) {
                        all[i] = t; // the engine's own write, outside the library's time
                    } else {
                        draw.objects[i].transform = t; // the engine's own write, outside the library's time
                    }
                }
                const frame_sample f = path == frame_path::retained_all ? one_frame({}, {}, all) : one_frame(movers, to);
                if (rep == 0) continue; // the first frame of a scenario changes from the last one's state
                cpu.push_back(f.cpu);
                thread.push_back(f.thread);
                gpu.push_back(f.gpu);
                ++(f.action[0] == 'b' ? builds : f.action[0] == 'u' ? updates : nothing);
            }
            const double mc = median(cpu), mg = median(gpu), mt = median(thread);
            // e.g. "4u 1b": four frames updated the TLAS, one rebuilt it (tlas.rebuild_every, the set's policy).
            std::string action;
            if (updates) action += std::to_string(updates) + "u ";
            if (builds) action += std::to_string(builds) + "b ";
            if (nothing) action += std::to_string(nothing) + "n ";
            action.pop_back();
            const std::string moving_name = moving == 0 ? "0%" : moving == n ? "100%" : "1%";
            std::printf("    %-30s %-8s %14s %14s %12s %10s %10s\n", path_name(path), moving_name.c_str(), fmt_ms(mc).c_str(),
                        fmt_ms(mt).c_str(), fmt_ms(mg).c_str(), fmt_x(mc / mg).c_str(), action.c_str());
            const std::string key = std::string(path_key(path)) + "_" + (moving == 0 ? "static" : moving == n ? "all" : "one_percent");
            s.w.num(key + "_cpu_ms", mc);
            s.w.num(key + "_thread_ms", mt); // not "_cpu_ms": bench_report.py reads those as the paths
            s.w.num(key + "_gpu_ms", mg);
            s.w.num(key + "_cpu_over_gpu", mc / mg);
            s.w.num(key + "_tlas_updates", updates);
            s.w.num(key + "_tlas_builds", builds);
            s.w.num(key + "_tlas_unchanged", nothing);
        }
        rt.shutdown();
    }
    destroy(c, ms.vertices);
    destroy(c, ms.indices);
}

} // namespace bench_gpu
