// bench_gpu: GPU benchmark of rtas against the seed engine's way of doing things, on one device, in one run.
//
//   1. BLAS builds: one submit + fence wait + scratch create/destroy per mesh (the seed, defects 1/2) versus one
//      rtas::vk::blas_builder::record_builds batch in one command buffer (one submit + wait).
//   2. TLAS: full rebuild versus update (refit) with rtas::vk::basic_tlas_builder, host-visible and staged instances.
//   3. Compaction: bytes before / after record_compactions (min_compaction_saving = 0).
//   4. Ray-query throughput on a TLAS of Morton-ordered versus shuffled instances.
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
//             [--sections blas,limit,tlas,compaction,trace] [--record-rounds N]
//
// Exit status: 0 ok; 1 error or (with --validate) any validation message; 77 no ray-tracing capable device.

#define VOLK_IMPLEMENTATION
#include <volk.h>

#include <algorithm>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <limits>
#include <stdint.h>
#include <tuple>
#include <type_traits>
#include <span>
#include <numeric>
#include <string>
#include <vector>

#include <rtas/deferred_delete.hpp>
#include <rtas/detail/morton.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>
#include <rtas/vulkan/memory.hpp>
#include <rtas/vulkan/tlas_builder.hpp>
#include <rtas_support/vk_support.hpp>

#include "bench_trace_spv.h"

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

namespace {

using rtas::vk::make_info;
using clock_type = std::chrono::steady_clock;

// ------------------------------------------------------------------------------------------------- options

struct options {
    bool quick = false;
    bool validate = false;
    bool trace = true;
    int reps = 5;
    int device_index = -1;
    std::uint32_t rays = 0; // 0: default for the mode
    std::string json;
    int record_rounds = 50; // --record-rounds: record-only rounds of the limit comparison
    std::string sections = "blas,limit,tlas,compaction,trace"; // --sections: which parts run
    bool runs(const char* name) const { return ("," + sections + ",").find("," + std::string(name) + ",") != std::string::npos; }
};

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
                 "  --no-trace      skip the ray-query throughput measurement\n"
                 "  --sections LIST comma-separated parts to run, of blas (1: seed vs rtas), limit (1b: rtas vs raw\n"
                 "                  Vulkan), tlas (2), compaction (3), trace (4); default all\n"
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

// ------------------------------------------------------------------------------------------------- Vulkan context

void check(VkResult r, const char* what) {
    if (r != VK_SUCCESS) {
        std::fprintf(stderr, "bench_gpu: %s failed: VkResult %d\n", what, static_cast<int>(r));
        std::exit(1);
    }
}

template <class T>
T must(rtas::result<T> r, const char* what) {
    if (!r) {
        std::fprintf(stderr, "bench_gpu: %s: %s\n", what, r.error().message.c_str());
        std::exit(1);
    }
    return std::move(*r);
}
void must(rtas::result<void> r, const char* what) {
    if (!r) {
        std::fprintf(stderr, "bench_gpu: %s: %s\n", what, r.error().message.c_str());
        std::exit(1);
    }
}

// The bootstrap is rtas_support's (shared with the tests and examples); the rest is the benchmark's own.
struct context : rtas_support::device_context {
    rtas_support::instance inst;
    VkCommandBuffer cmd = VK_NULL_HANDLE;
    VkQueryPool timestamps = VK_NULL_HANDLE;
    std::uint32_t timestamp_capacity = 0;
    bool has_timestamps = false;
    std::uint64_t timestamp_mask = ~0ull;
    double timestamp_period_ns = 1.0;
    bool ray_query = false;
    bool validation = false;
};

std::string driver_version_string(const VkPhysicalDeviceProperties& p) {
    char buf[64];
    const std::uint32_t v = p.driverVersion;
    if (p.vendorID == 0x10DE)
        std::snprintf(buf, sizeof buf, "%u.%u.%u.%u", (v >> 22) & 0x3ffu, (v >> 14) & 0xffu, (v >> 6) & 0xffu, v & 0x3fu);
    else
        std::snprintf(buf, sizeof buf, "%u.%u.%u", VK_API_VERSION_MAJOR(v), VK_API_VERSION_MINOR(v), VK_API_VERSION_PATCH(v));
    return buf;
}

using rtas_support::device_type_name;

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

