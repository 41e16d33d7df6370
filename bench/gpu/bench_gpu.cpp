// bench_gpu: GPU benchmark of rtas against the seed engine's way of doing things, on one device, in one run.
//
//   1. BLAS builds: one submit + fence wait + scratch create/destroy per mesh (the seed, defects 1/2) versus one
//      rtas::vk::blas_builder::record_builds batch in one command buffer (one submit + wait).
//   2. TLAS: full rebuild versus update (refit) with rtas::vk::basic_tlas_builder, host-visible and staged instances.
//   3. Compaction: bytes before / after record_compactions (min_compaction_saving = 0).
//   4. Trace throughput (ray query and ray-tracing pipeline) on Morton-ordered versus shuffled instances; 4b. trace
//      time after N TLAS updates under motion versus a fresh build.
//   5. Retained instances: library CPU per frame (set_transforms + record) vs GPU time, static / 1% / 100% moving.
//   6. The whole frame through the manager (begin_frame + pump + TLAS): draw-list and retained paths, vs GPU time.
//   device. GPU-written instances: host CPU per frame of the device path (record_blas_table, a compute pass writing
//      the records, build_tlas_device) at 10k / 100k / 1M instances, against the draw-list and retained frames.
//   7. GPU-time budget: the manager's time budget (2 ms) against fixed triangle budgets while 1,000 meshes stream
//      in: p95 per-frame BLAS GPU time and frames until all are ready.
//   8. P3 streaming: 1,000 meshes arriving while the frame loop runs, built one per frame (the seed), all at once,
//      under a triangle, a byte and the GPU-time budget: per-frame GPU and CPU cost (series in the JSON), largest
//      and p95 frame against the budget, frames until all are ready.
//   1b. The limit: record_builds against hand-written raw Vulkan for the same batch (sizes queried, structures at
//      256-aligned offsets of one pre-allocated buffer, one build call with one pre-allocated scratch buffer), CPU
//      record time and GPU time, and where the record time goes (driver calls vs the caller's own work).
//
// Times: CPU wall time around record + submit + wait, and GPU time from vkCmdWriteTimestamp (timestampPeriod) where
// the queue supports timestamps. Each figure is the median over --reps repetitions after one warm-up.
//
// Vulkan is loaded at run time through volk (dlopen of libvulkan.so.1): no link-time dependency on the loader, no
// validation layer needed (--validate enables VK_LAYER_KHRONOS_validation when installed).
//
//   bench_gpu [--quick] [--reps N] [--device-index I] [--json PATH] [--validate] [--rays N] [--no-trace]
//             [--sections blas,limit,tlas,compaction,trace,retained,frame,device,budget,stream] [--record-rounds N]
//
// Exit status: 0 ok; 1 error or (with --validate) any validation message; 77 no ray-tracing capable device.

#define VOLK_IMPLEMENTATION
#include <volk.h>

#include "bench_gpu.hpp"

#if defined(RTAS_BENCH_PORTABLE) && defined(__GLIBC__)
// Portable build (build_portable.sh): a static libstdc++ built on glibc >= 2.36 references arc4random from
// std::random_device (pulled in by its string/exception objects, never called here), which would make the binary
// need GLIBC_2.36. This definition satisfies the reference locally (getrandom is GLIBC_2.25), so the binary runs on
// glibc 2.35 (Ubuntu 22.04) as well.
#include <sys/random.h>
extern "C" unsigned int arc4random(void) {
    unsigned int v = 0;
    while (getrandom(&v, sizeof v, 0) != static_cast<ssize_t>(sizeof v)) {}
    return v;
}
#endif

