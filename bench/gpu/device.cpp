// bench_gpu section `device`: GPU-written instances (issue 9). Host CPU per frame of the device path (begin_frame +
// pump + record_blas_table + device_instance_buffer, the engine's compute pass writing the n records through
// rtas/instances.glsl, build_tlas_device), which should not depend on the instance count, against the same scene's
// frame on the draw-list path (build_tlas, plain packer) and on the retained path (build_tlas_retained, nothing
// moving, and every transform through set_all_transforms). Only the rtas calls are timed: the engine's dispatch
// and its own writes are not.
#include "bench_gpu.hpp"

#include <thread>

#include <rtas/vulkan/manager.hpp>

#include "bench_device_instances_spv.h"

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- device

namespace {

// device_idle: the device path again, each frame started 5 ms after the previous frame's fence instead of at once.
// lavapipe runs the GPU's work on the host's cores: right after a large frame's fence the host is still slowed by
// it (its threads winding down, caches), so back-to-back frames charge the GPU's instance count to the host's calls.
enum class device_path { device, device_idle, draw_list_plain, retained_static, retained_all };

struct device_path_names {
    const char* name; // for people
    const char* key;  // JSON
};
constexpr device_path_names device_names[] = {{"device (build_tlas_device)", "device"},
                                              {"device, 5 ms idle before each", "device_idle"},
                                              {"draw list, plain packer", "draw_list_plain"},
                                              {"retained, static", "retained_static"},
                                              {"retained, set_all_transforms", "retained_all"}};

// A placement as device_instances.comp reads it: 64 bytes.
struct device_placement {
    float rows[3][4];
    std::uint32_t mesh;
    std::uint32_t custom_index;
    std::uint32_t pad[2];
};
static_assert(sizeof(device_placement) == 64, "device_placement must match device_instances.comp's std430 struct");

// device_instances.comp's push constants.
struct device_push {
    rtas::vk::device_frame_view view;
    VkDeviceAddress placements, handles, instances;
    std::uint32_t count, pad;
};
static_assert(sizeof(device_push) == 72, "device_push must match device_instances.comp's push constants");

// The engine's compute pass: push constants only (every buffer by device address).
struct instance_writer {
    VkPipelineLayout layout = VK_NULL_HANDLE;
    VkPipeline pipeline = VK_NULL_HANDLE;

    explicit instance_writer(const context& c) {
        VkPushConstantRange pc{VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof(device_push)};
        auto pl = make_info<VkPipelineLayoutCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO);
        pl.pushConstantRangeCount = 1;
        pl.pPushConstantRanges = &pc;
        check(vkCreatePipelineLayout(c.device, &pl, nullptr, &layout), "vkCreatePipelineLayout");
        auto sm = make_info<VkShaderModuleCreateInfo>(VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO);
        sm.codeSize = sizeof bench_device_instances_spv;
        sm.pCode = bench_device_instances_spv;
        VkShaderModule module = VK_NULL_HANDLE;
        check(vkCreateShaderModule(c.device, &sm, nullptr, &module), "vkCreateShaderModule");
        auto cp = make_info<VkComputePipelineCreateInfo>(VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO);
        cp.stage = make_info<VkPipelineShaderStageCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO);
        cp.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
        cp.stage.module = module;
        cp.stage.pName = "main";
        cp.layout = layout;
        check(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cp, nullptr, &pipeline), "vkCreateComputePipelines");
        vkDestroyShaderModule(c.device, module, nullptr);
    }
    void record(VkCommandBuffer cmd, const device_push& push) const {
        vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline);
        vkCmdPushConstants(cmd, layout, VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof push, &push);
        vkCmdDispatch(cmd, (push.count + 63) / 64, 1, 1);
    }
    void destroy(const context& c) {
        vkDestroyPipeline(c.device, pipeline, nullptr);
        vkDestroyPipelineLayout(c.device, layout, nullptr);
    }
};

struct device_sample {
    double cpu = 0, thread = 0, gpu = 0;
    double build = 0; // of cpu: the TLAS call alone (build_tlas_device, build_tlas, build_tlas_retained)
};

} // namespace

