// How an engine shaped like the seed's (QuaternionEngine, see docs of rtas and seed/RayTracing.md) plugs into rtas
// without converting its scene: specialise rtas::mesh_traits and rtas::draw_traits from outside, next to the
// engine's own types. Nothing in the engine changes; rtas reads MeshAsset, GeoSurface and DrawContext directly.
//
// Part 1 (namespace seed) is a stand-in for the engine's headers: MeshAsset with GeoSurfaces and GPU buffers, held by
// shared_ptr; one RenderObject per surface with a raw sourceMesh pointer; DrawContext::OpaqueSurfaces; glm::mat4
// transforms; 64-byte vertices with the position at offset 0; u32 indices. In a real engine, delete part 1 and
// include your own headers instead. Part 2 (the two specialisations) is the whole adapter.
//
// What the adapter decides, and why:
//  - Identity (the cache key). Keying by MeshAsset* breaks when a mesh is freed and another is allocated at the same
//    address; RenderObject holds a raw pointer, so rtas cannot use the shared_ptr route either. Hashing the
//    geometry's device addresses is no better: once the engine frees a buffer and its allocator hands the same range
//    to a new mesh with the same index ranges, the new mesh hashes to the old key, and a cache that still holds the
//    old entry (a removal forgotten or not yet reached) would trace the old BLAS for the new mesh. So the adapter
//    keys a mesh by a stable asset id: MeshAsset::assetId, assigned once by the engine's loader from a counter that
//    never repeats within a run (a hash of the asset path plus an import generation works too). Copies of one asset
//    keep its id and share one BLAS; a new asset at a reused address gets a new id. The engine's one duty: call
//    manager::remove(mesh) or remove_by_buffer(buffer) before it frees a buffer (removal never dereferences the
//    mesh afterwards).
//  - One RenderObject per surface becomes ONE TLAS instance per mesh placement: all of a mesh's render objects give
//    the same BLAS, transform and fields, and rtas coalesces them (seed defect 8). So custom_index must be per mesh,
//    not per surface: here MeshAsset::surfaceRecordBase (the mesh's first entry in the engine's GPU surface table,
//    for shaders that shade hits; shaders add gl_GeometryIndex to find the surface). Shadow-only engines leave it 0.
//  - Alpha-tested surfaces (material pass MaskedAlpha) are built without VK_GEOMETRY_OPAQUE_BIT, so an any-hit or
//    candidate loop can test alpha (the seed made everything opaque: defect 9).
//  - buffers() lists the vertex and index VkBuffers, so remove_by_buffer(vertexBuffer) works like the seed's
//    removeBLASForBuffer.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <glm/mat4x4.hpp>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>
#include <vulkan/vulkan_core.h>

#include <rtas/glm.hpp>
#include <rtas/traits.hpp>

// ---- part 1: the engine's own types (stand-ins shaped like the seed's) -------------------------------------------
namespace seed {

// 64 bytes, the position first (what the BLAS build reads).
struct Vertex {
    glm::vec3 position;
    float uv_x;
    glm::vec3 normal;
    float uv_y;
    glm::vec4 color;
    glm::vec4 tangent;
};
static_assert(sizeof(Vertex) == 64);

struct AllocatedBuffer {
    VkBuffer buffer = VK_NULL_HANDLE;
    VkDeviceMemory memory = VK_NULL_HANDLE; // the seed uses VMA; any allocation works
    void* mapped = nullptr;
    VkDeviceSize size = 0;
};

// A mesh's GPU buffers. Several meshes may share one buffer pair (a glTF file's meshes), at different offsets.
struct GPUMeshBuffers {
    AllocatedBuffer indexBuffer;
    AllocatedBuffer vertexBuffer;
    VkDeviceAddress vertexBufferAddress = 0; // this mesh's first vertex
    VkDeviceAddress indexBufferAddress = 0;  // this mesh's first index (GeoSurface::startIndex counts from here)
};

enum class MaterialPass : std::uint8_t { MainColor, Transparent, MaskedAlpha };

struct GeoSurface {
    std::uint32_t startIndex = 0;
    std::uint32_t count = 0; // indices
    MaterialPass pass = MaterialPass::MainColor;
};

struct MeshAsset {
    std::string name;
    std::vector<GeoSurface> surfaces;
    GPUMeshBuffers meshBuffers;
    std::uint32_t vertexCount = 0;
    std::uint32_t surfaceRecordBase = 0; // engine-side: first entry of this mesh in the GPU surface table
    std::uint64_t assetId = 0;           // stable id from the loader, never reused in a run; 0 = not loaded yet
};

struct RenderObject {
    std::uint32_t indexCount = 0;
    std::uint32_t firstIndex = 0;
    VkBuffer indexBuffer = VK_NULL_HANDLE;
    glm::mat4 transform{1.0f};
    VkDeviceAddress vertexBufferAddress = 0;
    MeshAsset* sourceMesh = nullptr; // non-owning; the engine's scene holds std::shared_ptr<MeshAsset>
    std::uint32_t surfaceIndex = 0;
};

struct DrawContext {
    std::vector<RenderObject> OpaqueSurfaces;
    std::vector<RenderObject> TransparentSurfaces; // not traced (the seed's choice)
};

// The render objects of one placed mesh, one per surface (what the seed's scene graph emits).
inline void draw_mesh(DrawContext& dc, MeshAsset& mesh, const glm::mat4& transform) {
    for (std::uint32_t s = 0; s < mesh.surfaces.size(); ++s) {
        const GeoSurface& g = mesh.surfaces[s];
        RenderObject o{g.count, g.startIndex, mesh.meshBuffers.indexBuffer.buffer, transform,
                       mesh.meshBuffers.vertexBufferAddress, &mesh, s};
        (g.pass == MaterialPass::Transparent ? dc.TransparentSurfaces : dc.OpaqueSurfaces).push_back(o);
    }
}

} // namespace seed

