#ifndef RTAS_TESTS_CPU_TEST_TYPES_HPP
#define RTAS_TESTS_CPU_TEST_TYPES_HPP

// Three families of engine types used by the typed tests, one per way rtas learns about user types:
//   seed_family  the seed's own shapes (MeshAsset/GeoSurface/RenderObject/DrawContext, shared_ptr ownership, glm),
//                traits specialised (PascalCase members cannot be detected); identity by shared_ptr (no key)
//   flat_family  plain structs with an id: traits detected from members
//   ext_family   a "third-party" class with accessors, traits specialised from outside; reference meshes

#include <array>
#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <vector>

#include <glm/glm.hpp>
#include <glm/gtc/matrix_transform.hpp>

#include "rtas/glm.hpp"
#include "rtas/traits.hpp"

namespace seedlike {
struct AllocatedBuffer { std::uint64_t buffer = 0; }; // VkBuffer as a handle value
struct GPUMeshBuffers {
    AllocatedBuffer indexBuffer, vertexBuffer;
    std::uint64_t vertexBufferAddress = 0, indexBufferAddress = 0;
};
struct GeoSurface { std::uint32_t startIndex = 0, count = 0; };
struct MeshAsset {
    std::string name;
    std::vector<GeoSurface> surfaces;
    GPUMeshBuffers meshBuffers;
    std::uint32_t vertexCount = 0, indexCount = 0;
};
struct RenderObject {
    std::uint32_t indexCount = 0, firstIndex = 0;
    std::uint64_t indexBuffer = 0;
    std::shared_ptr<MeshAsset> sourceMesh;
    glm::mat4 transform{1.0f};
};
struct DrawContext { std::vector<RenderObject> OpaqueSurfaces; };
} // namespace seedlike

template <>
struct rtas::mesh_traits<seedlike::MeshAsset> {
    static constexpr std::uint64_t vertex_stride = 64; // the seed's Vertex
    static std::size_t surface_count(const seedlike::MeshAsset& m) { return m.surfaces.size(); }
    static rtas::surface_desc surface(const seedlike::MeshAsset& m, std::size_t i) {
        const seedlike::GeoSurface& s = m.surfaces[i];
        return {.vertex_address = m.meshBuffers.vertexBufferAddress,
                .vertex_stride = vertex_stride,
                .max_vertex = m.vertexCount ? m.vertexCount - 1 : 0,
                .index_address = m.meshBuffers.indexBufferAddress + std::uint64_t(s.startIndex) * 4,
                .triangle_count = s.count / 3};
    }
    static std::size_t buffer_count(const seedlike::MeshAsset&) { return 2; }
    static std::uint64_t buffer(const seedlike::MeshAsset& m, std::size_t i) {
        return i == 0 ? m.meshBuffers.vertexBuffer.buffer : m.meshBuffers.indexBuffer.buffer;
    }
    static rtas::result<void> validate(const seedlike::MeshAsset& m) {
        for (const seedlike::GeoSurface& s : m.surfaces)
            if (std::uint64_t(s.startIndex) + s.count > m.indexCount)
                return rtas::make_error(rtas::errc::out_of_range, "mesh '" + m.name + "': surface indices past indexCount");
        return {};
    }
};

template <>
struct rtas::draw_traits<seedlike::DrawContext> {
    static const std::vector<seedlike::RenderObject>& objects(const seedlike::DrawContext& dc) { return dc.OpaqueSurfaces; }
    static const std::shared_ptr<seedlike::MeshAsset>& mesh(const seedlike::RenderObject& o) { return o.sourceMesh; }
    static const glm::mat4& transform(const seedlike::RenderObject& o) { return o.transform; }
};