void bench_device(context& c, const options& opt, std::span<const std::uint32_t> counts, std::uint32_t mesh_count,
                  std::uint64_t& frame) {
    std::vector<std::uint32_t> tris(mesh_count, 64);
    mesh_set ms = make_meshes(c, tris);
    std::vector<frame_mesh> meshes(mesh_count);
    for (std::uint32_t k = 0; k < mesh_count; ++k) meshes[k] = {k + 1, {ms.surfaces[k]}};
    instance_writer writer(c);
    const std::uint32_t max_groups = c.properties.limits.maxComputeWorkGroupCount[0];
    std::vector<double> device_cpu, idle_cpu; // per count, for the summary

    for (const std::uint32_t n : counts) {
        if ((n + 63) / 64 > max_groups) {
            std::printf("  %u instances: skipped (more than maxComputeWorkGroupCount[0] x 64)\n", n);
            device_cpu.push_back(nan_v);
            idle_cpu.push_back(nan_v);
            continue;
        }
        // The scene: make_instances' grid (Morton order of cells), meshes round-robin: the same as section 6's.
        const std::vector<VkDeviceAddress> no_blas(1, 0);
        const instance_field field = make_instances(n, no_blas);
        std::vector<rtas::transform3x4> base(n);
        std::vector<device_placement> placements(n);
        for (std::uint32_t i = 0; i < n; ++i) {
            std::memcpy(&base[i], field.records[i].transform.matrix, sizeof(rtas::transform3x4));
            std::memcpy(placements[i].rows, field.records[i].transform.matrix, sizeof placements[i].rows);
            placements[i].mesh = i % mesh_count;
            placements[i].custom_index = i & 0xffffffu;
        }
        raw_buffer placement_buf = make_device_buffer(c, placements.data(), sizeof(device_placement) * n,
                                                      VK_BUFFER_USAGE_STORAGE_BUFFER_BIT);
        raw_buffer handle_buf = make_buffer(c, 8ull * mesh_count, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);

        std::printf("  %7u instances over %u meshes of 64 triangles:\n", n, mesh_count);
        std::printf("    %-30s %12s %12s %12s %10s %12s\n", "path", "rtas CPU ms", "TLAS call", "thread CPU", "GPU ms",
                    "device/this");
        section s("device_instances_" + std::to_string(n));
        s.w.num("instances", n);
        s.w.num("meshes", mesh_count);
        double device_ms = nan_v;
        for (device_path path : {device_path::device, device_path::device_idle, device_path::draw_list_plain,
                                 device_path::retained_static, device_path::retained_all}) {
            const bool retained = path == device_path::retained_static || path == device_path::retained_all;
            const bool device = path == device_path::device || path == device_path::device_idle;
            rtas::vk::manager_create_info info = steady_manager_info(c, n);
            info.packer = {.coalesce = false, .spatial_order = false};
            info.device_instances.enabled = device;
            info.device_instances.initial_instance_capacity = n;
            auto rt = must(rtas::vk::manager::create(c.d, info), "manager::create");
            frame_draw_list draw;
            if (path == device_path::draw_list_plain) {
                draw.objects.resize(n);
                for (std::uint32_t i = 0; i < n; ++i) draw.objects[i] = {&meshes[i % mesh_count], base[i], i & 0xffffffu};
            }
            std::vector<rtas::transform3x4> all(base); // retained_all: the engine's transform per handle index
            bool added = false;
            // One frame; `settle`: also request every mesh (the device path's handles) and say whether all are built.
            auto one_frame = [&](bool settle, bool& all_built) {
                device_sample out;
                if (path == device_path::device_idle && !settle) std::this_thread::sleep_for(std::chrono::milliseconds(5));
                ++frame;
                begin(c);
                ts_begin(c, 0);
                double th0 = thread_ms();
                auto t0 = clock_type::now();
                must(rt.begin_frame(frame, frame - 1), "begin_frame");
                if (retained && !added) {
                    for (std::uint32_t i = 0; i < n; ++i)
                        must(rt.instances().add(meshes[i % mesh_count], base[i], {.custom_index = i & 0xffffffu}),
                             "instances().add");
                    added = true;
                }
                if (path == device_path::retained_all) must(rt.instances().set_all_transforms(all), "set_all_transforms");
                if (settle && device) {
                    all_built = true;
                    auto* h = static_cast<std::uint32_t*>(handle_buf.mapped);
                    for (std::uint32_t k = 0; k < mesh_count; ++k) {
                        const auto lookup = must(rt.request(meshes[k]), "request");
                        h[2 * k] = lookup.handle.index, h[2 * k + 1] = lookup.handle.generation;
                        all_built = all_built && lookup.ready();
                    }
                }
                const auto pumped = rt.pump(c.cmd);
                if (pumped.first_error) {
                    std::fprintf(stderr, "bench_gpu: pump: %s\n", pumped.first_error->message.c_str());
                    std::exit(1);
                }
                if (device) {
                    device_push push{};
                    push.view = must(rt.record_blas_table(c.cmd), "record_blas_table");
                    push.instances = must(rt.device_instance_buffer(n), "device_instance_buffer").address;
                    out.cpu = ms_since(t0);
                    out.thread = thread_ms() - th0;
                    push.placements = placement_buf.address;
                    push.handles = handle_buf.address;
                    push.count = n;
                    writer.record(c.cmd, push); // the engine's pass: not timed
                    th0 = thread_ms();
                    t0 = clock_type::now();
                }
                const auto tb = clock_type::now();
                if (device) must(rt.build_tlas_device(c.cmd, {.count = n}), "build_tlas_device");
                else if (retained) must(rt.build_tlas_retained(c.cmd), "build_tlas_retained");
                else must(rt.build_tlas(c.cmd, draw), "build_tlas");
                out.build = ms_since(tb);
                out.cpu += ms_since(t0);
                out.thread += thread_ms() - th0;
                ts_end(c, 0);
                submit_wait(c);
                const auto t = ts_read(c, 1);
                out.gpu = c.has_timestamps ? ticks_ms(c, t[0], t[1]) : nan_v;
                if (settle && !device) all_built = rt.stats().blas_built >= mesh_count;
                return out;
            };
            // Until every BLAS is built and the TLAS resources have grown, then the measured frames.
            bool all_built = false;
            for (int guard = 0; !all_built && guard < 1000; ++guard) one_frame(true, all_built);
            for (int k = 0; k < 2; ++k) one_frame(false, all_built);
            std::vector<double> cpu, thread, gpu, build;
            // The host's work on the device path: table entries copied and copy regions in the measured frames.
            const auto before = device ? rt.device_instances()->stats() : rtas::vk::device_instances_stats{};
            for (int rep = 0; rep < opt.reps; ++rep) {
                if (path == device_path::retained_all) {
                    const float dz = rep % 2 ? 0.25f : -0.25f; // the engine's own writes, outside the timed calls
                    for (std::uint32_t i = 0; i < n; ++i) all[i].m[2][3] = base[i].m[2][3] + dz;
                }
                const device_sample f = one_frame(false, all_built);
                cpu.push_back(f.cpu);
                thread.push_back(f.thread);
                gpu.push_back(f.gpu);
                build.push_back(f.build);
            }
            const auto after = device ? rt.device_instances()->stats() : rtas::vk::device_instances_stats{};
            rt.shutdown();
            const double mc = median(cpu), mt = median(thread), mg = median(gpu), mb = median(build);
            if (path == device_path::device) device_ms = mc;
            if (path == device_path::device_idle) idle_cpu.push_back(mc);
            const auto& names = device_names[static_cast<int>(path)];
            std::printf("    %-30s %12s %12s %12s %10s %12s\n", names.name, fmt_ms(mc).c_str(), fmt_ms(mb).c_str(),
                        fmt_ms(mt).c_str(), fmt_ms(mg).c_str(), fmt_x(device_ms / mc).c_str());
            s.w.num(std::string(names.key) + "_cpu_ms", mc);
            s.w.num(std::string(names.key) + "_tlas_call_ms", mb);
            s.w.num(std::string(names.key) + "_thread_ms", mt);
            s.w.num(std::string(names.key) + "_gpu_ms", mg);
            if (!device) s.w.num(std::string("device_over_") + names.key, device_ms / mc);
            if (path == device_path::device) {
                const double entries = double(after.entries_uploaded - before.entries_uploaded);
                const double regions = double(after.copy_regions - before.copy_regions);
                std::printf("    %-30s %llu table entries in %llu copy regions over the %d measured frames\n", "",
                            static_cast<unsigned long long>(entries), static_cast<unsigned long long>(regions), opt.reps);
                s.w.num("device_entries_uploaded", entries);
                s.w.num("device_copy_regions", regions);
            }
        }
        device_cpu.push_back(device_ms);
        destroy(c, placement_buf);
        destroy(c, handle_buf);
    }
    // The goal: the device path's host CPU per frame does not grow with the instance count.
    if (device_cpu.size() >= 2) {
        section s("device_instances_scaling");
        for (const auto* series : {&device_cpu, &idle_cpu}) {
            const bool idle = series == &idle_cpu;
            std::printf("    device path%s, rtas CPU per frame against %u instances:", idle ? " (5 ms idle)" : "", counts[0]);
            const std::string key = idle ? "device_idle" : "device";
            for (std::size_t k = 0; k < series->size(); ++k) {
                const double ratio = (*series)[k] / (*series)[0];
                std::printf(" %u: %s", counts[k], fmt_x(ratio).c_str());
                s.w.num(key + "_cpu_ms_" + std::to_string(counts[k]), (*series)[k]);
                s.w.num(key + "_ratio_" + std::to_string(counts[k]) + "_over_" + std::to_string(counts[0]), ratio);
            }
            std::printf("\n");
        }
    }
    writer.destroy(c);
    destroy(c, ms.vertices);
    destroy(c, ms.indices);
}

} // namespace bench_gpu