    // Ray query first; acceleration structures without it still run parts 1-3.
    const rtas::vk::feature_request wanted[] = {{.ray_query = true}, {.ray_query = false}};
    auto candidates = must(rtas_support::list_devices(c.inst, wanted), "list_devices");
    std::printf("Vulkan devices:\n");
    for (std::size_t i = 0; i < candidates.size(); ++i) {
        const auto& k = candidates[i];
        std::printf("  [%zu] %s (%s)%s\n", i, k.properties.deviceName, device_type_name(k.properties.deviceType),
                    k.supported ? (k.request == 0 ? "" : "  [no ray query]") : ("  [unsupported: " + k.why + "]").c_str());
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
    c.ray_query = candidate.request == 0;
    static_cast<rtas_support::device_context&>(c) = must(rtas_support::create_device(c.inst, candidate), "create_device");
    volkLoadDevice(c.device);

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

// The immediate-submit helper (the seed's shape): begin the one command buffer, ..., end, submit, wait.
void begin(context& c) { must(rtas_support::begin_commands(c, c.cmd), "begin_commands"); }
void submit_wait(context& c) { must(rtas_support::submit_and_wait(c, c.cmd), "submit_and_wait"); }

// Timestamp pair `slot` (queries 2*slot, 2*slot+1); the reset is recorded with the first write.
void ts_begin(context& c, std::uint32_t slot) {
    if (!c.has_timestamps) return;
    vkCmdResetQueryPool(c.cmd, c.timestamps, 2 * slot, 2);
    vkCmdWriteTimestamp(c.cmd, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, c.timestamps, 2 * slot);
}
void ts_end(context& c, std::uint32_t slot) {
    if (!c.has_timestamps) return;
    vkCmdWriteTimestamp(c.cmd, VK_PIPELINE_STAGE_BOTTOM_OF_PIPE_BIT, c.timestamps, 2 * slot + 1);
}
// Raw ticks of `pairs` pairs from slot 0 (after the fence wait).
std::vector<std::uint64_t> ts_read(context& c, std::uint32_t pairs) {
    std::vector<std::uint64_t> v(2 * pairs, 0);
    if (!c.has_timestamps || pairs == 0) return v;
    check(vkGetQueryPoolResults(c.device, c.timestamps, 0, 2 * pairs, v.size() * 8, v.data(), 8,
                                VK_QUERY_RESULT_64_BIT | VK_QUERY_RESULT_WAIT_BIT),
          "vkGetQueryPoolResults(timestamps)");
    for (auto& t : v) t &= c.timestamp_mask;
    return v;
}
double ticks_ms(const context& c, std::uint64_t a, std::uint64_t b) {
    return static_cast<double>((b - a) & c.timestamp_mask) * c.timestamp_period_ns * 1e-6;
}

double ms_since(clock_type::time_point t0) {
    return std::chrono::duration<double, std::milli>(clock_type::now() - t0).count();
}

double median(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const std::size_t m = v.size() / 2;
    return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

// A buffer with its own device memory (the seed's way, and the benchmark's own geometry buffers).
using raw_buffer = rtas_support::buffer;

raw_buffer make_buffer(const context& c, VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) {
    return must(rtas_support::make_buffer(c, size, usage,
                                          host_visible ? rtas_support::memory_kind::host_visible
                                                       : rtas_support::memory_kind::device_local),
                "make_buffer");
}

void destroy(const context& c, raw_buffer& b) { rtas_support::destroy(c, b); }

// Device-local buffer filled through a staging copy.
raw_buffer make_device_buffer(context& c, const void* data, VkDeviceSize size, VkBufferUsageFlags usage) {
    return must(rtas_support::make_device_buffer(c, c.cmd, data, size, usage,
                                                 VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                                                 VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR),
                "make_device_buffer");
}

// ------------------------------------------------------------------------------------------------- geometry

constexpr VkBufferUsageFlags geometry_usage = VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
                                              VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;

// `count` meshes of about `triangles` triangles each: height-field grids of gx x gy quads spanning [0,1]^2, with a
// per-mesh bumpy z, in one vertex buffer (R32G32B32_SFLOAT, 12-byte stride) and one u32 index buffer.
struct mesh_set {
    raw_buffer vertices, indices;
    std::vector<rtas::surface_desc> surfaces; // one per mesh
    std::uint32_t triangles_per_mesh = 0;
};

// Meshes of about tris[k] triangles each (a uniform set, or a mixed one).
mesh_set make_meshes(context& c, std::span<const std::uint32_t> tris) {
    std::vector<float> v;
    std::vector<std::uint32_t> idx;
    mesh_set m;
    std::vector<std::pair<std::uint32_t, std::uint32_t>> shape; // (vertices, triangles) per mesh
    for (std::uint32_t k = 0; k < tris.size(); ++k) {
        std::uint32_t gx = 1; // gx x gy quads, gy about 2 gx
        while (2 * gx * gx < tris[k] / 2) gx *= 2;
        const std::uint32_t gy = std::max(1u, tris[k] / (2 * gx));
        const std::uint32_t vx = gx + 1, vy = gy + 1, nt = 2 * gx * gy;
        const float phase = 0.37f * static_cast<float>(k);
        for (std::uint32_t y = 0; y < vy; ++y)
            for (std::uint32_t x = 0; x < vx; ++x) {
                const float fx = static_cast<float>(x) / static_cast<float>(gx);
                const float fy = static_cast<float>(y) / static_cast<float>(gy);
                v.push_back(fx);
                v.push_back(fy);
                v.push_back(0.1f * std::sin(9.0f * fx + phase) * std::cos(7.0f * fy - phase));
            }
        for (std::uint32_t y = 0; y < gy; ++y)
            for (std::uint32_t x = 0; x < gx; ++x) {
                const std::uint32_t a = y * vx + x, b = a + 1, cc = a + vx, dd = cc + 1;
                idx.insert(idx.end(), {a, b, dd, a, dd, cc});
            }
        shape.emplace_back(vx * vy, nt);
        m.triangles_per_mesh = std::max(m.triangles_per_mesh, nt);
    }
    m.vertices = make_device_buffer(c, v.data(), v.size() * sizeof(float), geometry_usage);
    m.indices = make_device_buffer(c, idx.data(), idx.size() * sizeof(std::uint32_t), geometry_usage);
    std::uint64_t vbase = 0, ibase = 0;
    for (const auto& [nv, nt] : shape) {
        rtas::surface_desc s;
        s.vertex_address = m.vertices.address + vbase * 12u;
        s.vertex_format = VK_FORMAT_R32G32B32_SFLOAT;
        s.vertex_stride = 12;
        s.max_vertex = nv - 1;
        s.index_address = m.indices.address + ibase * 12u;
        s.index = rtas::index_type::u32;
        s.triangle_count = nt;
        s.opaque = true;
        m.surfaces.push_back(s);
        vbase += nv;
        ibase += nt;
    }
    return m;
}

// `count` meshes of about `triangles` triangles each.
mesh_set make_meshes(context& c, std::uint32_t count, std::uint32_t triangles) {
    const std::vector<std::uint32_t> tris(count, triangles);
    return make_meshes(c, tris);
}

// ------------------------------------------------------------------------------------------------- rtas plumbing

using garbage_ring = rtas::basic_deferred_delete<rtas::vk::garbage, rtas::vk::garbage_deleter<rtas::vk::block_allocator>>;

garbage_ring make_ring(const context& c, rtas::vk::block_allocator& alloc) {
    return garbage_ring({}, rtas::vk::garbage_deleter<rtas::vk::block_allocator>{&c.d, &alloc});
}

// ------------------------------------------------------------------------------------------------- results

// No iostreams anywhere: with a static libstdc++ they pull in std::random_device and thus arc4random (GLIBC_2.36).
struct json_writer {
    std::string s;
    bool first = true;
    void key(const std::string& k) {
        if (!first) s += ",";
        first = false;
        s += "\n    \"" + k + "\": ";
    }
    void num(const std::string& k, double v) {
        key(k);
        char b[40];
        std::snprintf(b, sizeof b, "%.9g", v);
        s += std::isfinite(v) ? b : "null";
    }
    void str(const std::string& k, const std::string& v) {
        key(k);
        s += '"';
        for (char ch : v) {
            if (ch == '"' || ch == '\\') s += '\\';
            s += static_cast<unsigned char>(ch) < 0x20 ? ' ' : ch;
        }
        s += '"';
    }
};

std::vector<std::pair<std::string, std::string>> g_sections; // name -> JSON object body

struct section {
    std::string name;
    json_writer w;
    explicit section(std::string n) : name(std::move(n)) {}
    ~section() { g_sections.emplace_back(name, w.s); }
};

std::string fmt_ms(double v) {
    char b[32];
    if (!std::isfinite(v)) return "n/a";
    std::snprintf(b, sizeof b, v < 0.1 ? "%.4f" : v < 10 ? "%.3f" : "%.2f", v);
    return b;
}
std::string fmt_x(double v) {
    char b[32];
    if (!std::isfinite(v)) return "n/a";
    std::snprintf(b, sizeof b, "%.2fx", v);
    return b;
}
std::string fmt_mib(double bytes) {
    char b[32];
    if (bytes < 1048576.0) std::snprintf(b, sizeof b, "%.1f KiB", bytes / 1024.0);
    else std::snprintf(b, sizeof b, "%.2f MiB", bytes / 1048576.0);
    return b;
}

constexpr double nan_v = std::numeric_limits<double>::quiet_NaN();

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
            auto g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
            g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
            g.flags = VK_GEOMETRY_OPAQUE_BIT_KHR;
            g.geometry.triangles = make_info<VkAccelerationStructureGeometryTrianglesDataKHR>(
                VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR);
            g.geometry.triangles.vertexFormat = s.vertex_format;
            g.geometry.triangles.vertexData.deviceAddress = s.vertex_address;
            g.geometry.triangles.vertexStride = s.vertex_stride;
            g.geometry.triangles.maxVertex = s.max_vertex;
            g.geometry.triangles.indexType = VK_INDEX_TYPE_UINT32;
            g.geometry.triangles.indexData.deviceAddress = s.index_address;
            auto bi = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(
                VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
            bi.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
            bi.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
            bi.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
            bi.geometryCount = 1;
            bi.pGeometries = &g;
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
VKAPI_ATTR void VKAPI_CALL timed_barrier2(VkCommandBuffer c, const VkDependencyInfo* i) {
    timed(g_drv.record, g_real->CmdPipelineBarrier2, c, i);
}

rtas::vk::dispatch timed_dispatch(const rtas::vk::dispatch& real) {
    g_real = &real;
    rtas::vk::dispatch t = real;
    t.GetAccelerationStructureBuildSizesKHR = timed_sizes;
    t.CreateAccelerationStructureKHR = timed_create;
    t.GetAccelerationStructureDeviceAddressKHR = timed_address;
    t.CmdBuildAccelerationStructuresKHR = timed_build;
    t.CmdPipelineBarrier = timed_barrier;
    if (real.CmdPipelineBarrier2 != nullptr) t.CmdPipelineBarrier2 = timed_barrier2;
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
        auto& g = L.geoms[i];
        g = make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
        g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
        g.flags = VK_GEOMETRY_OPAQUE_BIT_KHR;
        g.geometry.triangles = make_info<VkAccelerationStructureGeometryTrianglesDataKHR>(
            VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR);
        g.geometry.triangles.vertexFormat = s.vertex_format;
        g.geometry.triangles.vertexData.deviceAddress = s.vertex_address;
        g.geometry.triangles.vertexStride = s.vertex_stride;
        g.geometry.triangles.maxVertex = s.max_vertex;
        g.geometry.triangles.indexType = VK_INDEX_TYPE_UINT32;
        g.geometry.triangles.indexData.deviceAddress = s.index_address;
        auto& bi = L.infos[i];
        bi = make_info<VkAccelerationStructureBuildGeometryInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR);
        bi.type = VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR;
        bi.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
        bi.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
        bi.geometryCount = 1;
        bi.pGeometries = &g;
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
                    const auto r0 = clock_type::now();
                    auto objs = pass == 0 ? builder.record_builds(c.cmd, inputs, frame, ring)
                                          : tbuilder.record_builds(c.cmd, inputs, frame, tring);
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
            const auto r0 = clock_type::now();
            auto objs = builder.record_builds(c.cmd, inputs, frame, ring);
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
    s.w.num("rtas_record_cpu_ms", rr);
    s.w.num("limit_record_cpu_ms", lr);
    s.w.num("cpu_ratio", rr / lr);
    s.w.num("record_rounds", opt.record_rounds);
    s.w.num("rtas_record_only_ms", ror);
    s.w.num("limit_record_only_ms", rol);
    s.w.num("record_only_ratio", ror / rol);
    s.w.num("rtas_gpu_ms", rg);
    s.w.num("limit_gpu_ms", lg);
    s.w.num("gpu_ratio", rg / lg);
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

// ------------------------------------------------------------------------------------------------- instances

struct instance_field {
    std::vector<VkAccelerationStructureInstanceKHR> records; // Morton order
    float extent = 0.0f;
};

// `n` instances on a cubic grid (spacing 1.5, each a unit patch with a per-instance rotation), in Morton order,
// referencing the BLAS addresses round-robin.
instance_field make_instances(std::uint32_t n, const std::vector<VkDeviceAddress>& blas) {
    std::uint32_t side = 1;
    while (side * side * side < n) ++side;
    struct cell { std::uint64_t code; std::uint32_t x, y, z; };
    std::vector<cell> cells;
    cells.reserve(std::size_t{side} * side * side);
    for (std::uint32_t z = 0; z < side; ++z)
        for (std::uint32_t y = 0; y < side; ++y)
            for (std::uint32_t x = 0; x < side; ++x)
                cells.push_back({rtas::detail::morton3(x, y, z), x, y, z}); // the packer's own code
    std::sort(cells.begin(), cells.end(), [](const cell& a, const cell& b) { return a.code < b.code; });
    cells.resize(n);
    instance_field f;
    f.extent = 1.5f * static_cast<float>(side);
    f.records.resize(n);
    for (std::uint32_t i = 0; i < n; ++i) {
        const cell& ce = cells[i];
        const float a = 0.7f * static_cast<float>(i % 17), ca = std::cos(a), sa = std::sin(a);
        VkAccelerationStructureInstanceKHR& r = f.records[i];
        r = {};
        // rotation about x by a, then translate to the cell
        const float m[3][4] = {{1, 0, 0, 1.5f * static_cast<float>(ce.x) + 0.25f},
                               {0, ca, -sa, 1.5f * static_cast<float>(ce.y) + 0.25f},
                               {0, sa, ca, 1.5f * static_cast<float>(ce.z) + 0.25f}};
        std::memcpy(r.transform.matrix, m, sizeof m);
        r.instanceCustomIndex = i & 0xffffffu;
        r.mask = 0xFF;
        r.instanceShaderBindingTableRecordOffset = 0;
        r.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
        r.accelerationStructureReference = blas[i % blas.size()];
    }
    return f;
}

// A few small BLAS for the TLAS benchmarks, built with rtas (kept alive by the caller).
struct blas_pool {
    mesh_set meshes;
    std::vector<rtas::vk::blas_object> objects;
    std::vector<VkDeviceAddress> addresses;
};

void make_blas_pool(context& c, rtas::vk::block_allocator& alloc, garbage_ring& ring, blas_pool& p, std::uint32_t count,
                    std::uint32_t triangles) {
    p.meshes = make_meshes(c, count, triangles);
    auto builder = must(rtas::vk::blas_builder::create(c.d, alloc, {.compaction_query_capacity = 0}), "blas_builder::create");
    std::vector<rtas::vk::blas_build_input> inputs(count);
    for (std::uint32_t i = 0; i < count; ++i) inputs[i].surfaces = std::span<const rtas::surface_desc>(&p.meshes.surfaces[i], 1);
    begin(c);
    auto res = builder.record_builds(c.cmd, inputs, 1, ring);
    submit_wait(c);
    for (auto& r : res) {
        p.objects.push_back(must(std::move(r), "record_builds"));
        p.addresses.push_back(p.objects.back().address);
    }
    ring.collect(1);
}

void destroy_blas_pool(context& c, garbage_ring& ring, blas_pool& p) {
    for (auto& o : p.objects) ring.retire(rtas::vk::garbage{o.handle, o.storage, VK_NULL_HANDLE}, 0);
    p.objects.clear();
    destroy(c, p.meshes.vertices);
    destroy(c, p.meshes.indices);
}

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
    s.w.num("rebuild_gpu_ms", bg);
    s.w.num("update_gpu_ms", ug);
    s.w.num("rebuild_over_update_gpu", bg / ug);
    s.w.num("rebuild_cpu_ms", bc);
    s.w.num("update_cpu_ms", uc);
    s.w.num("rebuild_over_update_cpu", bc / uc);
}

// ------------------------------------------------------------------------------------------------- 4. ray query

struct tracer {
    VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
    VkPipelineLayout layout = VK_NULL_HANDLE;
    VkPipeline pipeline = VK_NULL_HANDLE;
    VkDescriptorPool pool = VK_NULL_HANDLE;
    VkDescriptorSet set = VK_NULL_HANDLE;
    raw_buffer hits;
};

tracer make_tracer(context& c, std::uint32_t rays) {
    tracer t;
    VkDescriptorSetLayoutBinding b[2] = {
        {0, VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1, VK_SHADER_STAGE_COMPUTE_BIT, nullptr},
        {1, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, VK_SHADER_STAGE_COMPUTE_BIT, nullptr},
    };
    auto lci = make_info<VkDescriptorSetLayoutCreateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO);
    lci.bindingCount = 2;
    lci.pBindings = b;
    check(vkCreateDescriptorSetLayout(c.device, &lci, nullptr, &t.set_layout), "vkCreateDescriptorSetLayout");
    VkPushConstantRange pcr{VK_SHADER_STAGE_COMPUTE_BIT, 0, 16};
    auto plci = make_info<VkPipelineLayoutCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO);
    plci.setLayoutCount = 1;
    plci.pSetLayouts = &t.set_layout;
    plci.pushConstantRangeCount = 1;
    plci.pPushConstantRanges = &pcr;
    check(vkCreatePipelineLayout(c.device, &plci, nullptr, &t.layout), "vkCreatePipelineLayout");
    auto smci = make_info<VkShaderModuleCreateInfo>(VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO);
    smci.codeSize = sizeof(bench_trace_spv);
    smci.pCode = bench_trace_spv;
    VkShaderModule module = VK_NULL_HANDLE;
    check(vkCreateShaderModule(c.device, &smci, nullptr, &module), "vkCreateShaderModule");
    auto cpci = make_info<VkComputePipelineCreateInfo>(VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO);
    cpci.stage = make_info<VkPipelineShaderStageCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO);
    cpci.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
    cpci.stage.module = module;
    cpci.stage.pName = "main";
    cpci.layout = t.layout;
    check(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cpci, nullptr, &t.pipeline), "vkCreateComputePipelines");
    vkDestroyShaderModule(c.device, module, nullptr);
    VkDescriptorPoolSize sizes[2] = {{VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1}, {VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1}};
    auto dpci = make_info<VkDescriptorPoolCreateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO);
    dpci.maxSets = 1;
    dpci.poolSizeCount = 2;
    dpci.pPoolSizes = sizes;
    check(vkCreateDescriptorPool(c.device, &dpci, nullptr, &t.pool), "vkCreateDescriptorPool");
    auto dsai = make_info<VkDescriptorSetAllocateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO);
    dsai.descriptorPool = t.pool;
    dsai.descriptorSetCount = 1;
    dsai.pSetLayouts = &t.set_layout;
    check(vkAllocateDescriptorSets(c.device, &dsai, &t.set), "vkAllocateDescriptorSets");
    t.hits = make_buffer(c, VkDeviceSize{rays} * 4, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
    return t;
}