namespace flat {
struct mesh {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
    std::vector<std::uint64_t> buffers;
    bool deformable = false;
};
struct object {
    const flat::mesh* mesh = nullptr;
    std::array<float, 12> transform{};
    std::uint32_t mask = 0xFF;
    std::uint32_t custom_index = 0;
    std::uint32_t sbt_offset = 0;
};
struct scene { std::vector<object> objects; };
} // namespace flat

namespace ext {
class Geometry {
public:
    Geometry(std::uint64_t uid, std::vector<rtas::surface_desc> parts, std::uint64_t buffer)
        : uid_(uid), parts_(std::move(parts)), buffer_(buffer) {}
    std::uint64_t GetUid() const { return uid_; }
    std::size_t PartCount() const { return parts_.size(); }
    const rtas::surface_desc& Part(std::size_t i) const { return parts_[i]; }
    std::uint64_t Buffer() const { return buffer_; }
    std::vector<rtas::surface_desc>& MutableParts() { return parts_; }

private:
    std::uint64_t uid_;
    std::vector<rtas::surface_desc> parts_;
    std::uint64_t buffer_;
};
struct Instance {
    const Geometry* geo = nullptr;
    float world[3][4] = {};
    std::uint8_t layer = 0xFF;
    std::uint32_t material = 0;
};
struct Scene { std::deque<Instance> instances; };
} // namespace ext

template <>
struct rtas::mesh_traits<ext::Geometry> {
    static std::uint64_t key(const ext::Geometry& g) { return g.GetUid(); }
    static std::size_t surface_count(const ext::Geometry& g) { return g.PartCount(); }
    static rtas::surface_desc surface(const ext::Geometry& g, std::size_t i) { return g.Part(i); }
    static std::size_t buffer_count(const ext::Geometry&) { return 1; }
    static std::uint64_t buffer(const ext::Geometry& g, std::size_t) { return g.Buffer(); }
    static std::uint64_t byte_estimate(const ext::Geometry& g) { return 1000 * g.PartCount(); }
};
template <>
struct rtas::draw_traits<ext::Scene> {
    static const std::deque<ext::Instance>& objects(const ext::Scene& s) { return s.instances; }
    static const ext::Geometry& mesh(const ext::Instance& i) { return *i.geo; }
    static const float (&transform(const ext::Instance& i))[3][4] { return i.world; }
    static std::uint32_t mask(const ext::Instance& i) { return i.layer; }
    static std::uint32_t custom_index(const ext::Instance& i) { return i.material; }
};

namespace test {

// Fake device addresses: mesh n's buffers live at n << 20.
inline std::uint64_t vertex_address_of(std::uint64_t n) { return (n + 1) << 20; }
inline std::uint64_t index_address_of(std::uint64_t n) { return ((n + 1) << 20) + (1u << 19); }

inline rtas::surface_desc make_surface(std::uint64_t n, std::uint32_t s, std::uint32_t tris) {
    return {.vertex_address = vertex_address_of(n),
            .vertex_stride = 12,
            .max_vertex = 3 * tris * 8,
            .index_address = index_address_of(n) + std::uint64_t(s) * tris * 3 * 4,
            .triangle_count = tris};
}

inline rtas::transform3x4 translation(float x, float y, float z) {
    rtas::transform3x4 t = rtas::identity_transform;
    t.m[0][3] = x;
    t.m[1][3] = y;
    t.m[2][3] = z;
    return t;
}

struct seed_family {
    using mesh = seedlike::MeshAsset;
    using holder = std::shared_ptr<mesh>;
    using context = seedlike::DrawContext;
    static constexpr bool keyed = false;
    // n: unique number; buffers are vertex buffer 2n+1 and index buffer 2n+2.
    static holder make_mesh(std::uint64_t n, std::uint32_t surfaces, std::uint32_t tris) {
        auto m = std::make_shared<mesh>();
        m->name = "mesh" + std::to_string(n);
        for (std::uint32_t s = 0; s < surfaces; ++s) m->surfaces.push_back({s * tris * 3, tris * 3});
        m->meshBuffers = {{2 * n + 2}, {2 * n + 1}, vertex_address_of(n), index_address_of(n)};
        m->vertexCount = 3 * tris * 8 + 1;
        m->indexCount = surfaces * tris * 3;
        return m;
    }
    static const holder& arg(const holder& h) { return h; }
    static std::uint64_t vertex_buffer(const holder& h) { return h->meshBuffers.vertexBuffer.buffer; }
    static void make_invalid(holder& h) { h->surfaces.push_back({h->indexCount, 3}); } // out of range
    // One placement: the seed emits one RenderObject per surface.
    static void place(context& dc, const holder& h, const rtas::transform3x4& t, std::uint32_t /*custom*/ = 0) {
        glm::mat4 m(1.0f);
        for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 4; ++c) m[c][r] = t.m[r][c];
        for (const seedlike::GeoSurface& s : h->surfaces)
            dc.OpaqueSurfaces.push_back({s.count, s.startIndex, h->meshBuffers.indexBuffer.buffer, h, m});
    }
    static constexpr bool has_custom_index = false;
};

