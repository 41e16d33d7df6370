// The streaming-shadows demo's scene, shared by examples/streaming_shadows.cpp and tests/gpu/test_demo_shadows.cpp:
// a ground plane and `mesh_count` boxes, pillars and spheres (several surfaces each) from a fixed seed, placed on a
// jittered grid; the camera and the sun; the cascade fit of the shadow maps; and what render.comp writes per pixel
// into its shadow-mask buffer (shadow_sample), with the per-cascade comparison of the three shadow modes.
//
// Everything here is CPU-side and deterministic: the same arguments give the same scene, matrices and bits.
// demo_scene (at the end) uploads the scene the way a seed-shaped engine holds it: one vertex + index buffer pair
// per "file" of meshes_per_file meshes, MeshAssets owned by shared_ptr, and the renderer's surface table.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <glm/glm.hpp>
#include <glm/gtc/matrix_transform.hpp>

#include <rtas_support/vk_support.hpp>

#include "../engine_adapter/seed_engine_adapter.hpp"
#include "vk_check.hpp"

namespace example {

// ---- the view -------------------------------------------------------------------------------------------------
inline const glm::vec3 sun_direction = glm::normalize(glm::vec3(-0.75f, 0.22f, -0.5f)); // towards the sun, low
inline const glm::vec3 eye{0.0f, 19.0f, 37.0f}, target{0.0f, 0.0f, 1.0f};
inline constexpr float tan_half_fov = 0.42f; // about 45 degrees vertically
inline constexpr std::uint32_t cascade_count = 4;
// Cascade far distances along the view ray (render.comp picks the cascade by the primary hit's t); the last is
// also how far the ray-query modes trace towards the sun.
inline const glm::vec4 cascade_splits{36.0f, 46.0f, 60.0f, 150.0f};

// The primary ray through pixel (x, y)'s centre of a width x height image, as render.comp computes it.
inline glm::vec3 camera_ray(float x, float y, int width, int height) {
    const glm::vec3 fwd = glm::normalize(target - eye);
    const glm::vec3 right = glm::normalize(glm::cross(fwd, glm::vec3(0, 1, 0)));
    const glm::vec3 up = glm::cross(right, fwd);
    const float u = (x + 0.5f) / static_cast<float>(width) * 2.0f - 1.0f;
    const float v = (y + 0.5f) / static_cast<float>(height) * 2.0f - 1.0f;
    const float aspect = static_cast<float>(width) / static_cast<float>(height);
    return glm::normalize(fwd + right * u * aspect * tan_half_fov - up * v * tan_half_fov);
}

// ---- the scene's meshes ---------------------------------------------------------------------------------------

// A tiny deterministic generator (the same scene every run).
struct rng {
    std::uint64_t s = 0x9E3779B97F4A7C15ull;
    float next() { // [0, 1)
        s = s * 6364136223846793005ull + 1442695040888963407ull;
        return static_cast<float>(s >> 40) / static_cast<float>(1u << 24);
    }
    float range(float a, float b) { return a + (b - a) * next(); }
};

// CPU-side geometry of one mesh: 64-byte vertices, u32 indices, surfaces with their albedo.
struct mesh_data {
    std::vector<seed::Vertex> vertices;
    std::vector<std::uint32_t> indices;
    std::vector<seed::GeoSurface> surfaces;
    std::vector<glm::vec3> albedo;
    bool checker = false;

