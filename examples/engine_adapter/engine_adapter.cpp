// engine_adapter: a seed-shaped engine (seed_engine_adapter.hpp) handing its own DrawContext to rtas. Meshes with
// 1, 3 and 5 surfaces (one alpha-tested, one transparent), owned by shared_ptr, drawn as one RenderObject per
// surface; a second MeshAsset that draws the same geometry as another; a mesh whose buffers are not uploaded yet.
// Over a few frames with two in flight it checks what the adapter promises:
//   - an N-surface mesh placed once is ONE TLAS instance (the seed made N), whatever N;
//   - two MeshAssets with the same geometry share one BLAS (the seed built it twice);
//   - alpha-tested surfaces are built non-opaque; transparent ones are not traced;
//   - a mesh the adapter's validate() rejects is skipped and reported, not built;
//   - remove_by_buffer(vertexBuffer) drops every mesh of that buffer (the seed's removeBLASForBuffer).
// Exits non-zero if a check fails or validation said anything.
#include "common/example_context.hpp"
#include "engine_adapter/seed_engine_adapter.hpp"

#include <rtas/vulkan/manager.hpp>

#include <glm/gtc/matrix_transform.hpp>

#include <cstring>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace {

int failures = 0;
void expect(bool ok, const std::string& what) {
    std::printf("  %s %s\n", ok ? "ok  " : "FAIL", what.c_str());
    if (!ok) ++failures;
}

// One buffer pair ("file") holding `n` unit quads side by side, as 64-byte vertices and u32 indices.
struct file {
    example::buffer vertices, indices;
};
file make_file(example::context& ctx, std::uint32_t quads) {
    std::vector<seed::Vertex> v;
    std::vector<std::uint32_t> idx;
    for (std::uint32_t q = 0; q < quads; ++q) {
        const float x = static_cast<float>(q) * 1.1f;
        for (glm::vec2 c : {glm::vec2(0, 0), glm::vec2(1, 0), glm::vec2(1, 1), glm::vec2(0, 1)})
            v.push_back({{x + c.x, c.y, 0.0f}, 0.0f, {0, 0, 1}, 0.0f, glm::vec4(1.0f), glm::vec4(0.0f)});
        for (std::uint32_t i : {0u, 1u, 2u, 0u, 2u, 3u}) idx.push_back(q * 4 + i);
    }
    const VkBufferUsageFlags usage = VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR;
    file f{ctx.make_buffer(v.size() * sizeof(seed::Vertex), usage, true), ctx.make_buffer(idx.size() * 4, usage, true)};
    std::memcpy(f.vertices.mapped, v.data(), v.size() * sizeof(seed::Vertex));
    std::memcpy(f.indices.mapped, idx.data(), idx.size() * 4);
    return f;
}

seed::AllocatedBuffer allocated(const example::buffer& b) { return {b.handle, b.memory, b.mapped, b.size}; }

// The loader's asset id counter: never repeats within a run (0 means "not loaded").
std::uint64_t next_asset_id = 1;

// A MeshAsset over quads [first, first + surfaces) of a file, one surface per quad.
std::shared_ptr<seed::MeshAsset> make_mesh(const std::string& name, const file& f, std::uint32_t first,
                                           std::uint32_t surfaces, std::uint32_t record_base) {
    auto m = std::make_shared<seed::MeshAsset>();
    m->name = name;
    m->meshBuffers = {allocated(f.indices), allocated(f.vertices), f.vertices.address, f.indices.address};
    m->vertexCount = static_cast<std::uint32_t>(f.vertices.size / sizeof(seed::Vertex));
    for (std::uint32_t s = 0; s < surfaces; ++s) m->surfaces.push_back({(first + s) * 6, 6, seed::MaterialPass::MainColor});
    m->surfaceRecordBase = record_base;
    m->assetId = next_asset_id++; // what the engine's loader does once per loaded asset
    return m;
}

} // namespace