void destroy_tracer(context& c, tracer& t) {
    destroy(c, t.hits);
    vkDestroyDescriptorPool(c.device, t.pool, nullptr);
    vkDestroyPipeline(c.device, t.pipeline, nullptr);
    vkDestroyPipelineLayout(c.device, t.layout, nullptr);
    vkDestroyDescriptorSetLayout(c.device, t.set_layout, nullptr);
}

// Median GPU ms (CPU wall ms where there are no timestamps) of tracing `rays` rays against `tlas`; the hit count.
std::pair<double, std::uint64_t> trace(context& c, tracer& t, VkAccelerationStructureKHR tlas, std::uint32_t rays,
                                       float extent, int reps) {
    auto asw = make_info<VkWriteDescriptorSetAccelerationStructureKHR>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET_ACCELERATION_STRUCTURE_KHR);
    asw.accelerationStructureCount = 1;
    asw.pAccelerationStructures = &tlas;
    VkDescriptorBufferInfo bi{t.hits.handle, 0, VK_WHOLE_SIZE};
    VkWriteDescriptorSet w[2] = {make_info<VkWriteDescriptorSet>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET),
                                 make_info<VkWriteDescriptorSet>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET)};
    w[0].pNext = &asw;
    w[0].dstSet = t.set;
    w[0].dstBinding = 0;
    w[0].descriptorCount = 1;
    w[0].descriptorType = VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR;
    w[1].dstSet = t.set;
    w[1].dstBinding = 1;
    w[1].descriptorCount = 1;
    w[1].descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_BUFFER;
    w[1].pBufferInfo = &bi;
    vkUpdateDescriptorSets(c.device, 2, w, 0, nullptr);
    const std::uint32_t groups = (rays + 63) / 64;
    const std::uint32_t gx = std::min<std::uint32_t>(groups, 1024), gy = (groups + gx - 1) / gx;
    struct { std::uint32_t count, seed; float extent, tmax; } push{rays, 0x9e3779b9u, extent, extent * 2.0f};
    std::vector<double> times;
    std::uint64_t hit_count = 0;
    for (int rep = 0; rep < reps + 1; ++rep) {
        const auto t0 = clock_type::now();
        begin(c);
        // The previous dispatch's writes (and the host's reads of them) are done: the fence wait ordered them.
        ts_begin(c, 0);
        vkCmdBindPipeline(c.cmd, VK_PIPELINE_BIND_POINT_COMPUTE, t.pipeline);
        vkCmdBindDescriptorSets(c.cmd, VK_PIPELINE_BIND_POINT_COMPUTE, t.layout, 0, 1, &t.set, 0, nullptr);
        vkCmdPushConstants(c.cmd, t.layout, VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof push, &push);
        vkCmdDispatch(c.cmd, gx, gy, 1);
        ts_end(c, 0);
        auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(c.cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0, nullptr, 0, nullptr);
        submit_wait(c);
        const double cpu = ms_since(t0);
        const auto ts = ts_read(c, 1);
        if (rep == 0) {
            const float* h = static_cast<const float*>(t.hits.mapped);
            for (std::uint32_t i = 0; i < rays; ++i) hit_count += h[i] >= 0.0f;
            continue;
        }
        times.push_back(c.has_timestamps ? ticks_ms(c, ts[0], ts[1]) : cpu);
    }
    return {median(times), hit_count};
}

