// bench_gpu: GPU benchmark of rtas against the seed engine's way of doing things, on one device, in one run.
//
//   1. BLAS builds: one submit + fence wait + scratch create/destroy per mesh (the seed, defects 1/2) versus one
//      rtas::vk::blas_builder::record_builds batch in one command buffer (one submit + wait).
//   2. TLAS: full rebuild versus update (refit) with rtas::vk::basic_tlas_builder, host-visible and staged instances.
//   3. Compaction: bytes before / after record_compactions (min_compaction_saving = 0).
//   4. Ray-query throughput on a TLAS of Morton-ordered versus shuffled instances.
//   5. Retained instances (rtas::vk::basic_retained_tlas): per frame, the library's CPU time (set_transforms +
//      record) against the GPU time of what it recorded, static, 1% and 100% moving, and the bytes uploaded.
//
// Times: CPU wall time around record + submit + wait, and GPU time from vkCmdWriteTimestamp (timestampPeriod) where
// the queue supports timestamps. Each figure is the median over --reps repetitions after one warm-up.
//
// Vulkan is loaded at run time through volk (dlopen of libvulkan.so.1): no link-time dependency on the loader, no
// validation layer needed (--validate enables VK_LAYER_KHRONOS_validation when installed).
//
//   bench_gpu [--quick] [--reps N] [--device-index I] [--json PATH] [--validate] [--rays N] [--no-trace]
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
#include <numeric>
#include <string>
#include <vector>

#include <rtas/deferred_delete.hpp>
#include <rtas/detail/morton.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>
#include <rtas/vulkan/memory.hpp>
#include <rtas/vulkan/retained_tlas.hpp>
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
};

[[noreturn]] void usage(const char* argv0, int code) {
    std::fprintf(code ? stderr : stdout,
                 "usage: %s [--quick] [--reps N] [--device-index I] [--json PATH] [--validate] [--rays N] [--no-trace]\n"
                 "  --quick         small sizes (lavapipe / CI smoke)\n"
                 "  --reps N        timed repetitions per case (median reported; default 5, quick 3)\n"
                 "  --device-index  index into vkEnumeratePhysicalDevices (default: first discrete, else first capable)\n"
                 "  --json PATH     write the results as JSON\n"
                 "  --validate      enable VK_LAYER_KHRONOS_validation (+ synchronization validation) if installed\n"
                 "  --rays N        rays per ray-query measurement (default 4M, quick 4096)\n"
                 "  --no-trace      skip the ray-query throughput measurement\n",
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

mesh_set make_meshes(context& c, std::uint32_t count, std::uint32_t triangles) {
    std::uint32_t gx = 1; // gx x gy quads, gy about 2 gx
    while (2 * gx * gx < triangles / 2) gx *= 2;
    const std::uint32_t gy = std::max(1u, triangles / (2 * gx));
    const std::uint32_t vx = gx + 1, vy = gy + 1, nv = vx * vy, nt = 2 * gx * gy;
    std::vector<float> v;
    std::vector<std::uint32_t> idx;
    v.reserve(std::size_t{count} * nv * 3);
    idx.reserve(std::size_t{count} * nt * 3);
    mesh_set m;
    m.triangles_per_mesh = nt;
    for (std::uint32_t k = 0; k < count; ++k) {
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
    }
    m.vertices = make_device_buffer(c, v.data(), v.size() * sizeof(float), geometry_usage);
    m.indices = make_device_buffer(c, idx.data(), idx.size() * sizeof(std::uint32_t), geometry_usage);
    for (std::uint32_t k = 0; k < count; ++k) {
        rtas::surface_desc s;
        s.vertex_address = m.vertices.address + std::uint64_t{k} * nv * 12u;
        s.vertex_format = VK_FORMAT_R32G32B32_SFLOAT;
        s.vertex_stride = 12;
        s.max_vertex = nv - 1;
        s.index_address = m.indices.address + std::uint64_t{k} * nt * 12u;
        s.index = rtas::index_type::u32;
        s.triangle_count = nt;
        s.opaque = true;
        m.surfaces.push_back(s);
    }
    return m;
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
    std::snprintf(b, sizeof b, v < 10 ? "%.3f" : "%.2f", v);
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
    if (opt.quick) {
        bench_blas(c, opt, 64, 1024);
        bench_blas(c, opt, 16, 16384);
    } else {
        bench_blas(c, opt, 256, 1024);
        bench_blas(c, opt, 64, 16384);
    }

    // 2. TLAS rebuild vs update (and 4. ray query) over a pool of small BLAS
    {
        auto alloc = must(rtas::vk::block_allocator::create(c.d), "block_allocator::create");
        auto ring = make_ring(c, alloc);
        blas_pool pool;
        make_blas_pool(c, alloc, ring, pool, 16, 1024);
        std::uint64_t frame = 1;
        std::printf("\n[2] TLAS rebuild vs update (tlas_builder, GPU time around record(), median of %d)\n", opt.reps);
        const std::vector<std::uint32_t> counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                            : std::vector<std::uint32_t>{10000, 100000};
        for (std::uint32_t n : counts)
            for (auto mode : {rtas::vk::instance_memory_mode::host_visible, rtas::vk::instance_memory_mode::staged})
                bench_tlas(c, opt, alloc, ring, pool.addresses, n, mode, frame);
        // 3. Compaction
        if (opt.quick) bench_compaction(c, opt, 64, 1024);
        else {
            bench_compaction(c, opt, 256, 1024);
            bench_compaction(c, opt, 64, 16384);
        }
        // 5. Retained instances
        std::printf("\n[5] Retained instances (retained_tlas, library CPU per frame vs GPU, median of %d)\n", opt.reps);
        const std::vector<std::uint32_t> retained_counts = opt.quick ? std::vector<std::uint32_t>{1000, 10000}
                                                                     : std::vector<std::uint32_t>{10000, 100000, 1000000};
        for (std::uint32_t n : retained_counts) bench_retained(c, opt, alloc, ring, pool.addresses, n, frame);
        // 4. Ray query
        if (opt.trace && c.ray_query) bench_trace(c, opt, alloc, ring, pool.addresses, opt.quick ? 4096 : 100000, frame);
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