int main(int argc, char** argv) {
    example::context ctx(argc, argv);
    file file0 = make_file(ctx, 4), file1 = make_file(ctx, 5);

    // The engine's loaded meshes, owned by shared_ptr (the seed's LoadedGLTF::meshes).
    std::map<std::string, std::shared_ptr<seed::MeshAsset>> loaded;
    loaded["quad"] = make_mesh("quad", file0, 0, 1, 0);                  // 1 surface
    loaded["panel"] = make_mesh("panel", file0, 1, 3, 1);                // 3 surfaces, one alpha-tested
    loaded["panel"]->surfaces[2].pass = seed::MaterialPass::MaskedAlpha;
    loaded["panel_copy"] = std::make_shared<seed::MeshAsset>(*loaded["panel"]); // a copy of the asset: same id
    loaded["panel_copy"]->name = "panel_copy";
    loaded["wall"] = make_mesh("wall", file1, 0, 5, 4);                  // 5 surfaces, one transparent
    loaded["wall"]->surfaces[4].pass = seed::MaterialPass::Transparent;
    loaded["pending"] = std::make_shared<seed::MeshAsset>();            // buffers not uploaded yet
    loaded["pending"]->name = "pending";
    loaded["pending"]->assetId = next_asset_id++;
    loaded["pending"]->surfaces.push_back({0, 6, seed::MaterialPass::MainColor});

    using mesh_access = rtas::mesh_access<seed::MeshAsset>;
    std::printf("adapter:\n");
    expect(!mesh_access::surface(*loaded["panel"], 2).opaque && mesh_access::surface(*loaded["panel"], 0).opaque,
           "alpha-tested surface -> non-opaque geometry, the others opaque");
    expect(mesh_access::surface(*loaded["wall"], 4).triangle_count == 0, "transparent surface -> empty geometry");
    expect(mesh_access::key(*loaded["panel"]) == mesh_access::key(*loaded["panel_copy"]) &&
               mesh_access::key(*loaded["panel"]) != mesh_access::key(*loaded["quad"]),
           "a copy of an asset -> same key (one BLAS); another asset -> different key");
    {
        // A new asset whose buffers sit at the very addresses of an old one (an allocator reusing a freed range):
        // a hash of the addresses would collide; the asset id does not.
        seed::MeshAsset reused = *loaded["quad"];
        reused.assetId = next_asset_id++;
        expect(mesh_access::key(reused) != mesh_access::key(*loaded["quad"]),
               "a new asset at a reused address -> a new key");
    }
    expect(mesh_access::buffer(*loaded["wall"], 0) == reinterpret_cast<std::uintptr_t>(file1.vertices.handle),
           "buffers() lists the vertex buffer");

    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto created = rtas::vk::manager::create(ctx.d, info);
    if (!created) example::fail(created.error().message);
    rtas::vk::manager rt = std::move(*created);

    // Placements, as the engine's scene graph would emit them every frame.
    struct placed { std::string mesh; glm::vec3 at; };
    std::vector<placed> scene = {{"quad", {0, 0, 0}},   {"quad", {0, 2, 0}},   {"panel", {0, 4, 0}},
                                 {"panel", {0, 6, 0}},  {"panel", {0, 8, 0}},  {"panel_copy", {6, 0, 0}},
                                 {"wall", {6, 4, 0}}};
    constexpr std::uint64_t frames = 6, remove_at = 4;
    bool pending_drawn = true;
    file* dropped = nullptr;
    std::uint64_t dropped_at = 0;
    for (std::uint64_t f = 1; f <= frames; ++f) {
        VkCommandBuffer cmd = ctx.begin_frame(f);
        if (auto begun = rt.begin_frame(f, ctx.completed_before(f)); !begun) example::fail(begun.error().message);
        if (dropped && dropped_at <= ctx.completed_before(f)) { // the engine's own deferred buffer delete
            ctx.destroy(dropped->vertices), ctx.destroy(dropped->indices);
            dropped = nullptr;
        }
        if (f == remove_at) {
            std::printf("frame %llu: the engine unloads file 1 (mesh 'wall')\n", static_cast<unsigned long long>(f));
            const std::size_t n = rt.remove_by_buffer(file1.vertices.handle);
            expect(n == 1, "remove_by_buffer(file 1's vertex buffer) removed 1 mesh");
            std::erase_if(scene, [](const placed& p) { return p.mesh == "wall"; });
            loaded.erase("wall");
            dropped = &file1, dropped_at = f;
        }

        seed::DrawContext dc;
        for (const placed& p : scene) seed::draw_mesh(dc, *loaded[p.mesh], glm::translate(glm::mat4(1.0f), p.at));
        if (pending_drawn) seed::draw_mesh(dc, *loaded["pending"], glm::mat4(1.0f));

        const auto pumped = rt.pump(cmd);
        auto tlas = rt.build_tlas(cmd, dc);
        if (!tlas) example::fail(tlas.error().message);
        const auto& p = tlas->pack;
        std::printf("frame %llu: built %u, %zu opaque render objects -> %zu instances (coalesced %zu, not ready %zu, "
                    "bad meshes %u), TLAS %s\n",
                    static_cast<unsigned long long>(f), pumped.built, p.visited, p.written, p.coalesced,
                    p.skipped_not_ready, tlas->bad_meshes, tlas->updated ? "update" : "build");
        if (f == 1) {
            expect(tlas->bad_meshes == 1 && tlas->first_error.has_value(),
                   "validate() rejects 'pending': " + (tlas->first_error ? tlas->first_error->message : "no error"));
            pending_drawn = false; // the engine draws it once its upload finished
        }
        if (f == 3) {
            expect(p.visited == 2 * 1 + 3 * 3 + 3 + 4, "18 opaque render objects (one per surface)");
            expect(p.written == 7, "7 placed meshes -> 7 instances: one per mesh, whatever its surface count");
            expect(p.coalesced == p.visited - p.written, "the other 11 render objects coalesced");
            expect(rt.cache().size() == 3 && rt.stats().blas_built == 3, "3 BLAS for 4 assets: the copy shares one");
        }
        if (f == frames) {
            expect(p.written == 6 && p.visited == 14 && p.skipped_not_ready == 0, "after the unload: 6 instances");
            expect(rt.cache().size() == 2, "the unloaded mesh's BLAS left the cache");
            expect(rt.stats().objects_destroyed >= 1, "and was destroyed once its frames completed");
        }
        ctx.end_frame(f);
    }
    ctx.wait_idle();
    rt.shutdown();
    ctx.destroy(file0.vertices), ctx.destroy(file0.indices);
    if (dropped) ctx.destroy(dropped->vertices), ctx.destroy(dropped->indices);
    const int rc = ctx.finish();
    if (failures) std::fprintf(stderr, "engine_adapter: %d check(s) failed\n", failures);
    return failures ? 1 : rc;
}
