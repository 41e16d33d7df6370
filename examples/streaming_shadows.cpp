// streaming_shadows: the seed's use case, end to end. An engine shaped like the seed (seed_engine_adapter.hpp:
// MeshAsset with GeoSurfaces, one RenderObject per surface, glm transforms) draws a ground plane and a few hundred
// boxes, pillars and spheres (several surfaces each) from the first frame. Their BLAS stream in under the manager's
// per-frame budget (16 builds, 4096 triangles) while two frames are in flight; every frame the TLAS is packed from
// the draw context (N-surface meshes become one instance each) and render.comp traces a primary ray per pixel and
// the sun's shadow with shaders/rtas/shadows.glsl. Late in the run the engine removes a few meshes with remove()
// and a whole "file" of meshes that share buffers with remove_by_buffer(); their BLAS and, later, the engine's
// buffers are destroyed only after the frames that used them completed. Writes PNGs: streaming in progress, just
// before the removal, and the final frame in the three shadow modes (2 ray query only, 1 hybrid, 0 maps only), with
// comparison.png beside them: the three modes and where the maps disagree with the ray queries. The final frame
// first rasterizes four cascaded shadow maps in compute (csm.comp; common/shadow_renderer.hpp), which modes 0 and 1
// sample; the summary prints, per cascade, how often map and ray-query visibility disagree.
//
//   rtas_streaming_shadows [--out DIR] [--frames N] [--width W] [--height H] [--meshes N] [--map-size N]
//                          [--no-validation]
//
// Exits non-zero on a validation message or when the scene does not end as expected (every surviving mesh one
// instance, none not ready, the removed ones gone and destroyed).
#include "common/example_context.hpp"
#include "common/shadow_renderer.hpp"
#include "common/shadow_scene.hpp"

#include <rtas/vulkan/manager.hpp>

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
constexpr std::uint32_t removed_singly = 4; // meshes removed one by one with remove()
constexpr std::uint32_t frames_after_removal = 8;

void write_png(const std::string& path, const void* rgba, int w, int h) {
    if (!stbi_write_png(path.c_str(), w, h, 4, rgba, w * 4)) example::fail("could not write " + path);
    std::printf("wrote %s\n", path.c_str());
}

// A 3x5 pixel font for the comparison image's labels (rows top to bottom, 3 bits each, the high bit left).
std::uint16_t glyph(char c) {
    switch (c) {
    case 'A': return 0b010'101'111'101'101;
    case 'B': return 0b110'101'110'101'110;
    case 'D': return 0b110'101'101'101'110;
    case 'E': return 0b111'100'110'100'111;
    case 'H': return 0b101'101'111'101'101;
    case 'I': return 0b111'010'010'010'111;
    case 'M': return 0b101'111'111'101'101;
    case 'P': return 0b110'101'110'100'100;
    case 'Q': return 0b010'101'101'111'011;
    case 'R': return 0b110'101'110'101'101;
    case 'S': return 0b011'100'010'001'110;
    case 'U': return 0b101'101'101'101'111;
    case 'V': return 0b101'101'101'101'010;
    case 'Y': return 0b101'101'010'010'010;
    default: return 0;
    }
}

// An RGBA8 picture the comparison is composed in.
struct canvas {
    int w, h;
    std::vector<std::uint32_t> px;
    canvas(int width, int height) : w(width), h(height), px(static_cast<std::size_t>(width) * static_cast<std::size_t>(height), 0xFF202020u) {}
    std::uint32_t& at(int x, int y) { return px[static_cast<std::size_t>(y) * static_cast<std::size_t>(w) + static_cast<std::size_t>(x)]; }
    void blit(const std::uint32_t* src, int sw, int sh, int x0, int y0) {
        for (int y = 0; y < sh; ++y) std::memcpy(&at(x0, y0 + y), src + static_cast<std::size_t>(y) * static_cast<std::size_t>(sw), static_cast<std::size_t>(sw) * 4);
    }
    // White text on a dark box at (x0, y0), `scale` pixels per font pixel.
    void label(const char* text, int x0, int y0, int scale) {
        const int n = static_cast<int>(std::strlen(text));
        for (int y = y0; y < std::min(h, y0 + 7 * scale); ++y)
            for (int x = x0; x < std::min(w, x0 + (4 * n + 1) * scale); ++x) at(x, y) = 0xFF000000u;
        for (int i = 0; i < n; ++i)
            for (int r = 0; r < 5; ++r)
                for (int c = 0; c < 3; ++c)
                    if ((glyph(text[i]) >> ((4 - r) * 3 + (2 - c))) & 1)
                        for (int y = 0; y < scale; ++y)
                            for (int x = 0; x < scale; ++x) {
                                const int px_x = x0 + (1 + 4 * i + c) * scale + x, px_y = y0 + (1 + r) * scale + y;
                                if (px_x < w && px_y < h) at(px_x, px_y) = 0xFFFFFFFFu;
                            }
    }
};

