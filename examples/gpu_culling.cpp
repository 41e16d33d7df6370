// gpu_culling: GPU-written instances. The engine's own compute pass frustum-culls a few thousand placements of six
// meshes and writes the visible ones straight into the TLAS instance buffer through shaders/rtas/instances.glsl;
// rtas builds the TLAS from that buffer (build_tlas_device) and a second pass traces one ray per pixel into an
// image of (distance, custom index). The same scene then goes through the CPU draw-list path (the same frustum test
// on the CPU, build_tlas over the surviving objects) and the two images must match.
//
// Frames come in pairs, two frames in flight (--frames-in-flight N for more): frame 2p - 1 takes the device path (pump builds at most ONE BLAS, so
// the meshes stream in over the first pairs), frame 2p the CPU path with the same camera and no pump, so both see
// the same BLAS set (a mesh not built yet is absent from both images: unhittable on the device path, skipped on the
// CPU path). The camera moves between pairs.
//
// Exit status non-zero unless, for every pair:
//   - the images MATCH: every pixel has the same hit custom index (or both miss), and where it hit, the distances
//     differ by at most 1e-5 (|t_device - t_cpu| <= 1e-5; the same BLAS and transforms give the same t);
//   - the GPU's visible count equals the CPU cull's;
// and, for every device frame whose feedback came back (mgr.device_feedback(), read frames later without waiting):
//   - not_ready = the visible placements whose mesh was not built at that frame, stale = those whose handle was
//     stale (the removed mesh's, below), failed = 0, no overflow, and the request list = exactly the not-ready meshes;
// and the run saw a frame with meshes not ready, one with a stale handle and pairs with every mesh built. Any
// validation message fails.
//
//   rtas_gpu_culling [--width W] [--height H] [--frames N] [--frames-in-flight F] [--out DIR] [--no-validation]
// --out DIR writes the last pair's two images as PPM (grey by distance, tinted by mesh).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "common/compute_pass.hpp"
#include "common/example_context.hpp"
#include "common/hello_scene.hpp" // Mesh, Object, DrawList: the application's own types

#include <rtas/vulkan/manager.hpp>

#include "rtas_gpu_culling_shaders.hpp"