void bench_trace(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                 const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame) {
    instance_field field = make_instances(n, blas);
    tracer t = make_tracer(c, opt.rays);
    double ms[2] = {0, 0};
    std::uint64_t hits[2] = {0, 0};
    for (int order = 0; order < 2; ++order) { // 0: Morton, 1: shuffled
        if (order == 1) {
            // Fisher-Yates with splitmix64 (std::mt19937 would pull libstdc++'s random.o and with it arc4random,
            // i.e. GLIBC_2.36, into the portable binary).
            std::uint64_t state = 12345;
            auto next = [&state]() {
                std::uint64_t z = (state += 0x9e3779b97f4a7c15ull);
                z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
                z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
                return z ^ (z >> 31);
            };
            for (std::size_t i = field.records.size(); i > 1; --i) std::swap(field.records[i - 1], field.records[next() % i]);
        }
        auto tlas = must(rtas::vk::basic_tlas_builder<rtas::vk::block_allocator>::create(
                             c.d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = n, .allow_update = false,
                                          .reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT}}),
                         "tlas_builder::create");
        ++frame;
        auto view = must(tlas.instances(frame, n), "tlas_builder::instances");
        std::memcpy(view.data, field.records.data(), std::size_t{n} * sizeof(VkAccelerationStructureInstanceKHR));
        begin(c);
        auto tf = must(tlas.record(c.cmd, frame, n, 0, ring), "tlas_builder::record");
        submit_wait(c);
        ring.collect(frame);
        std::tie(ms[order], hits[order]) = trace(c, t, tf.tlas, opt.rays, field.extent, opt.reps);
    }
    destroy_tracer(c, t);
    const double mr0 = opt.rays / (ms[0] * 1e-3) * 1e-6, mr1 = opt.rays / (ms[1] * 1e-3) * 1e-6;
    std::printf("\n[4] Ray-query throughput: %u rays (incoherent, closest hit) into a TLAS of %u instances x %u BLAS, median of %d (%s)\n",
                opt.rays, n, static_cast<unsigned>(blas.size()), opt.reps, c.has_timestamps ? "GPU timestamps" : "CPU wall");
    std::printf("  Morton-ordered instances  %10s ms  %10.4g Mrays/s  hits %" PRIu64 "\n", fmt_ms(ms[0]).c_str(), mr0, hits[0]);
    std::printf("  shuffled instances        %10s ms  %10.4g Mrays/s  hits %" PRIu64 "\n", fmt_ms(ms[1]).c_str(), mr1, hits[1]);
    std::printf("  shuffled / Morton time    %10s\n", fmt_x(ms[1] / ms[0]).c_str());
    section s("ray_query_" + std::to_string(n));
    s.w.num("instances", n);
    s.w.num("rays", opt.rays);
    s.w.num("morton_ms", ms[0]);
    s.w.num("shuffled_ms", ms[1]);
    s.w.num("morton_mrays_per_s", mr0);
    s.w.num("shuffled_mrays_per_s", mr1);
    s.w.num("shuffled_over_morton", ms[1] / ms[0]);
    s.w.num("morton_hits", double(hits[0]));
    s.w.num("shuffled_hits", double(hits[1]));
}

} // namespace

