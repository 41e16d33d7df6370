// bench_gpu: what the sections of the GPU benchmark share (bench_gpu.cpp: options, device, main; blas.cpp: 1 and
// 1b; tlas.cpp: 2; compaction.cpp: 3; trace.cpp: 4; device.cpp: device). Vulkan comes through volk (its implementation is in
// bench_gpu.cpp), the device bootstrap from rtas_support.
#ifndef RTAS_BENCH_GPU_HPP
#define RTAS_BENCH_GPU_HPP

#include <volk.h>

#include <algorithm>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <initializer_list>
#include <ctime>
#include <limits>
#include <stdint.h>
#include <tuple>
#include <type_traits>
#include <utility>
#include <span>
#include <numeric>
#include <string>
#include <vector>

#include <rtas/aabb.hpp>
#include <rtas/deferred_delete.hpp>
#include <rtas/detail/morton.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>
#include <rtas/vulkan/manager_types.hpp>
#include <rtas/vulkan/memory.hpp>
#include <rtas/vulkan/tlas_builder.hpp>
#include <rtas_support/vk_support.hpp>

namespace bench_gpu {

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
    std::string sections = "blas,limit,tlas,compaction,trace,retained,frame,device,budget,stream"; // --sections: which parts run
    bool runs(const char* name) const { return ("," + sections + ",").find("," + std::string(name) + ",") != std::string::npos; }
};


// ------------------------------------------------------------------------------------------------- Vulkan context

inline void check(VkResult r, const char* what) {
    if (r != VK_SUCCESS) {
        std::fprintf(stderr, "bench_gpu: %s failed: VkResult %d\n", what, static_cast<int>(r));
        std::exit(1);
    }
}

template <class T>
inline T must(rtas::result<T> r, const char* what) {
    if (!r) {
        std::fprintf(stderr, "bench_gpu: %s: %s\n", what, r.error().message.c_str());
        std::exit(1);
    }
    return std::move(*r);
}
inline void must(rtas::result<void> r, const char* what) {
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
    bool ray_query = false;            // rayQuery enabled (section 4 traces by ray query)
    bool ray_tracing_pipeline = false; // rayTracingPipeline enabled (section 4 traces by the pipeline too)
    VkPhysicalDeviceRayTracingPipelinePropertiesKHR rt_properties =
        make_info<VkPhysicalDeviceRayTracingPipelinePropertiesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_PROPERTIES_KHR);
    bool validation = false;
};

using rtas_support::device_type_name;

// The immediate-submit helper (the seed's shape): begin the one command buffer, ..., end, submit, wait.
inline void begin(context& c) { must(rtas_support::begin_commands(c, c.cmd), "begin_commands"); }
inline void submit_wait(context& c) { must(rtas_support::submit_and_wait(c, c.cmd), "submit_and_wait"); }

// Timestamp pair `slot` (queries 2*slot, 2*slot+1); the reset is recorded with the first write.
inline void ts_begin(context& c, std::uint32_t slot) {
    if (!c.has_timestamps) return;
    vkCmdResetQueryPool(c.cmd, c.timestamps, 2 * slot, 2);
    vkCmdWriteTimestamp(c.cmd, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, c.timestamps, 2 * slot);
}
inline void ts_end(context& c, std::uint32_t slot) {
    if (!c.has_timestamps) return;
    vkCmdWriteTimestamp(c.cmd, VK_PIPELINE_STAGE_BOTTOM_OF_PIPE_BIT, c.timestamps, 2 * slot + 1);
}
// Raw ticks of `pairs` pairs from slot 0 (after the fence wait).
inline std::vector<std::uint64_t> ts_read(context& c, std::uint32_t pairs) {
    std::vector<std::uint64_t> v(2 * pairs, 0);
    if (!c.has_timestamps || pairs == 0) return v;
    check(vkGetQueryPoolResults(c.device, c.timestamps, 0, 2 * pairs, v.size() * 8, v.data(), 8,
                                VK_QUERY_RESULT_64_BIT | VK_QUERY_RESULT_WAIT_BIT),
          "vkGetQueryPoolResults(timestamps)");
    for (auto& t : v) t &= c.timestamp_mask;
    return v;
}
inline double ticks_ms(const context& c, std::uint64_t a, std::uint64_t b) {
    return static_cast<double>((b - a) & c.timestamp_mask) * c.timestamp_period_ns * 1e-6;
}

inline double ms_since(clock_type::time_point t0) {
    return std::chrono::duration<double, std::milli>(clock_type::now() - t0).count();
}