namespace {

using example::DrawList;
using example::Mesh;
using example::Object;

// ------------------------------------------------------------------------------------------------ the scene

constexpr std::uint32_t grid_side = 64;    // 64 x 64 objects on a ground square: 4,097 placements
constexpr float grid_spacing = 3.0f;       // objects are at most 0.95 * sqrt(2) wide from their centre: no overlap
constexpr float ground_half = 100.0f;
// In pair 9's device frame the engine removes mesh 3 (the octahedra) and, as an engine whose GPU-side handle table
// lags its host, still hands the shader the old handle that frame: the handle is stale, so every octahedron resolves
// to the unhittable instance (counted as stale) and the CPU frame after it, which requests the mesh again, skips
// them as not ready. The next device frame takes the new handle.
constexpr std::uint32_t remove_pair = 9, removed_mesh = 3;

// A placement as the culling shader reads it (gpu_culling_cull.comp, std430): 80 bytes.
struct placement {
    float rows[3][4];    // object to world, row-major
    float sphere[4];     // world-space bounding sphere: centre, radius
    std::uint32_t mesh;  // index into the per-frame handle table
    std::uint32_t id;    // custom index
    std::uint32_t pad[2];
};
static_assert(sizeof(placement) == 80, "placement must match gpu_culling_cull.comp's std430 struct");

struct shape {
    std::vector<float> positions; // xyz
    std::vector<std::uint32_t> indices;
};

// The ground (a square) and five solids, each within [-1, 1]^3 around its origin.
std::vector<shape> make_shapes() {
    std::vector<shape> s(6);
    s[0] = {{-1, -1, 0, 1, -1, 0, 1, 1, 0, -1, 1, 0}, {0, 1, 2, 0, 2, 3}};
    s[1].positions = {-1, -1, -1, 1, -1, -1, 1, 1, -1, -1, 1, -1, -1, -1, 1, 1, -1, 1, 1, 1, 1, -1, 1, 1}; // cube
    s[1].indices = {0, 2, 1, 0, 3, 2, 4, 5, 6, 4, 6, 7, 0, 1, 5, 0, 5, 4, 1, 2, 6, 1, 6, 5, 2, 3, 7, 2, 7, 6, 3, 0, 4, 3, 4, 7};
    s[2].positions = {-1, -1, -1, 1, -1, -1, 1, 1, -1, -1, 1, -1, 0, 0, 1}; // pyramid
    s[2].indices = {0, 2, 1, 0, 3, 2, 0, 1, 4, 1, 2, 4, 2, 3, 4, 3, 0, 4};
    s[3].positions = {1, 0, 0, -1, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 1, 0, 0, -1}; // octahedron
    s[3].indices = {0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5};
    s[4].positions = {1, 1, 1, 1, -1, -1, -1, 1, -1, -1, -1, 1}; // tetrahedron
    s[4].indices = {0, 1, 2, 0, 3, 1, 0, 2, 3, 1, 3, 2};
    // a hexagonal prism
    for (int k = 0; k < 6; ++k) {
        const float a = 1.0471976f * static_cast<float>(k);
        for (float z : {-1.0f, 1.0f}) s[5].positions.insert(s[5].positions.end(), {0.9f * std::cos(a), 0.9f * std::sin(a), z});
    }
    for (std::uint32_t k = 0; k < 6; ++k) {
        const std::uint32_t a = 2 * k, b = 2 * ((k + 1) % 6);
        s[5].indices.insert(s[5].indices.end(), {a, b, b + 1, a, b + 1, a + 1});
        if (k >= 1 && k <= 4) {
            const std::uint32_t c = 2 * (k + 1);
            s[5].indices.insert(s[5].indices.end(), {0, c, 2 * k, 1, 2 * k + 1, c + 1}); // caps as fans from vertex 0 / 1
        }
    }
    return s;
}

float radius_of(const shape& s) {
    float r = 0;
    for (std::size_t i = 0; i < s.positions.size(); i += 3)
        r = std::max(r, std::sqrt(s.positions[i] * s.positions[i] + s.positions[i + 1] * s.positions[i + 1] +
                                  s.positions[i + 2] * s.positions[i + 2]));
    return r;
}

std::uint32_t hash(std::uint32_t x) {
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    return x ^ (x >> 16);
}

struct scene {
    example::buffer vb, ib;
    std::vector<Mesh> meshes;
    std::vector<placement> placements;

    explicit scene(const example::context& ctx) {
        const std::vector<shape> shapes = make_shapes();
        std::vector<float> positions;
        std::vector<std::uint32_t> indices;
        std::vector<std::pair<std::uint32_t, std::uint32_t>> first; // (vertex, index) per shape
        for (const shape& s : shapes) {
            first.emplace_back(static_cast<std::uint32_t>(positions.size() / 3), static_cast<std::uint32_t>(indices.size()));
            positions.insert(positions.end(), s.positions.begin(), s.positions.end());
            indices.insert(indices.end(), s.indices.begin(), s.indices.end());
        }
        const VkBufferUsageFlags geometry = VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR;
        vb = ctx.make_buffer(positions.size() * 4, geometry, true);
        ib = ctx.make_buffer(indices.size() * 4, geometry, true);
        std::memcpy(vb.mapped, positions.data(), positions.size() * 4);
        std::memcpy(ib.mapped, indices.data(), indices.size() * 4);
        for (std::uint32_t k = 0; k < shapes.size(); ++k) {
            const rtas::surface_desc surface{.vertex_address = vb.address + first[k].first * 12u,
                                             .vertex_stride = 12,
                                             .max_vertex = static_cast<std::uint32_t>(shapes[k].positions.size() / 3 - 1),
                                             .index_address = ib.address + first[k].second * 4u,
                                             .triangle_count = static_cast<std::uint32_t>(shapes[k].indices.size() / 3)};
            meshes.push_back({k + 1, {surface}});
        }
        // The ground, then the grid of objects: a mesh, a size and a turn about z from a hash, lifted 0.1 above
        // the ground (no object touches another or the ground: no two instances hit at one distance).
        auto add = [&](std::uint32_t mesh, float scale, float turn, float x, float y, float z) {
            placement p{};
            const float c = std::cos(turn) * scale, s = std::sin(turn) * scale;
            const float rows[3][4] = {{c, -s, 0, x}, {s, c, 0, y}, {0, 0, scale, z}};
            std::memcpy(p.rows, rows, sizeof rows);
            const float r = radius_of(shapes[mesh]) * scale;
            p.sphere[0] = x, p.sphere[1] = y, p.sphere[2] = z, p.sphere[3] = r;
            p.mesh = mesh;
            p.id = static_cast<std::uint32_t>(placements.size());
            placements.push_back(p);
        };
        add(0, ground_half, 0, 0, 0, 0);
        for (std::uint32_t gy = 0; gy < grid_side; ++gy)
            for (std::uint32_t gx = 0; gx < grid_side; ++gx) {
                const std::uint32_t h = hash(gy * grid_side + gx);
                const float scale = 0.45f + 0.5f * static_cast<float>(h & 0xff) / 255.0f;
                const float turn = 6.2831853f * static_cast<float>((h >> 8) & 0xff) / 256.0f;
                const float x = (static_cast<float>(gx) - 0.5f * (grid_side - 1)) * grid_spacing;
                const float y = (static_cast<float>(gy) - 0.5f * (grid_side - 1)) * grid_spacing;
                add(1 + (h >> 16) % 5, scale, turn, x, y, scale + 0.1f);
            }
    }
    scene(const scene&) = delete; // draw lists point at meshes
    scene& operator=(const scene&) = delete;