// The three modes side by side, two by two, with a fourth picture of where the maps are wrong: the ray-query
// image in grey, red where the map is lit but the ray is occluded (leaks, peter-panning), blue where the map is
// shadowed but the ray reaches the sun (acne, blur, too coarse texels).
canvas comparison(const example::shadow_renderer& r, std::uint32_t slot, int width, int height) {
    const int gap = 2;
    canvas c(2 * width + gap, 2 * height + gap);
    c.blit(r.image(slot, 0), width, height, 0, 0);
    c.blit(r.image(slot, 1), width, height, width + gap, 0);
    c.blit(r.image(slot, 2), width, height, 0, height + gap);
    const std::uint32_t* rt = r.image(slot, 2);
    const std::uint32_t *m0 = r.masks(slot, 0), *m2 = r.masks(slot, 2);
    for (int y = 0; y < height; ++y)
        for (int x = 0; x < width; ++x) {
            const std::size_t i = static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x);
            const std::uint32_t p = rt[i];
            const std::uint32_t grey = ((p & 0xFF) * 3 + ((p >> 8) & 0xFF) * 6 + ((p >> 16) & 0xFF)) / 10 * 6 / 10;
            std::uint32_t out = 0xFF000000u | grey | (grey << 8) | (grey << 16);
            const example::shadow_sample a = example::decode_mask(m0[i]), b = example::decode_mask(m2[i]);
            if (b.surface && b.facing && a.shadowed() != b.shadowed())
                out = b.shadowed() ? 0xFF2020E0u : 0xFFE06020u; // red: leak; blue: too dark
            c.at(width + gap + x, height + gap + y) = out;
        }
    const int scale = std::max(1, width / 160), m = scale * 2;
    c.label("MAPS", m, m, scale);
    c.label("HYBRID", width + gap + m, m, scale);
    c.label("RAY QUERY", m, height + gap + m, scale);
    c.label("MAPS VS RAY", width + gap + m, height + gap + m, scale);
    return c;
}

void print_comparison(const example::mode_comparison& c) {
    std::printf("shadow modes compared on the final frame, over sun-facing surface pixels (shadowed: visibility < 1/2):\n"
                "cascade   pixels  maps vs ray query  (map lit, ray occluded)  hybrid vs ray query  hybrid traced\n");
    example::mode_comparison::cascade_row all;
    auto pct = [](std::size_t n, std::size_t d) { return d ? 100.0 * static_cast<double>(n) / static_cast<double>(d) : 0.0; };
    auto row = [&](const char* name, const example::mode_comparison::cascade_row& r) {
        std::printf("%-7s  %7zu  %16.2f%%  %22.2f%%  %18.2f%%  %12.1f%%\n", name, r.pixels, pct(r.map_vs_ray, r.pixels),
                    pct(r.map_lit_ray_dark, r.pixels), pct(r.hybrid_vs_ray, r.pixels), pct(r.traced, r.pixels));
    };
    for (std::uint32_t k = 0; k < example::cascade_count; ++k) {
        const auto& r = c.cascades[k];
        const std::string name = std::to_string(k);
        row(name.c_str(), r);
        all.pixels += r.pixels, all.map_vs_ray += r.map_vs_ray, all.map_lit_ray_dark += r.map_lit_ray_dark;
        all.hybrid_vs_ray += r.hybrid_vs_ray, all.traced += r.traced;
    }
    row("all", all);
}

} // namespace