namespace bench_gpu {

[[noreturn]] void usage(const char* argv0, int code) {
    std::fprintf(code ? stderr : stdout,
                 "usage: %s [--quick] [--reps N] [--device-index I] [--json PATH] [--validate] [--rays N] [--no-trace]\n"
                 "          [--sections LIST] [--record-rounds N]\n"
                 "  --quick         small sizes (lavapipe / CI smoke)\n"
                 "  --reps N        timed repetitions per case (median reported; default 5, quick 3)\n"
                 "  --device-index  index into vkEnumeratePhysicalDevices (default: first discrete, else first capable)\n"
                 "  --json PATH     write the results as JSON\n"
                 "  --validate      enable VK_LAYER_KHRONOS_validation (+ synchronization validation) if installed\n"
                 "  --rays N        rays per ray-query measurement (default 4M, quick 4096)\n"
                 "  --no-trace      skip the trace throughput measurement (section 4)\n"
                 "  --sections LIST comma-separated parts to run, of blas (1: seed vs rtas), limit (1b: rtas vs raw\n"
                 "                  Vulkan), tlas (2), compaction (3), trace (4), retained (5), frame (6),\n"
                 "                  device (GPU-written instances), budget (7), stream (8: P3); default all\n"
                 "  --record-rounds N  record-only rounds (no submit) of rtas vs the limit per batch (default 50)\n",
                 argv0);
    std::exit(code);
}

options parse(int argc, char** argv) {
    options o;
    bool reps_set = false;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        auto next = [&]() -> const char* {
            if (i + 1 >= argc) usage(argv[0], 2);
            return argv[++i];
        };
        if (a == "--quick") o.quick = true;
        else if (a == "--validate") o.validate = true;
        else if (a == "--no-trace") o.trace = false;
        else if (a == "--reps") { o.reps = std::max(1, std::atoi(next())); reps_set = true; }
        else if (a == "--device-index") o.device_index = std::atoi(next());
        else if (a == "--json") o.json = next();
        else if (a == "--sections") o.sections = next();
        else if (a == "--record-rounds") o.record_rounds = std::max(1, std::atoi(next()));
        else if (a == "--rays") o.rays = static_cast<std::uint32_t>(std::strtoul(next(), nullptr, 10));
        else if (a == "--help" || a == "-h") usage(argv[0], 0);
        else { std::fprintf(stderr, "unknown option %s\n", a.c_str()); usage(argv[0], 2); }
    }
    if (o.quick && !reps_set) o.reps = 3;
    if (o.rays == 0) o.rays = o.quick ? 4096u : (4u << 20);
    return o;
}

std::string driver_version_string(const VkPhysicalDeviceProperties& p) {
    char buf[64];
    const std::uint32_t v = p.driverVersion;
    if (p.vendorID == 0x10DE)
        std::snprintf(buf, sizeof buf, "%u.%u.%u.%u", (v >> 22) & 0x3ffu, (v >> 14) & 0xffu, (v >> 6) & 0xffu, v & 0x3fu);
    else
        std::snprintf(buf, sizeof buf, "%u.%u.%u", VK_API_VERSION_MAJOR(v), VK_API_VERSION_MINOR(v), VK_API_VERSION_PATCH(v));
    return buf;
}