// The calling thread's CPU time in ms (CLOCK_THREAD_CPUTIME_ID where there is one, else the steady clock): on a
// loaded machine a wall-clock interval also counts the time the thread was not running.
inline double thread_ms() {
#if defined(CLOCK_THREAD_CPUTIME_ID)
    timespec t{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return double(t.tv_sec) * 1e3 + double(t.tv_nsec) * 1e-6;
#else
    return std::chrono::duration<double, std::milli>(clock_type::now().time_since_epoch()).count();
#endif
}

inline double median(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const std::size_t m = v.size() / 2;
    return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

// A buffer with its own device memory (the seed's way, and the benchmark's own geometry buffers).
using raw_buffer = rtas_support::buffer;

inline raw_buffer make_buffer(const context& c, VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) {
    return must(rtas_support::make_buffer(c, size, usage,
                                          host_visible ? rtas_support::memory_kind::host_visible
                                                       : rtas_support::memory_kind::device_local),
                "make_buffer");
}

inline void destroy(const context& c, raw_buffer& b) { rtas_support::destroy(c, b); }

// Device-local buffer filled through a staging copy.
inline raw_buffer make_device_buffer(context& c, const void* data, VkDeviceSize size, VkBufferUsageFlags usage) {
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
inline mesh_set make_meshes(context& c, std::span<const std::uint32_t> tris) {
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
inline mesh_set make_meshes(context& c, std::uint32_t count, std::uint32_t triangles) {
    const std::vector<std::uint32_t> tris(count, triangles);
    return make_meshes(c, tris);
}

// ------------------------------------------------------------------------------------------------- rtas plumbing

using garbage_ring = rtas::basic_deferred_delete<rtas::vk::garbage, rtas::vk::garbage_deleter<rtas::vk::block_allocator>>;

inline garbage_ring make_ring(const context& c, rtas::vk::block_allocator& alloc) {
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
    // Several numbers, in order.
    void nums(std::initializer_list<std::pair<const char*, double>> kv) {
        for (const auto& [k, v] : kv) num(k, v);
    }
    // A series of numbers: [v0, v1, ...] (a per-frame series, say).
    void array(const std::string& k, std::span<const double> v) {
        key(k);
        s += '[';
        char b[40];
        for (std::size_t i = 0; i < v.size(); ++i) {
            std::snprintf(b, sizeof b, "%.6g", v[i]);
            s += i ? "," : "";
            s += std::isfinite(v[i]) ? b : "null";
        }
        s += ']';
    }
    // A nested object: what `inner` wrote, in braces.
    void object(const std::string& k, const json_writer& inner) {
        key(k);
        s += "{" + inner.s + "\n    }";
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

inline std::vector<std::pair<std::string, std::string>> g_sections; // name -> JSON object body
inline std::string g_json_path;                                       // --json; empty: none written

// Writes every section collected so far to g_json_path (through a temporary file and a rename, so a kill never
// leaves half a file). Called as each section ends, with validation_messages < 0 ("complete": false, the count
// not known yet): a run cut short by a timeout keeps the sections it finished. main's last call has the count.
inline bool write_sections_json(int validation_messages) {
    if (g_json_path.empty()) return true;
    std::string text = "{\n  \"benchmark\": \"rtas bench_gpu\",\n  \"sections\": {";
    for (std::size_t i = 0; i < g_sections.size(); ++i)
        text += std::string(i ? "," : "") + "\n  \"" + g_sections[i].first + "\": {" + g_sections[i].second + "\n  }";
    text += "\n  },\n  \"complete\": " + std::string(validation_messages >= 0 ? "true" : "false") +
            ",\n  \"validation_messages\": " + (validation_messages >= 0 ? std::to_string(validation_messages) : "null") + "\n}\n";
    const std::string tmp = g_json_path + ".part";
    std::FILE* f = std::fopen(tmp.c_str(), "w");
    bool ok = f != nullptr && std::fwrite(text.data(), 1, text.size(), f) == text.size();
    if (f != nullptr && std::fclose(f) != 0) ok = false;
    ok = ok && std::rename(tmp.c_str(), g_json_path.c_str()) == 0;
    if (!ok) {
        std::remove(tmp.c_str());
        std::fprintf(stderr, "bench_gpu: cannot write %s\n", g_json_path.c_str());
    }
    return ok;
}

struct section {
    std::string name;
    json_writer w;
    explicit section(std::string n) : name(std::move(n)) {}
    ~section() {
        try { // a destructor must not throw: a failed allocation here loses this section, not the run
            g_sections.emplace_back(name, w.s);
            (void)write_sections_json(-1);
        } catch (...) {
            std::fprintf(stderr, "bench_gpu: section %s not recorded (out of memory)\n", name.c_str());
        }
    }
};

inline std::string fmt_ms(double v) {
    char b[32];
    if (!std::isfinite(v)) return "n/a";
    std::snprintf(b, sizeof b, v < 0.1 ? "%.4f" : v < 10 ? "%.3f" : "%.2f", v);
    return b;
}
inline std::string fmt_x(double v) {
    char b[32];
    if (!std::isfinite(v)) return "n/a";
    std::snprintf(b, sizeof b, "%.2fx", v);
    return b;
}
inline std::string fmt_mib(double bytes) {
    char b[32];
    if (bytes < 1048576.0) std::snprintf(b, sizeof b, "%.1f KiB", bytes / 1024.0);
    else std::snprintf(b, sizeof b, "%.2f MiB", bytes / 1048576.0);
    return b;
}

constexpr double nan_v = std::numeric_limits<double>::quiet_NaN();

// ------------------------------------------------------------------------------------------------- instances

struct instance_field {
    std::vector<VkAccelerationStructureInstanceKHR> records; // Morton order
    float extent = 0.0f;
};

// `n` instances on a cubic grid (spacing 1.5, each a unit patch with a per-instance rotation), in Morton order,
// referencing the BLAS addresses round-robin.
inline instance_field make_instances(std::uint32_t n, const std::vector<VkDeviceAddress>& blas) {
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

inline void make_blas_pool(context& c, rtas::vk::block_allocator& alloc, garbage_ring& ring, blas_pool& p, std::uint32_t count,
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

inline void destroy_blas_pool(context& c, garbage_ring& ring, blas_pool& p) {
    for (auto& o : p.objects) ring.retire(rtas::vk::garbage{o.handle, o.storage, VK_NULL_HANDLE}, 0);
    p.objects.clear();
    destroy(c, p.meshes.vertices);
    destroy(c, p.meshes.indices);
}

// ------------------------------------------------------------------------------------------------- the manager's scene

// The engine's own types for the sections that drive the manager (6, device), shaped for rtas's default traits
// (members id / surfaces / bounds, mesh / transform / custom_index, objects).
struct frame_mesh {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
    rtas::aabb bounds{{0, 0, -0.1f}, {1, 1, 0.1f}}; // make_meshes' height fields (the retained path's refit rule)
};
struct frame_object {
    const frame_mesh* mesh = nullptr;
    rtas::transform3x4 transform = rtas::identity_transform;
    std::uint32_t custom_index = 0;
};
struct frame_draw_list {
    std::vector<frame_object> objects;
};

// The manager of a measured steady frame over n instances: two frames in flight, no compaction (no BLAS address
// changes while measuring), a budget that builds the whole scene at once, the TLAS read by the ray-tracing stage
// on a device without ray query (compute otherwise).
inline rtas::vk::manager_create_info steady_manager_info(const context& c, std::uint32_t n) {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.compaction = false;
    info.budget = {.max_builds = 1024, .max_triangles = 1u << 24, .max_bytes = 1ull << 32};
    info.tlas.initial_instance_capacity = n;
    info.tlas.reader_stages = c.ray_tracing_pipeline && !c.ray_query ? VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR
                                                                     : VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    return info;
}

// ------------------------------------------------------------------------------------------------- sections

// 1. BLAS builds: the seed (per-mesh submit + wait) against one record_builds batch (blas.cpp).
void bench_blas(context& c, const options& opt, std::uint32_t count, std::uint32_t triangles);
// 1b. record_builds against the raw-Vulkan limit for the same batch (blas.cpp).
void bench_blas_limit(context& c, const options& opt, const std::string& name, std::span<const std::uint32_t> tris);
// A mixed set: `count` meshes from 100 to 100k triangles, log-uniform, in a fixed shuffled order (blas.cpp).
std::vector<std::uint32_t> mixed_triangles(std::uint32_t count);
// 2. TLAS rebuild vs update (tlas.cpp).
void bench_tlas(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                const std::vector<VkDeviceAddress>& blas, std::uint32_t n, rtas::vk::instance_memory_mode mode,
                std::uint64_t& frame);
// 3. Compaction (compaction.cpp).
void bench_compaction(context& c, const options& opt, std::uint32_t count, std::uint32_t triangles);
// 4. Trace throughput, Morton-ordered vs shuffled instances, by ray query and by the ray-tracing pipeline (trace.cpp).
void bench_trace(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                 const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame);
// 6. The whole frame through the manager, draw-list and retained paths (frame.cpp).
void bench_frame(context& c, const options& opt, std::uint32_t n, std::uint32_t mesh_count, std::uint64_t& frame);

// 4b. Trace time after N TLAS updates under motion vs after a fresh build (trace.cpp).
void bench_refit_decay(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                       const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame);
// 5. Retained instances: library CPU per frame vs GPU, static / 1% / 100% moving (retained.cpp).
void bench_retained(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                    const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame);
// 7. The GPU-time budget against fixed triangle budgets while meshes stream in (budget.cpp).
void bench_budget(context& c, const options& opt, std::uint32_t count, double budget_ms);
// 8. P3: one per frame, all at once, triangle, byte and GPU-time budgets while meshes arrive in a running frame
// loop, per-frame series in the JSON (budget.cpp).
void bench_stream(context& c, const options& opt, std::uint32_t count, double budget_ms);
// device. GPU-written instances (issue 9): host CPU per frame of the device path (begin_frame + pump +
// record_blas_table + build_tlas_device, a compute pass writing the n records between them) against the draw-list
// path's (plain packer) and the retained path's same-scene frames (device.cpp).
void bench_device(context& c, const options& opt, std::span<const std::uint32_t> counts, std::uint32_t mesh_count,
                  std::uint64_t& frame);

} // namespace bench_gpu

#endif // RTAS_BENCH_GPU_HPP