int main(int argc, char** argv) {
    const options opt = parse(argc, argv);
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
    std::printf("  timestampPeriod %g ns, timestamps %s, ray query %s, validation %s\n", c.properties.limits.timestampPeriod,
                c.has_timestamps ? "yes" : "no (CPU wall time only)", c.ray_query ? "yes" : "no", c.validation ? "on" : "off");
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
    if (opt.runs("tlas") || opt.runs("compaction") || opt.runs("trace")) {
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
        // 4. Ray query
        if (opt.trace && c.ray_query && opt.runs("trace")) bench_trace(c, opt, alloc, ring, pool.addresses, opt.quick ? 4096 : 100000, frame);
        else std::printf("\n[4] Ray-query throughput: skipped (%s)\n", c.ray_query ? "--no-trace" : "no ray query");
        vkDeviceWaitIdle(c.device);
        destroy_blas_pool(c, ring, pool);
        ring.flush();
    }

    destroy_context(c);
    const int validation_messages = c.inst.validation_messages(); // including those from destroying the device
    if (c.validation) std::printf("\nvalidation messages: %d\n", validation_messages);

    if (!opt.json.empty()) {
        std::string text = "{\n  \"benchmark\": \"rtas bench_gpu\",\n  \"sections\": {";
        for (std::size_t i = 0; i < g_sections.size(); ++i)
            text += std::string(i ? "," : "") + "\n  \"" + g_sections[i].first + "\": {" + g_sections[i].second + "\n  }";
        text += "\n  },\n  \"validation_messages\": " + std::to_string(validation_messages) + "\n}\n";
        std::FILE* f = std::fopen(opt.json.c_str(), "w");
        const bool ok = f != nullptr && std::fwrite(text.data(), 1, text.size(), f) == text.size();
        if (f != nullptr && std::fclose(f) != 0) f = nullptr;
        if (!ok || f == nullptr) { std::fprintf(stderr, "bench_gpu: cannot write %s\n", opt.json.c_str()); return 1; }
        std::printf("JSON written to %s\n", opt.json.c_str());
    }
    return validation_messages > 0 ? 1 : 0;
}