    void begin_surface(glm::vec3 color) {
        surfaces.push_back({static_cast<std::uint32_t>(indices.size()), 0, seed::MaterialPass::MainColor});
        albedo.push_back(color);
    }
    void end_surface() { surfaces.back().count = static_cast<std::uint32_t>(indices.size()) - surfaces.back().startIndex; }
    std::uint32_t vertex(glm::vec3 p, glm::vec3 n) {
        vertices.push_back({p, 0.0f, n, 0.0f, glm::vec4(1.0f), glm::vec4(0.0f)});
        return static_cast<std::uint32_t>(vertices.size() - 1);
    }
    void quad(glm::vec3 a, glm::vec3 b, glm::vec3 c, glm::vec3 d) { // flat, counter-clockwise
        const glm::vec3 n = glm::normalize(glm::cross(b - a, c - a));
        const std::uint32_t i = vertex(a, n), j = vertex(b, n), k = vertex(c, n), l = vertex(d, n);
        indices.insert(indices.end(), {i, j, k, i, k, l});
    }
    // An axis-aligned box from lo to hi: the sides, then optionally top and bottom as their own calls.
    void box_sides(glm::vec3 lo, glm::vec3 hi) {
        quad({lo.x, lo.y, hi.z}, {hi.x, lo.y, hi.z}, {hi.x, hi.y, hi.z}, {lo.x, hi.y, hi.z});
        quad({hi.x, lo.y, lo.z}, {lo.x, lo.y, lo.z}, {lo.x, hi.y, lo.z}, {hi.x, hi.y, lo.z});
        quad({hi.x, lo.y, hi.z}, {hi.x, lo.y, lo.z}, {hi.x, hi.y, lo.z}, {hi.x, hi.y, hi.z});
        quad({lo.x, lo.y, lo.z}, {lo.x, lo.y, hi.z}, {lo.x, hi.y, hi.z}, {lo.x, hi.y, lo.z});
    }
    void box_top(glm::vec3 lo, glm::vec3 hi) { quad({lo.x, hi.y, hi.z}, {hi.x, hi.y, hi.z}, {hi.x, hi.y, lo.z}, {lo.x, hi.y, lo.z}); }
    void box_bottom(glm::vec3 lo, glm::vec3 hi) { quad({lo.x, lo.y, lo.z}, {hi.x, lo.y, lo.z}, {hi.x, lo.y, hi.z}, {lo.x, lo.y, hi.z}); }
};

inline mesh_data make_ground(float half) {
    mesh_data m;
    m.checker = true;
    m.begin_surface({0.62f, 0.6f, 0.55f});
    m.quad({-half, 0, half}, {half, 0, half}, {half, 0, -half}, {-half, 0, -half});
    m.end_surface();
    return m;
}

// Box: sides, top, bottom (3 surfaces).
inline mesh_data make_box(rng& r) {
    mesh_data m;
    const glm::vec3 h{r.range(0.3f, 0.7f), r.range(0.3f, 0.9f), r.range(0.3f, 0.7f)};
    const glm::vec3 lo{-h.x, 0.0f, -h.z}, hi{h.x, 2.0f * h.y, h.z};
    const glm::vec3 c{r.range(0.55f, 0.85f), r.range(0.25f, 0.45f), r.range(0.15f, 0.3f)};
    m.begin_surface(c), m.box_sides(lo, hi), m.end_surface();
    m.begin_surface(c * 1.15f), m.box_top(lo, hi), m.end_surface();
    m.begin_surface(c * 0.5f), m.box_bottom(lo, hi), m.end_surface();
    return m;
}

// Pillar: a base slab, an octagonal shaft (smooth normals), a capital slab (3 surfaces).
inline mesh_data make_pillar(rng& r) {
    mesh_data m;
    const float height = r.range(1.2f, 2.2f), radius = r.range(0.18f, 0.3f), slab = radius * 1.6f;
    const glm::vec3 stone{0.78f, 0.76f, 0.72f};
    m.begin_surface(stone * 0.85f);
    m.box_sides({-slab, 0, -slab}, {slab, 0.2f, slab}), m.box_top({-slab, 0, -slab}, {slab, 0.2f, slab});
    m.end_surface();
    m.begin_surface(stone);
    constexpr int sides = 8;
    const std::uint32_t first = static_cast<std::uint32_t>(m.vertices.size());
    for (int i = 0; i <= sides; ++i) {
        const float a = 6.2831853f * static_cast<float>(i) / sides;
        const glm::vec3 n{std::cos(a), 0.0f, std::sin(a)};
        m.vertex(n * radius + glm::vec3(0, 0.2f, 0), n);
        m.vertex(n * radius + glm::vec3(0, height - 0.2f, 0), n);
    }
    for (std::uint32_t i = 0; i < sides; ++i) {
        const std::uint32_t a = first + 2 * i, b = a + 1, c = a + 2, d = a + 3;
        m.indices.insert(m.indices.end(), {a, c, d, a, d, b});
    }
    m.end_surface();
    m.begin_surface(stone * 0.9f);
    m.box_sides({-slab, height - 0.2f, -slab}, {slab, height, slab});
    m.box_top({-slab, height - 0.2f, -slab}, {slab, height, slab});
    m.end_surface();
    return m;
}

// Sphere resting on the ground: upper and lower hemispheres as two surfaces (smooth normals).
inline mesh_data make_sphere(rng& r) {
    mesh_data m;
    const float radius = r.range(0.35f, 0.65f);
    const int seg = 12 + static_cast<int>(r.next() * 6.0f), rings = 10;
    const glm::vec3 c{r.range(0.15f, 0.3f), r.range(0.35f, 0.6f), r.range(0.6f, 0.85f)};
    std::vector<std::uint32_t> grid;
    for (int y = 0; y <= rings; ++y)
        for (int x = 0; x <= seg; ++x) {
            const float th = 3.1415927f * static_cast<float>(y) / rings, ph = 6.2831853f * static_cast<float>(x) / static_cast<float>(seg);
            const glm::vec3 n{std::sin(th) * std::cos(ph), std::cos(th), std::sin(th) * std::sin(ph)};
            grid.push_back(m.vertex(n * radius + glm::vec3(0, radius, 0), n));
        }
    auto at = [&](int x, int y) { return grid[static_cast<std::size_t>(y * (seg + 1) + x)]; };
    for (int half = 0; half < 2; ++half) {
        m.begin_surface(half == 0 ? c : c * 0.7f);
        for (int y = half * rings / 2; y < (half + 1) * rings / 2; ++y)
            for (int x = 0; x < seg; ++x) {
                const std::uint32_t a = at(x, y), b = at(x + 1, y), cc = at(x + 1, y + 1), d = at(x, y + 1);
                if (y != 0) m.indices.insert(m.indices.end(), {a, b, cc});
                if (y != rings - 1) m.indices.insert(m.indices.end(), {a, cc, d});
            }
        m.end_surface();
    }
    return m;
}

// The whole scene on the CPU: mesh 0 is the ground, meshes 1..mesh_count the props, each with its placement;
// lo/hi bound every placed vertex (the shadow maps' depth range covers it, so every caster is in the map).
struct scene_geometry {
    std::vector<mesh_data> meshes;
    std::vector<glm::mat4> placement;
    std::uint32_t grid_side = 0; // props per row of the grid
    glm::vec3 lo{std::numeric_limits<float>::max()}, hi{-std::numeric_limits<float>::max()};
};

inline scene_geometry make_scene_geometry(std::uint32_t mesh_count) {
    scene_geometry g;
    rng r;
    g.meshes.push_back(make_ground(40.0f));
    for (std::uint32_t i = 0; i < mesh_count; ++i)
        g.meshes.push_back(i % 3 == 0 ? make_box(r) : i % 3 == 1 ? make_pillar(r) : make_sphere(r));
    // Placements: the ground at the origin, props on a jittered grid with a random turn and scale.
    g.placement.assign(g.meshes.size(), glm::mat4(1.0f));
    g.grid_side = static_cast<std::uint32_t>(std::ceil(std::sqrt(static_cast<double>(mesh_count))));
    const float spacing = 2.4f, origin = -0.5f * spacing * static_cast<float>(g.grid_side - 1);
    for (std::uint32_t i = 0; i < mesh_count; ++i) {
        const float x = origin + spacing * static_cast<float>(i % g.grid_side) + r.range(-0.5f, 0.5f);
        const float z = origin + spacing * static_cast<float>(i / g.grid_side) + r.range(-0.5f, 0.5f);
        glm::mat4 t = glm::translate(glm::mat4(1.0f), {x, 0.0f, z});
        t = glm::rotate(t, r.range(0.0f, 6.2831853f), {0.0f, 1.0f, 0.0f});
        g.placement[i + 1] = glm::scale(t, glm::vec3(r.range(0.8f, 1.25f)));
    }
    for (std::size_t m = 0; m < g.meshes.size(); ++m)
        for (const seed::Vertex& v : g.meshes[m].vertices) {
            const glm::vec3 p = glm::vec3(g.placement[m] * glm::vec4(v.position, 1.0f));
            g.lo = glm::min(g.lo, p), g.hi = glm::max(g.hi, p);
        }
    return g;
}

// ---- cascaded shadow maps: the fit ----------------------------------------------------------------------------

// One cascade as csm.comp and render.comp read it (std430, 80 bytes). view_proj maps world space to the map:
// x, y in [-1, 1] across the map, z in [0, 1] from the sun side of the scene's bounds to the far side.
struct cascade_gpu {
    glm::mat4 view_proj;
    float texel_world;  // one map texel, in world units
    float depth_range;  // world units per unit of map depth
    float map_size;     // texels per side
    float pad;
};
static_assert(sizeof(cascade_gpu) == 80);

// Fits cascade i to the part of the view frustum whose ray distance lies in [split[i-1], split[i]] (from where the
// frustum first enters the scene's bounds, for cascade 0): an orthographic box along the sun, square in light space
// around the slice (a 9x9 fan of frustum rays sampled at both distances, so the far cap's bulge is inside) clipped
// to the scene's bounds, grown by `border_texels` for the PCF kernel. Its depth range spans the scene's bounds, so
// casters outside the slice but between it and the sun are in the map.
inline std::array<cascade_gpu, cascade_count> fit_cascades(const scene_geometry& g, int width, int height,
                                                           std::uint32_t map_size, float border_texels = 2.0f) {
    const glm::vec3 l = sun_direction;
    const glm::vec3 centre = 0.5f * (g.lo + g.hi);
    const float radius = glm::length(g.hi - g.lo) * 0.5f;
    const glm::mat4 view = glm::lookAt(centre + l * radius, centre, glm::vec3(0, 1, 0)); // looks down -l
    // Where the frustum enters the scene's bounds (slab test of the same fan of rays): cascade 0 starts there.
    constexpr int fan = 9;
    float enter = std::numeric_limits<float>::max();
    auto fan_ray = [&](int i, int j) {
        return camera_ray(static_cast<float>(i) / (fan - 1) * static_cast<float>(width) - 0.5f,
                          static_cast<float>(j) / (fan - 1) * static_cast<float>(height) - 0.5f, width, height);
    };
    for (int j = 0; j < fan; ++j)
        for (int i = 0; i < fan; ++i) {
            const glm::vec3 d = fan_ray(i, j);
            float t0 = 0.0f, t1 = std::numeric_limits<float>::max();
            for (int a = 0; a < 3; ++a) {
                const float inv = 1.0f / d[a];
                float ta = (g.lo[a] - eye[a]) * inv, tb = (g.hi[a] - eye[a]) * inv;
                if (ta > tb) std::swap(ta, tb);
                t0 = std::max(t0, ta), t1 = std::min(t1, tb);
            }
            if (t0 <= t1) enter = std::min(enter, t0);
        }
    if (enter == std::numeric_limits<float>::max()) enter = 0.0f;

    std::array<cascade_gpu, cascade_count> out{};
    // The scene's bounds in light space: the depth range, and the most a cascade needs to cover across.
    float zmin = std::numeric_limits<float>::max(), zmax = -zmin;
    glm::vec2 scene_lo{std::numeric_limits<float>::max()}, scene_hi{-std::numeric_limits<float>::max()};
    for (int c = 0; c < 8; ++c) {
        const glm::vec3 p{(c & 1) ? g.hi.x : g.lo.x, (c & 2) ? g.hi.y : g.lo.y, (c & 4) ? g.hi.z : g.lo.z};
        const glm::vec3 q = glm::vec3(view * glm::vec4(p, 1.0f));
        zmin = std::min(zmin, -q.z), zmax = std::max(zmax, -q.z);
        scene_lo = glm::min(scene_lo, glm::vec2(q)), scene_hi = glm::max(scene_hi, glm::vec2(q));
    }
    zmin -= 0.5f, zmax += 0.5f;
    for (std::uint32_t k = 0; k < cascade_count; ++k) {
        const float near_t = k == 0 ? enter : cascade_splits[static_cast<int>(k) - 1];
        const float far_t = cascade_splits[static_cast<int>(k)];
        glm::vec2 lo{std::numeric_limits<float>::max()}, hi{-std::numeric_limits<float>::max()};
        for (int j = 0; j < fan; ++j)
            for (int i = 0; i < fan; ++i)
                for (float t : {near_t, far_t}) {
                    const glm::vec2 q = glm::vec2(view * glm::vec4(eye + fan_ray(i, j) * t, 1.0f));
                    lo = glm::min(lo, q), hi = glm::max(hi, q);
                }
        // Nothing to shadow outside the scene: a slice reaching past it (the far cascade) fits to the scene.
        lo = glm::max(lo, scene_lo), hi = glm::min(hi, scene_hi);
        const glm::vec2 mid = 0.5f * (lo + hi);
        float half = 0.5f * std::max(hi.x - lo.x, hi.y - lo.y);
        half *= static_cast<float>(map_size) / (static_cast<float>(map_size) - 2.0f * border_texels);
        const glm::mat4 proj = glm::orthoRH_ZO(mid.x - half, mid.x + half, mid.y - half, mid.y + half, zmin, zmax);
        out[k] = {proj * view, 2.0f * half / static_cast<float>(map_size), zmax - zmin, static_cast<float>(map_size), 0.0f};
    }
    return out;
}

// ---- what render.comp writes per pixel and mode: the shadow mask ----------------------------------------------

// The shadow-mask word (render.comp's Masks, one uint per pixel per mode): the bits render.comp packs.
inline constexpr std::uint32_t mask_visibility_bits = 0xFFu;  // visibility * 255, rounded (1 lit, 0 shadowed)
inline constexpr std::uint32_t mask_cascade_shift = 8;        // 2 bits: the cascade of the primary hit
inline constexpr std::uint32_t mask_surface_bit = 1u << 10;   // the primary ray hit something (else: sky)
inline constexpr std::uint32_t mask_facing_bit = 1u << 11;    // N.L > 0: the sun can light it
inline constexpr std::uint32_t mask_grazing_bit = 1u << 12;   // N.L < RTAS_HYBRID_NDOTL_THRESHOLD
inline constexpr std::uint32_t mask_assisted_bit = 1u << 13;  // the cascade's bit is set in the hybrid mask

struct shadow_sample {
    bool surface, facing, grazing, assisted;
    std::uint32_t cascade;
    std::uint32_t visibility; // 0..255
    bool shadowed() const { return visibility < 128; }
};

inline shadow_sample decode_mask(std::uint32_t w) {
    return {(w & mask_surface_bit) != 0, (w & mask_facing_bit) != 0, (w & mask_grazing_bit) != 0,
            (w & mask_assisted_bit) != 0, (w >> mask_cascade_shift) & 3u, w & mask_visibility_bits};
}

// How the three modes' masks differ, per cascade, over the pixels where shadows show: a surface facing the sun.
// A pixel is shadowed where its visibility is below one half.
struct mode_comparison {
    struct cascade_row {
        std::size_t pixels = 0;             // sun-facing surface pixels in this cascade
        std::size_t map_vs_ray = 0;         // mode 0 and mode 2 disagree
        std::size_t map_lit_ray_dark = 0;   //   of which the map is lit where the ray is occluded (leaks, peter-panning)
        std::size_t hybrid_vs_ray = 0;      // mode 1 and mode 2 disagree
        std::size_t traced = 0;             // mode 1 traced a ray here (assisted cascade, grazing angle)
    };
    std::array<cascade_row, cascade_count> cascades{};
};

// masks: three images of `pixels` words each, mode 0, 1, 2 one after another.
inline mode_comparison compare_modes(const std::uint32_t* masks, std::size_t pixels) {
    mode_comparison c;
    for (std::size_t i = 0; i < pixels; ++i) {
        const shadow_sample m0 = decode_mask(masks[i]), m1 = decode_mask(masks[pixels + i]),
                            m2 = decode_mask(masks[2 * pixels + i]);
        if (!m2.surface || !m2.facing) continue;
        auto& row = c.cascades[m2.cascade];
        ++row.pixels;
        if (m0.shadowed() != m2.shadowed()) ++row.map_vs_ray, row.map_lit_ray_dark += m2.shadowed() ? 1 : 0;
        if (m1.shadowed() != m2.shadowed()) ++row.hybrid_vs_ray;
        if (m1.assisted && m1.grazing) ++row.traced;
    }
    return c;
}

// ---- the scene on the GPU, as a seed-shaped engine holds it ---------------------------------------------------

inline constexpr std::uint32_t meshes_per_file = 25; // meshes that share one vertex + index buffer (one "glTF file")

// The renderer's surface record (render.comp's Surface, std430: 48 bytes).
struct surface_record {
    std::uint64_t vertex_address;
    std::uint64_t index_address;
    std::uint32_t vertex_stride;
    std::uint32_t normal_offset; // floats
    std::uint32_t checker;
    std::uint32_t pad;
    float albedo[4];
};
static_assert(sizeof(surface_record) == 48);

// One "file": the meshes that share a vertex and an index buffer.
struct mesh_file {
    seed::AllocatedBuffer vertices, indices;
    std::uint64_t retired_frame = 0; // set when the engine drops the file; buffers destroyed once that completes
};

// The scene's meshes in host-visible buffers (file 0 holds the ground alone; meshes 1.. fill files of
// meshes_per_file), their MeshAssets (assetId = mesh + 1, the loader's stable id) and one surface_record per
// surface. Destroy with destroy_file() per file (or destroy()) once no frame in flight reads the buffers.
struct demo_scene {
    scene_geometry geometry;
    std::vector<mesh_file> files;
    std::vector<std::shared_ptr<seed::MeshAsset>> meshes; // reset by the engine when it removes a mesh
    std::vector<surface_record> records;
    std::uint64_t triangles = 0;

