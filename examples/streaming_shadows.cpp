// streaming_shadows: the seed's use case, end to end. An engine shaped like the seed (seed_engine_adapter.hpp:
// MeshAsset with GeoSurfaces, one RenderObject per surface, glm transforms) draws a ground plane and a few hundred
// boxes, pillars and spheres (several surfaces each) from the first frame. Their BLAS stream in under the manager's
// per-frame budget (16 builds, 4096 triangles) while two frames are in flight; every frame the TLAS is packed from
// the draw context (N-surface meshes become one instance each) and render.comp traces a primary ray per pixel and
// the sun's shadow with shaders/rtas/shadows.glsl. Late in the run the engine removes a few meshes with remove()
// and a whole "file" of meshes that share buffers with remove_by_buffer(); their BLAS and, later, the engine's
// buffers are destroyed only after the frames that used them completed. Writes PNGs: streaming in progress, just
// before the removal, and the final frame in the three shadow modes (2 ray query only, 1 hybrid, 0 maps only; this
// demo has no shadow maps, so "maps" say lit: mode 0 shows no sun shadow, hybrid shows only the traced cascades).
//
//   rtas_streaming_shadows [--out DIR] [--frames N] [--width W] [--height H] [--meshes N] [--no-validation]
//
// Exits non-zero on a validation message or when the scene does not end as expected (every surviving mesh one
// instance, none not ready, the removed ones gone and destroyed).
#include "common/example_context.hpp"
#include "common/compute_pass.hpp"
#include "engine_adapter/seed_engine_adapter.hpp"

#include <rtas/vulkan/manager.hpp>

#include <glm/gtc/matrix_transform.hpp>

#define STB_IMAGE_WRITE_IMPLEMENTATION
#if defined(__GNUC__)
#  pragma GCC diagnostic push
#  pragma GCC diagnostic ignored "-Wconversion"
#  pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#endif
#include <stb_image_write.h>
#if defined(__GNUC__)
#  pragma GCC diagnostic pop
#endif

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "rtas_streaming_shadows_shaders.hpp"