struct flat_family {
    using mesh = flat::mesh;
    using holder = std::shared_ptr<mesh>;
    using context = flat::scene;
    static constexpr bool keyed = true;
    static holder make_mesh(std::uint64_t n, std::uint32_t surfaces, std::uint32_t tris) {
        auto m = std::make_shared<mesh>();
        m->id = 1000 + n;
        for (std::uint32_t s = 0; s < surfaces; ++s) m->surfaces.push_back(make_surface(n, s, tris));
        m->buffers = {2 * n + 1, 2 * n + 2};
        return m;
    }
    static const mesh& arg(const holder& h) { return *h; }
    static std::uint64_t vertex_buffer(const holder& h) { return h->buffers[0]; }
    static void make_invalid(holder& h) { h->surfaces.back().vertex_address = 0; }
    static void place(context& dc, const holder& h, const rtas::transform3x4& t, std::uint32_t custom = 0) {
        flat::object o;
        o.mesh = h.get();
        for (int i = 0; i < 12; ++i) o.transform[std::size_t(i)] = t.m[i / 4][i % 4];
        o.custom_index = custom;
        dc.objects.push_back(o);
    }
    static constexpr bool has_custom_index = true;
};

struct ext_family {
    using mesh = ext::Geometry;
    using holder = std::shared_ptr<mesh>;
    using context = ext::Scene;
    static constexpr bool keyed = true;
    static holder make_mesh(std::uint64_t n, std::uint32_t surfaces, std::uint32_t tris) {
        std::vector<rtas::surface_desc> parts;
        for (std::uint32_t s = 0; s < surfaces; ++s) parts.push_back(make_surface(n, s, tris));
        return std::make_shared<mesh>(0xE000'0000ull + n, std::move(parts), 2 * n + 1);
    }
    static const mesh& arg(const holder& h) { return *h; }
    static std::uint64_t vertex_buffer(const holder& h) { return h->Buffer(); }
    static void make_invalid(holder& h) { h->MutableParts().back().index_address += 1; } // misaligned
    static void place(context& dc, const holder& h, const rtas::transform3x4& t, std::uint32_t custom = 0) {
        ext::Instance i;
        i.geo = h.get();
        for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 4; ++c) i.world[r][c] = t.m[r][c];
        i.material = custom;
        dc.instances.push_back(i);
    }
    static constexpr bool has_custom_index = true;
};

// Number of render objects in a context, whatever the family.
template <class D>
std::size_t object_count(const D& dc) {
    std::size_t n = 0;
    for (const auto& o : rtas::draw_access<D>::objects(dc)) (void)o, ++n;
    return n;
}

} // namespace test

#define RTAS_TEST_FAMILIES test::seed_family, test::flat_family, test::ext_family

#endif // RTAS_TESTS_CPU_TEST_TYPES_HPP