    static std::size_t file_of(std::size_t mesh) { return mesh == 0 ? 0 : 1 + (mesh - 1) / meshes_per_file; }

    demo_scene(const rtas_support::device_context& dev, std::uint32_t mesh_count)
        : geometry(make_scene_geometry(mesh_count)) {
        const auto& data = geometry.meshes;
        files.resize(file_of(data.size() - 1) + 1);
        meshes.resize(data.size());
        const VkBufferUsageFlags usage =
            VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
        auto make = [&](VkDeviceSize size) {
            auto b = rtas_support::make_buffer(dev, size, usage, rtas_support::memory_kind::host_visible);
            if (!b) fail(b.error().message);
            return *b;
        };
        for (std::size_t f = 0, m = 0; f < files.size(); ++f) {
            std::size_t vbytes = 0, ibytes = 0, end = m;
            for (; end < data.size() && file_of(end) == f; ++end)
                vbytes += data[end].vertices.size() * sizeof(seed::Vertex), ibytes += data[end].indices.size() * 4;
            const rtas_support::buffer vb = make(vbytes), ib = make(ibytes);
            files[f].vertices = {vb.handle, vb.memory, vb.mapped, vb.size};
            files[f].indices = {ib.handle, ib.memory, ib.mapped, ib.size};
            for (std::size_t vo = 0, io = 0; m < end; ++m) {
                const mesh_data& d = data[m];
                std::memcpy(static_cast<char*>(vb.mapped) + vo, d.vertices.data(), d.vertices.size() * sizeof(seed::Vertex));
                std::memcpy(static_cast<char*>(ib.mapped) + io, d.indices.data(), d.indices.size() * 4);
                auto mesh = std::make_shared<seed::MeshAsset>();
                mesh->name = m == 0 ? "ground" : "prop" + std::to_string(m);
                mesh->surfaces = d.surfaces;
                mesh->meshBuffers = {files[f].indices, files[f].vertices, vb.address + vo, ib.address + io};
                mesh->vertexCount = static_cast<std::uint32_t>(d.vertices.size());
                mesh->surfaceRecordBase = static_cast<std::uint32_t>(records.size());
                mesh->assetId = m + 1; // the loader's stable id (never reused), the adapter's cache key
                for (std::size_t s = 0; s < d.surfaces.size(); ++s) {
                    const glm::vec3 a = d.albedo[s];
                    records.push_back({mesh->meshBuffers.vertexBufferAddress,
                                       mesh->meshBuffers.indexBufferAddress + d.surfaces[s].startIndex * 4ull,
                                       sizeof(seed::Vertex), m == 0 ? 0u : 4u, d.checker ? 1u : 0u, 0u,
                                       {a.x, a.y, a.z, 1.0f}});
                }
                triangles += d.indices.size() / 3;
                meshes[m] = std::move(mesh);
                vo += d.vertices.size() * sizeof(seed::Vertex);
                io += d.indices.size() * 4;
            }
        }
    }
    demo_scene(const demo_scene&) = delete; // MeshAssets point into files
    demo_scene& operator=(const demo_scene&) = delete;

    void destroy_file(const rtas_support::device_context& dev, mesh_file& file) {
        for (auto* b : {&file.vertices, &file.indices}) {
            rtas_support::buffer eb{b->buffer, b->memory, 0, b->mapped, b->size};
            rtas_support::destroy(dev, eb);
            *b = {};
        }
    }
    void destroy(const rtas_support::device_context& dev) {
        for (auto& f : files) destroy_file(dev, f);
    }
};

} // namespace example