namespace {

// ---- knobs ----------------------------------------------------------------------------------------------------
constexpr std::uint32_t meshes_per_file = 25;  // meshes that share one vertex + index buffer (one "glTF file")
constexpr std::uint32_t removed_singly = 4;    // meshes removed one by one with remove()
constexpr std::uint32_t frames_after_removal = 8;
const glm::vec3 sun_direction = glm::normalize(glm::vec3(-0.75f, 0.22f, -0.5f)); // towards the sun, low
const glm::vec3 eye{0.0f, 19.0f, 37.0f}, target{0.0f, 0.0f, 1.0f};
const glm::vec4 cascade_splits{36.0f, 46.0f, 60.0f, 150.0f}; // t along the view ray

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

struct push_constants {
    float eye_width[4];
    float target_height[4];
    float sun_mode[4];
    float splits[4];
};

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

mesh_data make_ground(float half) {
    mesh_data m;
    m.checker = true;
    m.begin_surface({0.62f, 0.6f, 0.55f});
    m.quad({-half, 0, half}, {half, 0, half}, {half, 0, -half}, {-half, 0, -half});
    m.end_surface();
    return m;
}

// Box: sides, top, bottom (3 surfaces).
mesh_data make_box(rng& r) {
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
mesh_data make_pillar(rng& r) {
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
mesh_data make_sphere(rng& r) {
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

// One "file": the meshes that share a vertex and an index buffer.
struct mesh_file {
    seed::AllocatedBuffer vertices, indices;
    std::uint64_t retired_frame = 0; // set when the engine drops the file; buffers destroyed once that completes
};

void write_png(const std::string& path, const void* rgba, int w, int h) {
    if (!stbi_write_png(path.c_str(), w, h, 4, rgba, w * 4)) example::fail("could not write " + path);
    std::printf("wrote %s\n", path.c_str());
}

} // namespace

int main(int argc, char** argv) {
    const std::string out = example::flag_value(argc, argv, "--out", ".");
    const auto frames = static_cast<std::uint64_t>(std::stoul(example::flag_value(argc, argv, "--frames", "36")));
    const int width = std::stoi(example::flag_value(argc, argv, "--width", "480"));
    const int height = std::stoi(example::flag_value(argc, argv, "--height", "270"));
    const auto mesh_count = static_cast<std::uint32_t>(std::stoul(example::flag_value(argc, argv, "--meshes", "300")));
    if (width <= 0 || height <= 0 || frames < 1 || mesh_count < meshes_per_file * 2)
        example::fail("bad arguments: need --width/--height > 0, --frames >= 1, --meshes >= 50");
    std::filesystem::create_directories(out);

    example::context ctx(argc, argv);

    // ---- the scene: CPU geometry, then one buffer pair per file, MeshAssets owned by shared_ptr ----------------
    rng r;
    std::vector<mesh_data> data;
    data.push_back(make_ground(40.0f));
    for (std::uint32_t i = 0; i < mesh_count; ++i)
        data.push_back(i % 3 == 0 ? make_box(r) : i % 3 == 1 ? make_pillar(r) : make_sphere(r));
    // File 0 holds the ground alone; meshes 1.. fill files of meshes_per_file.
    auto file_of = [](std::size_t m) { return m == 0 ? std::size_t{0} : 1 + (m - 1) / meshes_per_file; };
    std::vector<mesh_file> files(file_of(data.size() - 1) + 1);
    const VkBufferUsageFlags geometry =
        VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    std::vector<std::shared_ptr<seed::MeshAsset>> meshes(data.size());
    std::vector<surface_record> records;
    std::uint64_t scene_triangles = 0;
    for (std::size_t f = 0, m = 0; f < files.size(); ++f) {
        std::size_t vbytes = 0, ibytes = 0, end = m;
        for (; end < data.size() && file_of(end) == f; ++end)
            vbytes += data[end].vertices.size() * sizeof(seed::Vertex), ibytes += data[end].indices.size() * 4;
        example::buffer vb = ctx.make_buffer(vbytes, geometry, true), ib = ctx.make_buffer(ibytes, geometry, true);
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
            scene_triangles += d.indices.size() / 3;
            meshes[m] = std::move(mesh);
            vo += d.vertices.size() * sizeof(seed::Vertex);
            io += d.indices.size() * 4;
        }
    }
    // Placements: the ground at the origin, props on a jittered grid with a random turn and scale.
    std::vector<glm::mat4> placement(data.size(), glm::mat4(1.0f));
    const auto side = static_cast<std::uint32_t>(std::ceil(std::sqrt(static_cast<double>(mesh_count))));
    const float spacing = 2.4f, origin = -0.5f * spacing * static_cast<float>(side - 1);
    for (std::uint32_t i = 0; i < mesh_count; ++i) {
        const float x = origin + spacing * static_cast<float>(i % side) + r.range(-0.5f, 0.5f);
        const float z = origin + spacing * static_cast<float>(i / side) + r.range(-0.5f, 0.5f);
        glm::mat4 t = glm::translate(glm::mat4(1.0f), {x, 0.0f, z});
        t = glm::rotate(t, r.range(0.0f, 6.2831853f), {0.0f, 1.0f, 0.0f});
        placement[i + 1] = glm::scale(t, glm::vec3(r.range(0.8f, 1.25f)));
    }
    std::printf("scene: %zu meshes (%zu surfaces, %llu triangles) in %zu files\n", meshes.size(), records.size(),
                static_cast<unsigned long long>(scene_triangles), files.size());

    // ---- rtas ------------------------------------------------------------------------------------------------
    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.budget = {.max_builds = 16, .max_triangles = 4096, .max_bytes = 0};
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto created = rtas::vk::manager::create(ctx.d, info);
    if (!created) example::fail(created.error().message);
    rtas::vk::manager rt = std::move(*created);

    // ---- the renderer: surfaces (static), three images per frame in flight ---------------------------------------
    example::buffer surfaces = ctx.make_buffer(records.size() * sizeof(surface_record), VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
    std::memcpy(surfaces.mapped, records.data(), records.size() * sizeof(surface_record));
    const std::uint32_t storage[] = {2, 3};
    example::compute_pass render(ctx, render_comp, 1, storage, sizeof(push_constants));
    const std::size_t pixels = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
    std::vector<example::buffer> images;
    for (std::uint32_t s = 0; s < ctx.frames_in_flight; ++s) {
        images.push_back(ctx.make_buffer(3 * pixels * 4, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true));
        render.write_buffer(s, 2, surfaces);
        render.write_buffer(s, 3, images.back());
    }
    // PNGs to write once a slot's frame has completed: (frame, modes rendered).
    struct pending_png { std::uint64_t frame = 0; bool all_modes = false; };
    std::vector<pending_png> pending(ctx.frames_in_flight);
    auto flush_png = [&](std::uint32_t slot) {
        pending_png& p = pending[slot];
        if (p.frame == 0) return;
        const auto* base = static_cast<const std::uint32_t*>(images[slot].mapped);
        char name[64];
        if (p.all_modes) {
            const char* names[3] = {"final_maps_only.png", "final_hybrid.png", "final_rt.png"};
            for (int mode = 0; mode < 3; ++mode) write_png(out + "/" + names[mode], base + mode * pixels, width, height);
        } else {
            std::snprintf(name, sizeof name, "frame_%03llu_rt.png", static_cast<unsigned long long>(p.frame));
            write_png(out + "/" + name, base + 2 * pixels, width, height);
        }
        p = {};
    };

    // ---- what gets removed, and when --------------------------------------------------------------------------
    const std::uint64_t remove_at = frames > frames_after_removal + 4 ? frames - frames_after_removal : 0;
    const std::size_t removed_file = files.size() - 3; // rows in front of the centre
    std::vector<std::size_t> removed_single;           // props nearest the centre, from other files
    for (std::size_t m = 1; m < meshes.size() && removed_single.size() < removed_singly; ++m) {
        const std::size_t centre = 1 + (side / 2) * side + side / 2 - removed_singly / 2;
        if (m >= centre && file_of(m) != removed_file) removed_single.push_back(m);
    }
    std::vector<bool> drawn(meshes.size(), true);
    std::size_t removed_count = 0;
    seed::DrawContext dc;
    int failures = 0;
    auto expect = [&](bool ok, const char* what) {
        if (!ok) std::fprintf(stderr, "CHECK FAILED: %s\n", what), ++failures;
    };

    std::printf("frame  built  tris   instances  objects  coalesced  not-ready  TLAS    ms\n");
    rtas::vk::tlas_report last{};
    std::uint64_t all_ready_frame = 0;
    const auto run_start = std::chrono::steady_clock::now();
    for (std::uint64_t f = 1; f <= frames; ++f) {
        const auto t0 = std::chrono::steady_clock::now();
        VkCommandBuffer cmd = ctx.begin_frame(f); // the engine's fence wait: frame f - 2 is done
        const auto slot = static_cast<std::uint32_t>(f % ctx.frames_in_flight);
        flush_png(slot);
        if (auto begun = rt.begin_frame(f, ctx.completed_before(f)); !begun) // destroys what completed frames retired
            example::fail("begin_frame: " + begun.error().message);
        for (auto& file : files) // the engine's own deferred delete of a dropped file's buffers
            if (file.retired_frame != 0 && file.retired_frame <= ctx.completed_before(f)) {
                for (auto* b : {&file.vertices, &file.indices}) {
                    example::buffer eb{b->buffer, b->memory, 0, b->mapped, b->size};
                    ctx.destroy(eb);
                    *b = {};
                }
                file.retired_frame = 0;
                std::printf("        file %zu's buffers destroyed (frame %llu completed)\n", removed_file,
                            static_cast<unsigned long long>(ctx.completed_before(f)));
            }

        if (f == remove_at) {
            // Drop a few meshes one by one, and a whole file by its vertex buffer (the seed's removeBLASForBuffer).
            for (std::size_t m : removed_single) {
                expect(rt.remove(*meshes[m]), "remove(mesh) finds the mesh's BLAS");
                drawn[m] = false;
                meshes[m].reset(); // the engine frees the MeshAsset at once: rtas never looks at it again
                ++removed_count;
            }
            const std::size_t n = rt.remove_by_buffer(files[removed_file].vertices.buffer);
            expect(n == meshes_per_file, "remove_by_buffer removes every mesh of the file");
            for (std::size_t m = 1; m < meshes.size(); ++m)
                if (file_of(m) == removed_file) drawn[m] = false, meshes[m].reset(), ++removed_count;
            files[removed_file].retired_frame = f;
            std::printf("        removed %zu meshes with remove() and %zu with remove_by_buffer(file %zu)\n",
                        removed_single.size(), n, removed_file);
        }

        // The engine's draw context, rebuilt every frame: one render object per surface of every drawn mesh.
        dc.OpaqueSurfaces.clear();
        for (std::size_t m = 0; m < meshes.size(); ++m)
            if (drawn[m]) seed::draw_mesh(dc, *meshes[m], placement[m]);

        const rtas::vk::pump_report built = rt.pump(cmd);
        if (built.first_error) example::fail("pump: " + built.first_error->message);
        auto tlas = rt.build_tlas(cmd, dc);
        if (!tlas) example::fail("build_tlas: " + tlas.error().message);
        if (tlas->first_error) example::fail("build_tlas: " + tlas->first_error->message);
        last = *tlas;
        if (all_ready_frame == 0 && tlas->pack.skipped_not_ready == 0) all_ready_frame = f;

        if (auto w = rt.write_descriptor(render.sets[slot], 1); !w) // this frame's TLAS at the seed's set 0, binding 1
            example::fail("write_descriptor: " + w.error().message);
        const bool final_frame = f == frames;
        for (int mode = final_frame ? 0 : 2; mode <= 2; ++mode) {
            const push_constants pc{{eye.x, eye.y, eye.z, static_cast<float>(width)},
                                    {target.x, target.y, target.z, static_cast<float>(height)},
                                    {sun_direction.x, sun_direction.y, sun_direction.z, static_cast<float>(mode)},
                                    {cascade_splits.x, cascade_splits.y, cascade_splits.z, cascade_splits.w}};
            render.dispatch(cmd, slot, &pc, sizeof pc, (static_cast<std::uint32_t>(width) + 7) / 8,
                            (static_cast<std::uint32_t>(height) + 7) / 8);
        }
        ctx.compute_to_host_barrier(cmd);
        ctx.end_frame(f);
        if (f == 4 || f == 10 || (remove_at != 0 && f == remove_at - 1) || final_frame)
            pending[slot] = {f, final_frame};

        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        std::printf("%5llu  %5u  %5llu  %9zu  %7zu  %9zu  %9zu  %-6s %5.1f\n", static_cast<unsigned long long>(f),
                    built.built, static_cast<unsigned long long>(built.triangles), tlas->pack.written,
                    tlas->pack.visited, tlas->pack.coalesced, tlas->pack.skipped_not_ready,
                    tlas->updated ? "update" : "build", ms);
    }
    ctx.wait_idle();
    for (std::uint32_t s = 0; s < ctx.frames_in_flight; ++s) flush_png((static_cast<std::uint32_t>(frames) + 1 + s) % ctx.frames_in_flight);
    const double total_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - run_start).count();

    // ---- checks: the scene ended as the engine asked ----------------------------------------------------------
    const rtas::vk::manager_stats st = rt.stats();
    const std::size_t alive = meshes.size() - removed_count;
    expect(last.pack.skipped_not_ready == 0, "every drawn mesh is ready by the last frame (raise --frames?)");
    expect(last.pack.written == alive, "one TLAS instance per drawn mesh: N-surface meshes coalesce");
    expect(last.pack.visited == dc.OpaqueSurfaces.size(), "every render object visited");
    if (remove_at != 0) {
        expect(st.blas_removed == removed_count, "the removed meshes' BLAS are gone from the cache");
        expect(rt.cache().size() == alive, "the cache holds exactly the drawn meshes");
        expect(st.objects_destroyed >= removed_count, "the removed BLAS were destroyed after their frames completed");
    }
    std::printf("stats: %llu frames, %llu BLAS built (%llu compacted), %llu removed, %llu objects destroyed by the "
                "deferred-delete ring, TLAS %llu builds + %llu updates; all ready at frame %llu; %.0f ms total\n",
                static_cast<unsigned long long>(st.frames), static_cast<unsigned long long>(st.blas_built),
                static_cast<unsigned long long>(st.blas_compacted), static_cast<unsigned long long>(st.blas_removed),
                static_cast<unsigned long long>(st.objects_destroyed), static_cast<unsigned long long>(st.tlas_builds),
                static_cast<unsigned long long>(st.tlas_updates), static_cast<unsigned long long>(all_ready_frame),
                total_ms);

    rt.shutdown();
    render.destroy();
    for (auto& b : images) ctx.destroy(b);
    ctx.destroy(surfaces);
    for (auto& file : files)
        for (auto* b : {&file.vertices, &file.indices}) {
            example::buffer eb{b->buffer, b->memory, 0, b->mapped, b->size};
            ctx.destroy(eb);
        }
    std::printf("images in %s\n", std::filesystem::absolute(out).string().c_str());
    const int rc = ctx.finish();
    if (failures) std::fprintf(stderr, "%d check(s) failed\n", failures);
    return failures ? 1 : rc;
}
