#ifndef RTAS_BENCH_BENCH_SCENE_HPP
#define RTAS_BENCH_BENCH_SCENE_HPP

// Draw contexts for the packer benchmarks, shaped like the seed engine's (seed/RayTracing.md): a MeshAsset owned
// by shared_ptr, one RenderObject per surface with the glm::mat4 transform of its placement, in
// DrawContext::OpaqueSurfaces. The BLAS lookup is a cache hit reduced to its minimum (the address stored on the
// mesh), identical for the seed-style baseline and for rtas, so the benchmarks compare packing, not lookups
// (bench_cache measures the lookup).

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include <glm/glm.hpp>

#include "rtas/glm.hpp"
#include "rtas/traits.hpp"

namespace bench {

struct MeshAsset {
    std::vector<rtas::surface_desc> surfaces;
    std::uint64_t blas_address = 0; // what a built cache entry would answer
};
struct RenderObject {
    std::uint32_t indexCount = 0, firstIndex = 0;
    std::shared_ptr<MeshAsset> sourceMesh;
    glm::mat4 transform{1.0f};
};
struct DrawContext {
    std::vector<RenderObject> OpaqueSurfaces;
};

// Surfaces per mesh in the seed-shaped scene: the seed instances each placement once per surface.
inline constexpr std::size_t surfaces_per_mesh = 3;
// Distinct meshes the placements cycle through.
inline constexpr std::size_t mesh_count = 1000;

struct scene {
    std::vector<std::shared_ptr<MeshAsset>> meshes;
    DrawContext dc;
};

inline std::uint64_t lcg(std::uint64_t& s) {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    return s >> 33;
}

inline std::vector<std::shared_ptr<MeshAsset>> make_meshes() {
    std::vector<std::shared_ptr<MeshAsset>> ms;
    for (std::size_t i = 0; i < mesh_count; ++i) {
        auto m = std::make_shared<MeshAsset>();
        for (std::size_t s = 0; s < surfaces_per_mesh; ++s)
            m->surfaces.push_back({.vertex_address = (i + 1) << 20, .vertex_stride = 64, .max_vertex = 1023,
                                   .index_address = ((i + 1) << 20) + (s << 12), .triangle_count = 100});
        m->blas_address = (i + 1) << 16;
        ms.push_back(std::move(m));
    }
    return ms;
}

// `objects` render objects: placements at random positions in a 4 km cube, each emitted once per surface (adjacent),
// so (surfaces_per_mesh - 1) / surfaces_per_mesh of them coalesce.
inline scene make_seed_scene(std::size_t objects) {
    scene sc;
    sc.meshes = make_meshes();
    std::uint64_t st = 12345;
    sc.dc.OpaqueSurfaces.reserve(objects);
    for (std::size_t p = 0; sc.dc.OpaqueSurfaces.size() < objects; ++p) {
        const auto& m = sc.meshes[p % mesh_count];
        glm::mat4 t(1.0f);
        t[3] = glm::vec4(float(lcg(st) % 4096), float(lcg(st) % 4096), float(lcg(st) % 4096), 1.0f);
        for (std::size_t s = 0; s < surfaces_per_mesh && sc.dc.OpaqueSurfaces.size() < objects; ++s)
            sc.dc.OpaqueSurfaces.push_back({300, std::uint32_t(s * 300), m, t});
    }
    return sc;
}

// Every render object a distinct placement (nothing coalesces): the worst case for the coalescing table and the
// shape of the 1M test in tests/cpu/test_tlas_packer.cpp (a 1024-wide grid, 7 layers).
inline scene make_unique_scene(std::size_t objects) {
    scene sc;
    sc.meshes = make_meshes();
    sc.dc.OpaqueSurfaces.reserve(objects);
    for (std::size_t i = 0; i < objects; ++i) {
        glm::mat4 t(1.0f);
        t[3] = glm::vec4(float(i % 1024), float(i / 1024), float(i % 7), 1.0f);
        sc.dc.OpaqueSurfaces.push_back({300, 0, sc.meshes[i % mesh_count], t});
    }
    return sc;
}

} // namespace bench

template <>
struct rtas::draw_traits<bench::DrawContext> {
    static const std::vector<bench::RenderObject>& objects(const bench::DrawContext& dc) { return dc.OpaqueSurfaces; }
    static const std::shared_ptr<bench::MeshAsset>& mesh(const bench::RenderObject& o) { return o.sourceMesh; }
    static const glm::mat4& transform(const bench::RenderObject& o) { return o.transform; }
};

#endif // RTAS_BENCH_BENCH_SCENE_HPP