// ---- part 2: the adapter -------------------------------------------------------------------------------------------
template <>
struct rtas::mesh_traits<seed::MeshAsset> {
    static constexpr std::uint64_t vertex_stride = sizeof(seed::Vertex);

    // The stable asset id, see the header comment.
    static std::uint64_t key(const seed::MeshAsset& m) noexcept { return m.assetId; }
    static std::size_t surface_count(const seed::MeshAsset& m) noexcept { return m.surfaces.size(); }
    static rtas::surface_desc surface(const seed::MeshAsset& m, std::size_t i) noexcept {
        const seed::GeoSurface& s = m.surfaces[i];
        rtas::surface_desc d;
        d.vertex_address = m.meshBuffers.vertexBufferAddress;
        d.vertex_format = VK_FORMAT_R32G32B32_SFLOAT;
        d.vertex_stride = vertex_stride;
        d.max_vertex = m.vertexCount == 0 ? 0 : m.vertexCount - 1;
        d.index_address = m.meshBuffers.indexBufferAddress + std::uint64_t{s.startIndex} * sizeof(std::uint32_t);
        d.index = rtas::index_type::u32;
        // Transparent surfaces are drawn in their own pass and cast no ray-traced shadow: triangle_count 0, which
        // rtas skips. gl_GeometryIndexEXT then counts traced surfaces only: a surface table indexed by it must
        // leave transparent surfaces out too (simplest: give them the last surface slots of a mesh).
        d.triangle_count = s.pass == seed::MaterialPass::Transparent ? 0 : s.count / 3;
        d.opaque = s.pass != seed::MaterialPass::MaskedAlpha;
        return d;
    }
    static std::size_t buffer_count(const seed::MeshAsset&) noexcept { return 2; }
    static std::uint64_t buffer(const seed::MeshAsset& m, std::size_t i) noexcept {
        const VkBuffer b = i == 0 ? m.meshBuffers.vertexBuffer.buffer : m.meshBuffers.indexBuffer.buffer;
        return static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(b));
    }
    static rtas::result<void> validate(const seed::MeshAsset& m) {
        if (m.assetId == 0)
            return rtas::make_error(rtas::errc::invalid_argument, "mesh '" + m.name + "' has no asset id");
        if (m.meshBuffers.vertexBufferAddress == 0 || m.meshBuffers.indexBufferAddress == 0)
            return rtas::make_error(rtas::errc::invalid_argument, "mesh '" + m.name + "' has no GPU buffers yet");
        for (const auto& s : m.surfaces)
            if (s.count % 3 != 0)
                return rtas::make_error(rtas::errc::invalid_argument,
                                        "mesh '" + m.name + "': a surface's index count is not a multiple of 3");
        return {};
    }
};

template <>
struct rtas::draw_traits<seed::DrawContext> {
    static const std::vector<seed::RenderObject>& objects(const seed::DrawContext& dc) noexcept {
        return dc.OpaqueSurfaces;
    }
    static const seed::MeshAsset& mesh(const seed::RenderObject& o) noexcept { return *o.sourceMesh; }
    static const glm::mat4& transform(const seed::RenderObject& o) noexcept { return o.transform; }
    static std::uint32_t custom_index(const seed::RenderObject& o) noexcept { return o.sourceMesh->surfaceRecordBase; }
};

static_assert(rtas::keyed_mesh_type<seed::MeshAsset>);
static_assert(rtas::draw_context_type<seed::DrawContext>);