void create_context(context& c, const options& opt) {
    if (volkInitialize() != VK_SUCCESS) {
        std::fprintf(stderr, "bench_gpu: no Vulkan loader (libvulkan.so.1) found\n");
        std::exit(1);
    }
    auto inst = rtas_support::create_instance(
        {.get_instance_proc_addr = vkGetInstanceProcAddr,
         .application_name = "rtas-bench-gpu",
         .api_version = VK_API_VERSION_1_2,
         .validation = opt.validate ? rtas_support::validation::if_installed : rtas_support::validation::off});
    if (!inst && inst.vk_result() == VK_ERROR_INCOMPATIBLE_DRIVER) {
        std::fprintf(stderr, "bench_gpu: no Vulkan 1.2 driver (ICD) found by the loader (VK_ERROR_INCOMPATIBLE_DRIVER)\n");
        std::exit(77);
    }
    c.inst = must(std::move(inst), "create_instance");
    c.validation = c.inst.validation;
    if (opt.validate && !c.validation)
        std::fprintf(stderr, "bench_gpu: --validate: VK_LAYER_KHRONOS_validation is not installed; running without\n");
    volkLoadInstanceOnly(c.inst.handle);

    // Ray query and the ray-tracing pipeline where both exist (lavapipe: section 4 traces both ways), else whichever
    // one the device has (the NVIDIA H100/H200 of the device machine: the pipeline only).
    const rtas::vk::feature_request wanted[] = {{.ray_query = true, .ray_tracing_pipeline = true},
                                                {.ray_query = true, .ray_tracing_pipeline = false},
                                                {.ray_query = false, .ray_tracing_pipeline = true}};
    auto candidates = must(rtas_support::list_devices(c.inst, wanted), "list_devices");
    std::printf("Vulkan devices:\n");
    for (std::size_t i = 0; i < candidates.size(); ++i) {
        const auto& k = candidates[i];
        std::printf("  [%zu] %s (%s)%s\n", i, k.properties.deviceName, device_type_name(k.properties.deviceType),
                    k.supported ? (k.features.ray_query ? "" : "  [no ray query]") : ("  [unsupported: " + k.why + "]").c_str());
    }
    auto chosen = rtas_support::pick_device(candidates, opt.device_index);
    if (!chosen) {
        if (chosen.code() == rtas::errc::invalid_argument) {
            std::fprintf(stderr, "bench_gpu: --device-index: %s\n", chosen.error().message.c_str());
            std::exit(1);
        }
        // exit 77 ("skipped"): distinguishable from a failure
        std::fprintf(stderr, "bench_gpu: no device with VK_KHR_acceleration_structure + bufferDeviceAddress (see the list above)\n");
        std::exit(77);
    }
    const auto& candidate = candidates[*chosen];
    c.ray_query = candidate.features.ray_query;
    c.ray_tracing_pipeline = candidate.features.ray_tracing_pipeline;
    static_cast<rtas_support::device_context&>(c) = must(rtas_support::create_device(c.inst, candidate), "create_device");
    volkLoadDevice(c.device);
    if (c.ray_tracing_pipeline) {
        auto p2 = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
        p2.pNext = &c.rt_properties;
        vkGetPhysicalDeviceProperties2(c.physical_device, &p2);
    }

    const std::uint32_t valid_bits = c.queue_family_properties.timestampValidBits;
    c.has_timestamps = valid_bits > 0 && c.properties.limits.timestampPeriod > 0.0f;
    c.timestamp_mask = valid_bits >= 64 ? ~0ull : ((1ull << valid_bits) - 1ull);
    c.timestamp_period_ns = c.properties.limits.timestampPeriod;

    c.cmd = must(rtas_support::allocate_commands(c), "allocate_commands");
    if (c.has_timestamps) {
        c.timestamp_capacity = 2048;
        auto tq = make_info<VkQueryPoolCreateInfo>(VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO);
        tq.queryType = VK_QUERY_TYPE_TIMESTAMP;
        tq.queryCount = c.timestamp_capacity;
        check(vkCreateQueryPool(c.device, &tq, nullptr, &c.timestamps), "vkCreateQueryPool");
    }
}

void destroy_context(context& c) {
    vkDeviceWaitIdle(c.device);
    if (c.timestamps) vkDestroyQueryPool(c.device, c.timestamps, nullptr);
    rtas_support::destroy(static_cast<rtas_support::device_context&>(c));
    rtas_support::destroy(c.inst);
}

} // namespace bench_gpu

using namespace bench_gpu;

