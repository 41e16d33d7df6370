// bench_gpu section 5: retained instances (rtas::vk::basic_retained_tlas): per frame, the library's CPU time
// (set_transforms + record) against the GPU time of what it recorded, static, 1% and 100% moving, and the bytes
// uploaded.
#include "bench_gpu.hpp"

#include <rtas/frame.hpp>
#include <rtas/vulkan/retained_tlas.hpp>

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 5. retained

// One scene of n retained instances over the BLAS pool (unit boxes as mesh bounds), one frame per submit. Per
// scenario (movers: none, 1%, 100%, spread evenly over the handles, oscillating by +-0.25 along z so refit quality
// holds): library CPU = set_transforms + record(), timed on the host; GPU = timestamps around record().
void bench_retained(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                    const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame) {
    const instance_field field = make_instances(n, blas);
    rtas::vk::retained_tlas_create_info ci;
    ci.frames_in_flight = 2;
    ci.options.initial_instance_capacity = n;
    ci.options.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    ci.instances.initial_capacity = n;
    auto rt = must(rtas::vk::basic_retained_tlas<rtas::vk::block_allocator>::create(c.d, alloc, ci), "retained_tlas::create");
    auto& set = rt.instances();
    const rtas::aabb unit{{0, 0, 0}, {1, 1, 0.01f}};
    for (std::size_t k = 0; k < blas.size(); ++k) must(set.on_blas_ready(k + 1, blas[k], unit), "on_blas_ready");
    std::vector<rtas::instance_handle> handles(n);
    std::vector<rtas::transform3x4> base(n);
    for (std::uint32_t i = 0; i < n; ++i) {
        std::memcpy(&base[i], field.records[i].transform.matrix, sizeof(rtas::transform3x4));
        handles[i] = must(set.add({.mesh = i % blas.size() + 1, .transform = base[i],
                                   .fields = {.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR,
                                              .custom_index = i & 0xffffffu}}),
                          "instance_set::add");
    }
    rtas::frame_contract contract(2);
    auto one_frame = [&](std::span<const rtas::instance_handle> movers, std::span<const rtas::transform3x4> to,
                         double& cpu, double& gpu, rtas::vk::retained_frame& out) {
        ++frame;
        must(contract.begin(frame, frame - 1), "frame_contract::begin");
        const auto slot = must(contract.acquire(), "frame_contract::acquire");
        begin(c);
        ts_begin(c, 0);
        const auto t0 = clock_type::now();
        if (!movers.empty()) must(set.set_transforms(movers, to), "set_transforms");
        out = must(rt.record(c.cmd, slot, contract.completed(), ring), "retained_tlas::record");
        cpu = ms_since(t0);
        ts_end(c, 0);
        submit_wait(c);
        const auto t = ts_read(c, 1);
        gpu = c.has_timestamps ? ticks_ms(c, t[0], t[1]) : nan_v;
        ring.collect(frame);
    };
    double cpu = 0, gpu = 0;
    rtas::vk::retained_frame rf{};
    one_frame({}, {}, cpu, gpu, rf); // the first build
    const double first_cpu = cpu, first_gpu = gpu;
    std::printf("  %7u instances: first build CPU %s ms, GPU %s ms\n", n, fmt_ms(first_cpu).c_str(), fmt_ms(first_gpu).c_str());
    section s(std::string("retained_") + std::to_string(n));
    s.w.num("instances", n);
    s.w.num("first_build_cpu_ms", first_cpu);
    s.w.num("first_build_gpu_ms", first_gpu);
    for (const double share : {0.0, 0.01, 1.0}) {
        const std::uint32_t k = static_cast<std::uint32_t>(share * n);
        std::vector<rtas::instance_handle> movers;
        std::vector<rtas::transform3x4> to(k);
        const std::uint32_t stride = k == 0 ? 1 : n / k;
        for (std::uint32_t j = 0; j < k; ++j) movers.push_back(handles[std::size_t(j) * stride]);
        std::vector<double> cpus, gpus;
        int none = 0, updates = 0, rebuilds = 0;
        std::uint64_t bytes = 0;
        for (int rep = 0; rep < opt.reps + 1; ++rep) {
            const float dz = rep % 2 ? 0.25f : -0.25f;
            for (std::uint32_t j = 0; j < k; ++j) {
                to[j] = base[std::size_t(j) * stride];
                to[j].m[2][3] += dz;
            }
            one_frame(movers, to, cpu, gpu, rf);
            if (rep == 0) continue;
            cpus.push_back(cpu);
            gpus.push_back(rf.decision.action == rtas::build_action::none ? 0.0 : gpu);
            none += rf.decision.action == rtas::build_action::none;
            updates += rf.decision.action == rtas::build_action::update;
            rebuilds += rf.decision.action == rtas::build_action::rebuild;
            bytes = rf.bytes;
        }
        const double mc = median(cpus), mg = median(gpus);
        const std::string name = share == 0.0 ? "static" : share < 1.0 ? "1pct" : "all";
        char cpu_us[32];
        std::snprintf(cpu_us, sizeof cpu_us, "%.2f", mc * 1000.0);
        std::printf("  %7u instances, %-6s moving: library CPU %10s us  GPU %9s ms  CPU/GPU %8s  upload %10s  "
                    "(none %d, update %d, rebuild %d)\n",
                    n, share == 0.0 ? "0%" : share < 1.0 ? "1%" : "100%", cpu_us, fmt_ms(mg).c_str(),
                    mg > 0 ? fmt_x(mc / mg).c_str() : "n/a", fmt_mib(double(bytes)).c_str(), none, updates, rebuilds);
        s.w.num(name + "_cpu_ms", mc);
        s.w.num(name + "_gpu_ms", mg);
        s.w.num(name + "_bytes", double(bytes));
        s.w.num(name + "_updates", updates);
        s.w.num(name + "_rebuilds", rebuilds);
        s.w.num(name + "_none", none);
    }
    vkDeviceWaitIdle(c.device);
    ring.flush();
}

} // namespace bench_gpu