    void destroy(const example::context& ctx) {
        ctx.destroy(vb);
        ctx.destroy(ib);
    }
};

// ------------------------------------------------------------------------------------------------ the camera

struct vec3 {
    float x, y, z;
};
vec3 operator-(vec3 a, vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
vec3 operator+(vec3 a, vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
vec3 operator*(vec3 a, float s) { return {a.x * s, a.y * s, a.z * s}; }
float dot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
vec3 cross(vec3 a, vec3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
vec3 normalize(vec3 a) { return a * (1.0f / std::sqrt(dot(a, a))); }

// The tracer's push constants (gpu_culling_trace.comp).
struct camera {
    float eye[4], forward[4], right[4], up[4];
    std::uint32_t size[2];
};
static_assert(sizeof(camera) == 72, "camera must match gpu_culling_trace.comp's push constants");

struct view {
    camera cam;
    float planes[6][4]; // dot(xyz, p) + w >= 0 inside
};

// Pair p's camera: orbiting the middle of the grid at height 24, looking down at a point ahead of it.
view make_view(std::uint32_t pair, std::uint32_t width, std::uint32_t height) {
    const float a = 0.35f * static_cast<float>(pair);
    const vec3 eye{42.0f * std::cos(a), 42.0f * std::sin(a), 24.0f};
    const vec3 target{12.0f * std::cos(a + 2.2f), 12.0f * std::sin(a + 2.2f), 0.0f};
    const vec3 f = normalize(target - eye);
    const vec3 r = normalize(cross(f, {0, 0, 1}));
    const vec3 u = cross(r, f);
    const float ty = std::tan(0.5f * 0.9f); // about 52 degrees vertically
    const float tx = ty * static_cast<float>(width) / static_cast<float>(height);
    view v{};
    auto put = [](float* dst, vec3 a3, float w) { dst[0] = a3.x, dst[1] = a3.y, dst[2] = a3.z, dst[3] = w; };
    put(v.cam.eye, eye, 1);
    put(v.cam.forward, f, 0);
    put(v.cam.right, r * tx, 0);
    put(v.cam.up, u * ty, 0);
    v.cam.size[0] = width, v.cam.size[1] = height;
    // Inward unit normals of the four sides (through the eye), the near plane at 0.1 and the far plane at 1,000.
    auto plane = [&](int k, vec3 n) {
        n = normalize(n);
        put(v.planes[k], n, -dot(n, eye));
    };
    plane(0, r + f * tx);
    plane(1, f * tx - r);
    plane(2, u + f * ty);
    plane(3, f * ty - u);
    put(v.planes[4], f, -dot(f, eye) - 0.1f);
    put(v.planes[5], f * -1.0f, dot(f, eye) + 1000.0f);
    return v;
}

// The culling shader's test, the same operations in the same order (x86-64 compiles this without fused
// multiply-add; the shader's `precise` forbids it there), so both paths keep the same placements.
bool in_frustum(const view& v, const float s[4]) {
    for (const auto& p : v.planes) {
        float d = p[0] * s[0];
        d = d + p[1] * s[1];
        d = d + p[2] * s[2];
        d = d + p[3];
        if (d < -s[3]) return false;
    }
    return true;
}

// ------------------------------------------------------------------------------------------------ frames

struct pixel {
    float t;
    std::uint32_t id;
};

// The culling shader's push constants.
struct cull_push {
    rtas::vk::device_frame_view view;
    VkDeviceAddress instances;
    std::uint32_t count;
    std::uint32_t phase;
};
static_assert(sizeof(cull_push) == 56, "cull_push must match gpu_culling_cull.comp's push constants");

// What the host expects a device frame's feedback to say, from the CPU cull and the BLAS states after pump.
struct expected_feedback {
    std::uint64_t frame = 0;
    std::uint32_t not_ready = 0;
    std::uint32_t stale = 0;
    std::vector<rtas::blas_handle> requested; // ascending by index
};

struct frame_record {
    bool device = false;
    std::uint32_t pair = 0;
    std::uint32_t visible = 0;     // the CPU cull's count
    bool all_ready = false;        // every mesh's BLAS was built when the frame was recorded
};

void write_ppm(const std::string& path, const std::vector<pixel>& img, std::uint32_t w, std::uint32_t h,
               const std::vector<placement>& placements) {
    std::FILE* f = std::fopen(path.c_str(), "wb");
    if (f == nullptr) example::fail("cannot write " + path);
    std::fprintf(f, "P6\n%u %u\n255\n", w, h);
    static const unsigned char tint[6][3] = {{150, 150, 140}, {230, 90, 80}, {90, 200, 110}, {90, 130, 230},
                                             {230, 200, 80}, {200, 110, 220}};
    for (const pixel& p : img) {
        unsigned char rgb[3] = {20, 24, 32};
        if (p.id < placements.size()) {
            const float shade = std::clamp(1.2f - p.t / 110.0f, 0.15f, 1.0f);
            for (int c = 0; c < 3; ++c)
                rgb[c] = static_cast<unsigned char>(static_cast<float>(tint[placements[p.id].mesh][c]) * shade);
        }
        std::fwrite(rgb, 1, 3, f);
    }
    std::fclose(f);
}

} // namespace

int main(int argc, char** argv) {
    const auto width = static_cast<std::uint32_t>(std::atoi(example::flag_value(argc, argv, "--width", "96")));
    const auto height = static_cast<std::uint32_t>(std::atoi(example::flag_value(argc, argv, "--height", "64")));
    const auto frames = static_cast<std::uint64_t>(std::atoi(example::flag_value(argc, argv, "--frames", "24")));
    const auto in_flight = static_cast<std::uint32_t>(std::atoi(example::flag_value(argc, argv, "--frames-in-flight", "2")));
    const char* out_dir = example::flag_value(argc, argv, "--out", nullptr);
    if (width == 0 || height == 0 || frames < 2 || in_flight == 0)
        example::fail("--width, --height and --frames-in-flight must be positive, --frames at least 2");

    example::context ctx(argc, argv, in_flight);
    scene sc(ctx);
    const auto placement_count = static_cast<std::uint32_t>(sc.placements.size());
    const auto mesh_count = static_cast<std::uint32_t>(sc.meshes.size());

    // The manager with the device path on, and a budget of one BLAS build per pump: meshes stream in.
    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.budget = {.max_builds = 1};
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    info.device_instances.enabled = true;
    info.device_instances.request_capacity = 64;
    rtas::vk::manager rt = example::must(rtas::vk::manager::create(ctx.d, info));

    // Buffers: the placements (static), per frame in flight the camera planes + handle table, the GPU's visible
    // counter and the traced image.
    example::buffer placements_buf =
        ctx.make_buffer(sizeof(placement) * placement_count, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
    std::memcpy(placements_buf.mapped, sc.placements.data(), sizeof(placement) * placement_count);
    const VkDeviceSize frame_bytes = sizeof(float) * 24 + 8 * mesh_count;
    std::vector<example::buffer> frame_buf, counter_buf, image_buf;
    constexpr std::uint32_t cull_bindings[] = {0, 1, 2};
    constexpr std::uint32_t trace_bindings[] = {2};
    example::compute_pass cull(ctx.device, ctx.frames_in_flight, gpu_culling_cull_comp, example::compute_pass::no_tlas,
                               cull_bindings, sizeof(cull_push));
    example::compute_pass trace(ctx.device, ctx.frames_in_flight, gpu_culling_trace_comp, 1, trace_bindings,
                                sizeof(camera));
    for (std::uint32_t s = 0; s < ctx.frames_in_flight; ++s) {
        frame_buf.push_back(ctx.make_buffer(frame_bytes, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true));
        counter_buf.push_back(ctx.make_buffer(16, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true));
        image_buf.push_back(ctx.make_buffer(sizeof(pixel) * width * height, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true));
        cull.write_buffer(s, 0, placements_buf);
        cull.write_buffer(s, 1, frame_buf[s]);
        cull.write_buffer(s, 2, counter_buf[s]);
        trace.write_buffer(s, 2, image_buf[s]);
    }

    std::vector<rtas::blas_handle> handles(mesh_count);
    std::vector<frame_record> records(frames + 1);
    std::vector<expected_feedback> expectations; // device frames whose feedback has not come back yet
    std::vector<pixel> device_image;             // the newest completed device frame's image
    std::uint32_t device_image_pair = ~0u;
    std::vector<pixel> last_cpu_image;
    int failures = 0;
    std::uint32_t pairs_compared = 0, pairs_all_ready = 0, feedback_checked = 0, feedback_with_not_ready = 0;
    std::uint32_t feedback_with_stale = 0;
    auto failure = [&](const std::string& what) {
        std::fprintf(stderr, "gpu_culling: %s\n", what.c_str());
        ++failures;
    };

    // Frame f's results, once its fence has been waited on.
    auto collect = [&](std::uint64_t f) {
        const frame_record& r = records[f];
        const auto slot = static_cast<std::uint32_t>(f % ctx.frames_in_flight);
        const auto* px = static_cast<const pixel*>(image_buf[slot].mapped);
        std::vector<pixel> img(px, px + std::size_t{width} * height);
        if (r.device) {
            const std::uint32_t gpu_visible = *static_cast<const std::uint32_t*>(counter_buf[slot].mapped);
            if (gpu_visible != r.visible)
                failure("frame " + std::to_string(f) + ": the GPU kept " + std::to_string(gpu_visible) +
                        " placements, the CPU cull " + std::to_string(r.visible));
            device_image = std::move(img);
            device_image_pair = r.pair;
            return;
        }
        if (device_image_pair != r.pair) {
            failure("frame " + std::to_string(f) + ": no device image of pair " + std::to_string(r.pair));
            return;
        }
        std::uint32_t hits = 0, differ = 0;
        float max_dt = 0;
        for (std::size_t i = 0; i < img.size(); ++i) {
            const pixel a = device_image[i], b = img[i];
            const bool hit = a.id != ~0u;
            hits += hit;
            const float dt = hit && b.id == a.id ? std::fabs(a.t - b.t) : 0.0f;
            max_dt = std::max(max_dt, dt);
            if (a.id != b.id || dt > 1e-5f) ++differ;
        }
        std::printf("  pair %2u (frames %llu, %llu): %u of %zu pixels hit, %u differ, max |dt| %.3g%s\n", r.pair,
                    static_cast<unsigned long long>(f - 1), static_cast<unsigned long long>(f), hits, img.size(), differ,
                    static_cast<double>(max_dt), r.all_ready ? ", every mesh built" : "");
        if (differ) failure("pair " + std::to_string(r.pair) + ": " + std::to_string(differ) + " pixels differ");
        ++pairs_compared;
        pairs_all_ready += r.all_ready;
        last_cpu_image = std::move(img);
    };

    // The newest completed device frame's feedback against what the host expected of it.
    auto check_feedback = [&] {
        const auto& fb = rt.device_feedback();
        auto it = std::find_if(expectations.begin(), expectations.end(),
                               [&](const expected_feedback& e) { return e.frame == fb.frame; });
        if (it == expectations.end()) return;
        std::vector<rtas::blas_handle> got(fb.requested.begin(), fb.requested.end());
        std::sort(got.begin(), got.end(), [](auto a, auto b) { return a.index < b.index; });
        std::printf("  feedback of frame %llu: not_ready %u, stale %u, failed %u, %zu mesh(es) requested%s\n",
                    static_cast<unsigned long long>(fb.frame), fb.not_ready, fb.stale, fb.failed, got.size(),
                    fb.overflowed ? " (list overflowed)" : "");
        const bool same_requests = got.size() == it->requested.size() &&
                                   std::equal(got.begin(), got.end(), it->requested.begin(), [](auto a, auto b) {
                                       return a.index == b.index && a.generation == b.generation;
                                   });
        if (fb.not_ready != it->not_ready || fb.stale != it->stale || fb.failed != 0 || fb.overflowed || !same_requests)
            failure("frame " + std::to_string(fb.frame) + "'s feedback: expected not_ready " +
                    std::to_string(it->not_ready) + ", stale " + std::to_string(it->stale) + ", " +
                    std::to_string(it->requested.size()) + " requests, failed 0");
        ++feedback_checked;
        feedback_with_not_ready += it->not_ready > 0;
        feedback_with_stale += it->stale > 0;
        expectations.erase(expectations.begin(), it + 1); // older ones were superseded before they were read
    };

    DrawList draw;
    for (std::uint64_t f = 1; f <= frames; ++f) {
        VkCommandBuffer cmd = ctx.begin_frame(f); // waits for frame f - 2
        if (f > ctx.frames_in_flight) collect(f - ctx.frames_in_flight);
        example::must(rt.begin_frame(f, ctx.completed_before(f)));
        check_feedback();
        const auto slot = static_cast<std::uint32_t>(f % ctx.frames_in_flight);
        frame_record& rec = records[f];
        rec.device = f % 2 == 1;
        rec.pair = static_cast<std::uint32_t>((f + 1) / 2);
        const view v = make_view(rec.pair, width, height);

        // The CPU cull, both paths' (the device path's for the expectations and the count check).
        std::vector<std::uint32_t> visible;
        for (std::uint32_t i = 0; i < placement_count; ++i)
            if (in_frustum(v, sc.placements[i].sphere)) visible.push_back(i);
        rec.visible = static_cast<std::uint32_t>(visible.size());

        if (rec.device) {
            // Every mesh is requested ahead (priority 0): a miss queues its build; the handle stays valid for the
            // mesh's cache entry. The shader's requests raise the meshes it found not ready to visible priority.
            const bool removing = rec.pair == remove_pair;
            if (removing) rt.remove(sc.meshes[removed_mesh]); // its BLAS is destroyed once this frame has completed
            for (std::uint32_t k = 0; k < mesh_count; ++k)
                if (!(removing && k == removed_mesh)) handles[k] = example::must(rt.request(sc.meshes[k])).handle;
            const auto pumped = rt.pump(cmd);
            if (pumped.first_error) example::fail(pumped.first_error->message);
            // What the table says this frame: built meshes are ready, the rest pending.
            std::vector<bool> ready(mesh_count);
            rec.all_ready = true;
            std::vector<bool> stale(mesh_count);
            for (std::uint32_t k = 0; k < mesh_count; ++k) {
                const auto* e = rt.cache().get(handles[k]); // null: the handle is stale
                stale[k] = e == nullptr;
                ready[k] = e != nullptr && rtas::is_ready(e->state);
                rec.all_ready = rec.all_ready && ready[k];
            }
            expected_feedback ex;
            ex.frame = f;
            std::vector<bool> wanted(mesh_count);
            for (std::uint32_t i : visible) {
                const std::uint32_t k = sc.placements[i].mesh;
                if (stale[k]) ++ex.stale;
                else if (!ready[k]) ++ex.not_ready, wanted[k] = true;
            }
            for (std::uint32_t k = 0; k < mesh_count; ++k)
                if (wanted[k]) ex.requested.push_back(handles[k]);
            std::sort(ex.requested.begin(), ex.requested.end(), [](auto a, auto b) { return a.index < b.index; });
            expectations.push_back(std::move(ex));

            // The engine's culling pass: planes and handles for this frame, the counter cleared (host writes
            // before the submit are visible to it), then cull + tail, then the TLAS from the written records.
            auto* fp = static_cast<unsigned char*>(frame_buf[slot].mapped);
            std::memcpy(fp, v.planes, sizeof v.planes);
            for (std::uint32_t k = 0; k < mesh_count; ++k) {
                const std::uint32_t h[2] = {handles[k].index, handles[k].generation};
                std::memcpy(fp + sizeof v.planes + 8 * k, h, 8);
            }
            *static_cast<std::uint32_t*>(counter_buf[slot].mapped) = 0;
            cull_push push{.view = example::must(rt.record_blas_table(cmd)),
                           .instances = example::must(rt.device_instance_buffer(placement_count)).address,
                           .count = placement_count,
                           .phase = 0};
            const std::uint32_t groups = (placement_count + 63) / 64;
            cull.dispatch(cmd, slot, &push, sizeof push, groups);
            rtas_support::memory_barrier(ctx, cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                                         VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                                         VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_SHADER_WRITE_BIT);
            push.phase = 1;
            cull.dispatch(cmd, slot, &push, sizeof push, groups);
            const auto built = example::must(rt.build_tlas_device(cmd, {.count = placement_count}));
            std::printf("frame %2llu device: %u of %u placements in view, %u BLAS built, TLAS %s\n",
                        static_cast<unsigned long long>(f), rec.visible, placement_count, pumped.built,
                        built.updated ? "update" : "build");
        } else {
            // The CPU draw-list path: the same cull's survivors as the draw list; no pump, so the BLAS set is the
            // device frame's (a mesh not built yet is skipped here as it was unhittable there).
            draw.objects.clear();
            for (std::uint32_t i : visible) {
                const placement& p = sc.placements[i];
                Object o{&sc.meshes[p.mesh], rtas::identity_transform, p.id};
                std::memcpy(o.transform.m, p.rows, sizeof p.rows);
                draw.objects.push_back(o);
            }
            const auto built = example::must(rt.build_tlas(cmd, draw));
            rec.all_ready = records[f - 1].all_ready;
            std::printf("frame %2llu cpu:    %zu instances (%zu not ready), TLAS %s\n", static_cast<unsigned long long>(f),
                        built.pack.written, built.pack.skipped_not_ready, built.updated ? "update" : "build");
        }
        example::must(rt.write_descriptor(trace.sets[slot], 1));
        trace.dispatch(cmd, slot, &v.cam, sizeof v.cam, (width + 7) / 8, (height + 7) / 8);
        ctx.compute_to_host_barrier(cmd);
        ctx.end_frame(f);
    }
    ctx.wait_idle();
    for (std::uint64_t f = frames - ctx.frames_in_flight + 1; f <= frames; ++f) collect(f);

    if (out_dir != nullptr && device_image_pair != ~0u && !last_cpu_image.empty()) {
        write_ppm(std::string(out_dir) + "/gpu_culling_device.ppm", device_image, width, height, sc.placements);
        write_ppm(std::string(out_dir) + "/gpu_culling_cpu.ppm", last_cpu_image, width, height, sc.placements);
    }
    if (feedback_with_not_ready == 0) failure("no checked feedback had a mesh not ready (too few frames?)");
    if (pairs_all_ready == 0) failure("no pair had every mesh built (too few frames?)");
    if (frames >= 2 * remove_pair + 2 * ctx.frames_in_flight && feedback_with_stale == 0)
        failure("the frame that removed a mesh reported no stale handle");

    rt.shutdown();
    cull.destroy();
    trace.destroy();
    for (auto* v : {&frame_buf, &counter_buf, &image_buf})
        for (auto& b : *v) ctx.destroy(b);
    ctx.destroy(placements_buf);
    sc.destroy(ctx);
    std::printf("gpu_culling: %u pairs compared (%u with every mesh built), %u device frames' feedback checked (%u "
                "with meshes not ready, %u with a stale handle)\n",
                pairs_compared, pairs_all_ready, feedback_checked, feedback_with_not_ready, feedback_with_stale);
    if (failures == 0) std::printf("gpu_culling: the device path's images match the CPU path's\n");
    const int rc = ctx.finish();
    return failures ? 1 : rc;
}
