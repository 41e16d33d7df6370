// bench_gpu section 2: TLAS rebuild vs update.
#include "bench_gpu.hpp"

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 2. TLAS

void bench_tlas(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                const std::vector<VkDeviceAddress>& blas, std::uint32_t n, rtas::vk::instance_memory_mode mode,
                std::uint64_t& frame) {
    const instance_field field = make_instances(n, blas);
    const bool staged = mode == rtas::vk::instance_memory_mode::staged;
    std::vector<double> build_gpu, update_gpu, build_cpu, update_cpu;
    {
        auto tlas = must(rtas::vk::basic_tlas_builder<rtas::vk::block_allocator>::create(
                             c.d, alloc,
                             {.frames_in_flight = 2, .options = {.initial_instance_capacity = n, .allow_update = true,
                              .rebuild_every = 0, .instance_memory = mode,
                              .reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT}}),
                         "tlas_builder::create");
        const std::uint64_t key = 0x5eed;
        for (int rep = 0; rep < opt.reps + 1; ++rep) {
            for (int phase = 0; phase < 2; ++phase) { // 0: full rebuild, 1: update of the same instances, moved a bit
                ++frame;
                if (phase == 0) tlas.request_rebuild();
                auto view = must(tlas.instances(frame, n), "tlas_builder::instances");
                auto* dst = view.records();
                const float dz = phase == 0 ? 0.0f : 0.01f * static_cast<float>(rep + 1);
                for (std::uint32_t i = 0; i < n; ++i) {
                    VkAccelerationStructureInstanceKHR r = field.records[i];
                    r.transform.matrix[2][3] += (i & 1) ? dz : -dz;
                    dst[i] = r;
                }
                const auto t0 = clock_type::now();
                begin(c);
                ts_begin(c, 0);
                auto tf = must(tlas.record(c.cmd, frame, n, key, ring), "tlas_builder::record");
                ts_end(c, 0);
                submit_wait(c);
                const double cpu = ms_since(t0);
                const auto t = ts_read(c, 1);
                ring.collect(frame);
                if (tf.updated != (phase == 1)) {
                    std::fprintf(stderr, "bench_gpu: TLAS phase %d expected %s, got %s\n", phase, phase ? "update" : "build",
                                 tf.updated ? "update" : "build");
                    std::exit(1);
                }
                if (rep == 0) continue;
                const double g = c.has_timestamps ? ticks_ms(c, t[0], t[1]) : nan_v;
                (phase == 0 ? build_gpu : update_gpu).push_back(g);
                (phase == 0 ? build_cpu : update_cpu).push_back(cpu);
            }
        }
        ring.flush(); // idle after the last wait: grown-out objects may go
    }
    const double bg = median(build_gpu), ug = median(update_gpu), bc = median(build_cpu), uc = median(update_cpu);
    std::printf("  %7u instances, %-12s  rebuild GPU %9s ms  update GPU %9s ms  rebuild/update %8s   (CPU wall %s / %s ms)\n",
                n, staged ? "staged" : "host-visible", fmt_ms(bg).c_str(), fmt_ms(ug).c_str(), fmt_x(bg / ug).c_str(),
                fmt_ms(bc).c_str(), fmt_ms(uc).c_str());
    section s(std::string("tlas_") + std::to_string(n) + (staged ? "_staged" : "_host_visible"));
    s.w.num("instances", n);
    s.w.str("instance_memory", staged ? "staged" : "host_visible");
    s.w.nums({{"rebuild_gpu_ms", bg}, {"update_gpu_ms", ug}, {"rebuild_over_update_gpu", bg / ug},
              {"rebuild_cpu_ms", bc}, {"update_cpu_ms", uc}, {"rebuild_over_update_cpu", bc / uc}});
}

} // namespace bench_gpu