int main(int argc, char** argv) {
    const options opt = parse(argc, argv);
    g_json_path = opt.json;
    std::string command_line;
    for (int i = 0; i < argc; ++i) command_line += std::string(i ? " " : "") + argv[i];
    char date[64] = "";
    const std::time_t now = std::time(nullptr);
    std::strftime(date, sizeof date, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
    std::printf("rtas bench_gpu, %s\n", date);
    context c;
    create_context(c, opt);

    const auto& ap = c.features.as_properties;
    std::printf("\nDevice: %s (%s), vendor 0x%04x, device 0x%04x, Vulkan %u.%u.%u\n", c.properties.deviceName,
                device_type_name(c.properties.deviceType), c.properties.vendorID, c.properties.deviceID,
                VK_API_VERSION_MAJOR(c.properties.apiVersion), VK_API_VERSION_MINOR(c.properties.apiVersion),
                VK_API_VERSION_PATCH(c.properties.apiVersion));
    std::printf("  driver %s (%s, %s), driverVersion 0x%08x\n", driver_version_string(c.properties).c_str(), c.driver.driverName,
                c.driver.driverInfo, c.properties.driverVersion);
    std::printf("  maxInstanceCount %" PRIu64 ", maxPrimitiveCount %" PRIu64 ", maxGeometryCount %" PRIu64 "\n",
                ap.maxInstanceCount, ap.maxPrimitiveCount, ap.maxGeometryCount);
    std::printf("  minAccelerationStructureScratchOffsetAlignment %u, maxDescriptorSetAccelerationStructures %u\n",
                ap.minAccelerationStructureScratchOffsetAlignment, ap.maxDescriptorSetAccelerationStructures);
    std::printf("  timestampPeriod %g ns, timestamps %s, ray query %s, ray-tracing pipeline %s, validation %s\n",
                c.properties.limits.timestampPeriod, c.has_timestamps ? "yes" : "no (CPU wall time only)",
                c.ray_query ? "yes" : "no", c.ray_tracing_pipeline ? "yes" : "no", c.validation ? "on" : "off");
    std::printf("  mode %s, reps %d\n", opt.quick ? "quick" : "full", opt.reps);
    {
        section s("device");
        s.w.str("date_utc", date);
        s.w.str("command_line", command_line);
        s.w.str("name", c.properties.deviceName);
        s.w.str("type", device_type_name(c.properties.deviceType));
        s.w.num("vendor_id", c.properties.vendorID);
        s.w.num("device_id", c.properties.deviceID);
        s.w.str("api_version", std::to_string(VK_API_VERSION_MAJOR(c.properties.apiVersion)) + "." +
                                   std::to_string(VK_API_VERSION_MINOR(c.properties.apiVersion)) + "." +
                                   std::to_string(VK_API_VERSION_PATCH(c.properties.apiVersion)));
        s.w.str("driver_version", driver_version_string(c.properties));
        s.w.num("driver_version_raw", c.properties.driverVersion);
        s.w.str("driver_name", c.driver.driverName);
        s.w.str("driver_info", c.driver.driverInfo);
        s.w.num("max_instance_count", double(ap.maxInstanceCount));
        s.w.num("max_primitive_count", double(ap.maxPrimitiveCount));
        s.w.num("max_geometry_count", double(ap.maxGeometryCount));
        s.w.num("min_scratch_offset_alignment", ap.minAccelerationStructureScratchOffsetAlignment);
        s.w.num("timestamp_period_ns", c.properties.limits.timestampPeriod);
        s.w.num("timestamps", c.has_timestamps ? 1 : 0);
        s.w.str("mode", opt.quick ? "quick" : "full");
        s.w.num("reps", opt.reps);
        s.w.num("validation", c.validation ? 1 : 0);
    }

    // 1. BLAS builds
    if (!opt.runs("blas")) {
    } else if (opt.quick) {
        bench_blas(c, opt, 64, 1024);
        bench_blas(c, opt, 16, 16384);
    } else {
        bench_blas(c, opt, 256, 1024);
        bench_blas(c, opt, 64, 16384);
    }
    // 1b. the same batches against the limit, and a mixed set
    if (opt.runs("limit")) {
        const std::uint32_t n1k = opt.quick ? 64 : 256, n16k = opt.quick ? 16 : 64;
        bench_blas_limit(c, opt, std::to_string(n1k) + "x1k", std::vector<std::uint32_t>(n1k, 1024));
        bench_blas_limit(c, opt, std::to_string(n16k) + "x16k", std::vector<std::uint32_t>(n16k, 16384));
        const std::vector<std::uint32_t> mixed = mixed_triangles(opt.quick ? 24 : 100);
        bench_blas_limit(c, opt, "mixed" + std::to_string(mixed.size()), mixed);
    }

    // 2. TLAS rebuild vs update (and 4. ray query) over a pool of small BLAS
    if (opt.runs("tlas") || opt.runs("compaction") || opt.runs("trace") || opt.runs("retained")) {
        auto alloc = must(rtas::vk::block_allocator::create(c.d), "block_allocator::create");
        auto ring = make_ring(c, alloc);
        blas_pool pool;
        make_blas_pool(c, alloc, ring, pool, 16, 1024);
        std::uint64_t frame = 1;
        if (opt.runs("tlas")) std::printf("\n[2] TLAS rebuild vs update (tlas_builder, GPU time around record(), median of %d)\n", opt.reps);
        const std::vector<std::uint32_t> counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                            : std::vector<std::uint32_t>{10000, 100000};
        for (std::uint32_t n : opt.runs("tlas") ? counts : std::vector<std::uint32_t>{})
            for (auto mode : {rtas::vk::instance_memory_mode::host_visible, rtas::vk::instance_memory_mode::staged})
                bench_tlas(c, opt, alloc, ring, pool.addresses, n, mode, frame);
        // 3. Compaction
        if (!opt.runs("compaction")) {
        } else if (opt.quick) bench_compaction(c, opt, 64, 1024);
        else {
            bench_compaction(c, opt, 256, 1024);
            bench_compaction(c, opt, 64, 16384);
        }
        // 4. Trace throughput by instance order, and after refits
        if (opt.trace && (c.ray_query || c.ray_tracing_pipeline) && opt.runs("trace")) {
            bench_trace(c, opt, alloc, ring, pool.addresses, opt.quick ? 4096 : 100000, frame);
            bench_refit_decay(c, opt, alloc, ring, pool.addresses, opt.quick ? 4096 : 100000, frame);
        } else if (opt.runs("trace")) {
            std::printf("\n[4] Trace throughput: skipped (%s)\n", opt.trace ? "no ray query and no ray-tracing pipeline" : "--no-trace");
        }
        // 5. Retained instances
        if (opt.runs("retained")) {
            std::printf("\n[5] Retained instances (retained_tlas, library CPU per frame vs GPU, median of %d)\n", opt.reps);
            const std::vector<std::uint32_t> retained_counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                                         : std::vector<std::uint32_t>{10000, 100000, 1000000};
            for (std::uint32_t n : retained_counts) bench_retained(c, opt, alloc, ring, pool.addresses, n, frame);
        }
        vkDeviceWaitIdle(c.device);
        destroy_blas_pool(c, ring, pool);
        ring.flush();
    }

    // 6. The whole frame through the manager
    if (opt.runs("frame")) {
        std::printf("\n[6] The whole frame through the manager (begin_frame + pump + TLAS; library CPU vs GPU, median of %d)\n",
                    opt.reps);
        std::uint64_t frame = 1;
        const std::vector<std::uint32_t> frame_counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                                  : std::vector<std::uint32_t>{10000, 100000, 1000000};
        for (std::uint32_t n : frame_counts) bench_frame(c, opt, n, opt.quick ? 100 : 1000, frame);
    }

    // device. GPU-written instances: the device path's host CPU per frame against the instance count
    if (opt.runs("device")) {
        std::printf("\n[device] GPU-written instances (record_blas_table + build_tlas_device; host CPU of the rtas calls, "
                    "median of %d)\n", opt.reps);
        std::uint64_t frame = 1;
        const std::vector<std::uint32_t> device_counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                                   : std::vector<std::uint32_t>{10000, 100000, 1000000};
        bench_device(c, opt, device_counts, opt.quick ? 100 : 1000, frame);
    }

    // 7. GPU-time budget while meshes stream in
    if (opt.runs("budget")) bench_budget(c, opt, 1000, 2.0);
    // 8. P3: strategies for a stream arriving in a running frame loop
    if (opt.runs("stream")) bench_stream(c, opt, 1000, 2.0);

    destroy_context(c);
    const int validation_messages = c.inst.validation_messages(); // including those from destroying the device
    if (c.validation) std::printf("\nvalidation messages: %d\n", validation_messages);

    if (!opt.json.empty()) {
        if (!write_sections_json(validation_messages)) return 1;
        std::printf("JSON written to %s\n", opt.json.c_str());
    }
    return validation_messages > 0 ? 1 : 0;
}