int main(int argc, char** argv) {
    const std::string out = example::flag_value(argc, argv, "--out", ".");
    const auto frames = static_cast<std::uint64_t>(std::stoul(example::flag_value(argc, argv, "--frames", "36")));
    const int width = std::stoi(example::flag_value(argc, argv, "--width", "480"));
    const int height = std::stoi(example::flag_value(argc, argv, "--height", "270"));
    const auto mesh_count = static_cast<std::uint32_t>(std::stoul(example::flag_value(argc, argv, "--meshes", "300")));
    const auto map_size = static_cast<std::uint32_t>(std::stoul(example::flag_value(argc, argv, "--map-size", "512")));
    if (width <= 0 || height <= 0 || frames < 1 || mesh_count < example::meshes_per_file * 2 || map_size < 16)
        example::fail("bad arguments: need --width/--height > 0, --frames >= 1, --meshes >= 50, --map-size >= 16");
    std::filesystem::create_directories(out);

    example::context ctx(argc, argv);

    // ---- the scene: CPU geometry, then one buffer pair per file, MeshAssets owned by shared_ptr ----------------
    example::demo_scene scene(ctx, mesh_count);
    auto& meshes = scene.meshes;
    auto& files = scene.files;
    const auto file_of = example::demo_scene::file_of;
    const std::vector<glm::mat4>& placement = scene.geometry.placement;
    const std::uint32_t side = scene.geometry.grid_side;
    std::printf("scene: %zu meshes (%zu surfaces, %llu triangles) in %zu files\n", meshes.size(), scene.records.size(),
                static_cast<unsigned long long>(scene.triangles), files.size());

    // ---- rtas ------------------------------------------------------------------------------------------------
    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.budget = {.max_builds = 16, .max_triangles = 4096, .max_bytes = 0};
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto created = rtas::vk::manager::create(ctx.d, info);
    if (!created) example::fail(created.error().message);
    rtas::vk::manager rt = std::move(*created);

    // ---- the renderer: shadow maps and lighting, one image and one shadow mask per mode per frame in flight -----
    example::shadow_renderer render(ctx, scene.geometry,
                                    {.width = width,
                                     .height = height,
                                     .map_size = map_size,
                                     .slots = ctx.frames_in_flight,
                                     .max_casters = static_cast<std::uint32_t>(scene.records.size()),
                                     .surfaces = scene.records,
                                     .render_spirv = render_comp,
                                     .csm_spirv = csm_comp});
    const std::size_t pixels = render.pixels();
    // PNGs to write once a slot's frame has completed: (frame, modes rendered).
    struct pending_png { std::uint64_t frame = 0; bool all_modes = false; };
    std::vector<pending_png> pending(ctx.frames_in_flight);
    auto flush_png = [&](std::uint32_t slot) {
        pending_png& p = pending[slot];
        if (p.frame == 0) return;
        char name[64];
        if (p.all_modes) {
            const char* names[3] = {"final_maps_only.png", "final_hybrid.png", "final_rt.png"};
            for (std::uint32_t mode = 0; mode < 3; ++mode) write_png(out + "/" + names[mode], render.image(slot, mode), width, height);
            const canvas c = comparison(render, slot, width, height);
            write_png(out + "/comparison.png", c.px.data(), c.w, c.h);
            print_comparison(example::compare_modes(render.masks(slot), pixels));
        } else {
            std::snprintf(name, sizeof name, "frame_%03llu_rt.png", static_cast<unsigned long long>(p.frame));
            write_png(out + "/" + name, render.image(slot, 2), width, height);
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
                scene.destroy_file(ctx, file);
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
            expect(n == example::meshes_per_file, "remove_by_buffer removes every mesh of the file");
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

        if (auto w = rt.write_descriptor(render.tlas_set(slot), 1); !w) // this frame's TLAS at the seed's set 0, binding 1
            example::fail("write_descriptor: " + w.error().message);
        // The final frame draws all three modes, and with them the shadow maps (an engine draws its maps every
        // frame; this demo only on the frame whose images use them); the others draw ray-query shadows alone.
        const bool final_frame = f == frames;
        render.record(cmd, slot, dc, final_frame ? 0 : 2);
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
    scene.destroy(ctx);
    std::printf("images in %s\n", std::filesystem::absolute(out).string().c_str());
    const int rc = ctx.finish();
    if (failures) std::fprintf(stderr, "%d check(s) failed\n", failures);
    return failures ? 1 : rc;
}
