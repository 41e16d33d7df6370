// traits.hpp: member detection and specialisation, the concepts, defaults, transform adapters (incl. glm).
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <string_view>
#include <type_traits>

#include "cpu/test_types.hpp"
#include "rtas/glm.hpp"
#include "rtas/traits.hpp"

namespace {
struct not_a_mesh { int x; };
struct wrong_surfaces { std::vector<int> surfaces; };
struct no_key_mesh { std::vector<rtas::surface_desc> surfaces; };
struct rich_mesh {
    std::uint32_t id = 7;
    std::vector<rtas::surface_desc> surfaces;
    std::uint64_t triangle_estimate = 99;
    std::uint64_t byte_estimate = 12345;
    bool deformable = true;
};
struct named_mesh { // mesh_traits::name detected from a member convertible to std::string_view
    std::vector<rtas::surface_desc> surfaces;
    std::string name;
};
struct literal_named_mesh {
    std::vector<rtas::surface_desc> surfaces;
    const char* name = "crate";
};
struct int_named_mesh { // `name` that is no string: not a debug name
    std::vector<rtas::surface_desc> surfaces;
    int name = 3;
};
struct outside_named { std::vector<rtas::surface_desc> parts; };
struct boxed_mesh { // mesh_traits::bounds detected from an rtas::aabb member
    std::vector<rtas::surface_desc> surfaces;
    rtas::aabb bounds{{-1, -2, -3}, {1, 2, 3}};
};
struct outside_boxed { std::vector<rtas::surface_desc> parts; };
struct bad_object { const no_key_mesh* mesh; int transform; };
struct bad_context { std::vector<bad_object> objects; };
} // namespace

template <>
struct rtas::mesh_traits<outside_named> {
    static std::size_t surface_count(const outside_named& m) { return m.parts.size(); }
    static rtas::surface_desc surface(const outside_named& m, std::size_t i) { return m.parts[i]; }
    static const char* name(const outside_named&) { return "terrain tile"; }
};

template <>
struct rtas::mesh_traits<outside_boxed> {
    static std::size_t surface_count(const outside_boxed& m) { return m.parts.size(); }
    static rtas::surface_desc surface(const outside_boxed& m, std::size_t i) { return m.parts[i]; }
    static rtas::aabb bounds(const outside_boxed&) { return {{0, 0, 0}, {4, 4, 4}}; }
};

template <class M>
concept has_name_trait = requires(const M& m) { rtas::mesh_traits<M>::name(m); };

static_assert(rtas::mesh_type<seedlike::MeshAsset> && !rtas::keyed_mesh_type<seedlike::MeshAsset>);
static_assert(rtas::keyed_mesh_type<flat::mesh> && rtas::keyed_mesh_type<ext::Geometry>);
static_assert(rtas::mesh_type<no_key_mesh> && !rtas::keyed_mesh_type<no_key_mesh>);
static_assert(!rtas::mesh_type<not_a_mesh> && !rtas::mesh_type<wrong_surfaces> && !rtas::mesh_type<int>);
static_assert(rtas::draw_context_type<seedlike::DrawContext> && rtas::draw_context_type<flat::scene> &&
              rtas::draw_context_type<ext::Scene>);
static_assert(!rtas::draw_context_type<bad_context> && !rtas::draw_context_type<int>);
static_assert(std::is_same_v<rtas::draw_access<seedlike::DrawContext>::mesh, seedlike::MeshAsset>);
static_assert(std::is_same_v<rtas::draw_access<flat::scene>::mesh, flat::mesh>);
static_assert(std::is_same_v<rtas::draw_access<ext::Scene>::mesh, ext::Geometry>);
static_assert(rtas::transform_source<glm::mat4> && rtas::transform_source<float[12]> &&
              rtas::transform_source<std::array<float, 12>> && !rtas::transform_source<glm::mat3>);

TEST_CASE("detected mesh: members give key, surfaces, buffers, defaults") {
    flat::mesh m{.id = 42, .surfaces = {test::make_surface(1, 0, 10), test::make_surface(1, 1, 5)}, .buffers = {9, 8}};
    using A = rtas::mesh_access<flat::mesh>;
    CHECK(A::key(m) == 42);
    REQUIRE(A::surface_count(m) == 2);
    CHECK(A::surface(m, 1).index_address == m.surfaces[1].index_address);
    REQUIRE(A::buffer_count(m) == 2);
    CHECK(A::buffer(m, 1) == 8);
    CHECK(A::triangle_estimate(m) == 15);
    CHECK(A::byte_estimate(m) == 15 * rtas::default_bytes_per_triangle);
    CHECK_FALSE(A::deformable(m));
    m.deformable = true;
    CHECK(A::deformable(m));
    CHECK(A::validate(m).has_value());
}

TEST_CASE("detected mesh: optional estimate members override the defaults; missing buffers mean none") {
    rich_mesh m;
    m.surfaces = {test::make_surface(0, 0, 3)};
    using A = rtas::mesh_access<rich_mesh>;
    CHECK(A::key(m) == 7);
    CHECK(A::triangle_estimate(m) == 99);
    CHECK(A::byte_estimate(m) == 12345);
    CHECK(A::deformable(m));
    CHECK(A::buffer_count(m) == 0);
    CHECK(A::buffer(m, 0) == 0);
}

TEST_CASE("mesh_traits::name: detected from a string member, specialised from outside, empty otherwise") {
    static_assert(std::is_same_v<decltype(rtas::mesh_access<named_mesh>::name(std::declval<const named_mesh&>())),
                                 std::string_view>);
    named_mesh n{.surfaces = {}, .name = "rock_01"};
    CHECK(rtas::mesh_access<named_mesh>::name(n) == "rock_01");
    n.name = "boulder";
    CHECK(rtas::mesh_access<named_mesh>::name(n) == "boulder"); // a view of the member, read when asked
    CHECK(rtas::mesh_access<literal_named_mesh>::name(literal_named_mesh{}) == "crate");
    CHECK(rtas::mesh_access<outside_named>::name(outside_named{}) == "terrain tile");
    // No name, or a `name` that is not a string: the BLAS is named by its key.
    static_assert(!has_name_trait<int_named_mesh> && has_name_trait<named_mesh> && has_name_trait<literal_named_mesh>);
    CHECK(rtas::mesh_access<int_named_mesh>::name(int_named_mesh{}).empty());
    CHECK(rtas::mesh_access<rich_mesh>::name(rich_mesh{}).empty());
    CHECK(rtas::mesh_access<seedlike::MeshAsset>::name(*test::seed_family::make_mesh(1, 1, 1)).empty());
}

TEST_CASE("mesh_traits::bounds: detected from an aabb member, specialised from outside, empty otherwise") {
    const auto b = rtas::mesh_access<boxed_mesh>::bounds(boxed_mesh{});
    CHECK((b.lo[1] == -2.0f && b.hi[2] == 3.0f));
    CHECK(rtas::mesh_access<outside_boxed>::bounds(outside_boxed{}).hi[0] == 4.0f);
    CHECK(rtas::mesh_access<named_mesh>::bounds(named_mesh{}).empty()); // no bounds: instances count as points
    CHECK(rtas::mesh_access<outside_named>::bounds(outside_named{}).empty());
}

TEST_CASE("specialised mesh (seed shape): surfaces computed like the seed, validate hook runs") {
    auto m = test::seed_family::make_mesh(3, 2, 4);
    using A = rtas::mesh_access<seedlike::MeshAsset>;
    static_assert(!A::keyed);
    REQUIRE(A::surface_count(*m) == 2);
    const rtas::surface_desc s = A::surface(*m, 1);
    CHECK(s.vertex_address == m->meshBuffers.vertexBufferAddress);
    CHECK(s.vertex_stride == 64);
    CHECK(s.vertex_format == VK_FORMAT_R32G32B32_SFLOAT);
    CHECK(s.index == rtas::index_type::u32);
    CHECK(s.index_address == m->meshBuffers.indexBufferAddress + 12 * 4); // base + firstIndex * 4
    CHECK(s.triangle_count == 4);
    CHECK(s.opaque);
    CHECK(A::buffer_count(*m) == 2);
    CHECK(A::buffer(*m, 0) == m->meshBuffers.vertexBuffer.buffer);
    CHECK(A::validate(*m).has_value());
    test::seed_family::make_invalid(m);
    const rtas::result<void> v = A::validate(*m);
    CHECK(v.code() == rtas::errc::out_of_range);
}

TEST_CASE("specialised mesh (third-party class): key and byte estimate from outside") {
    auto g = test::ext_family::make_mesh(5, 3, 2);
    using A = rtas::mesh_access<ext::Geometry>;
    CHECK(A::key(*g) == 0xE000'0005ull);
    CHECK(A::byte_estimate(*g) == 3000);
    CHECK(A::triangle_estimate(*g) == 6);
    CHECK(A::buffer(*g, 0) == g->Buffer());
}

TEST_CASE_TEMPLATE("draw access: objects, mesh, transform and per-object defaults", F, RTAS_TEST_FAMILIES) {
    typename F::context dc;
    auto m = F::make_mesh(1, 2, 3);
    F::place(dc, m, test::translation(1, 2, 3), 5);
    using D = rtas::draw_access<typename F::context>;
    std::size_t n = 0;
    for (const auto& o : D::objects(dc)) {
        ++n;
        const rtas::transform3x4 t = D::transform(o);
        CHECK(t.m[0][3] == 1.0f);
        CHECK(t.m[1][3] == 2.0f);
        CHECK(t.m[2][3] == 3.0f);
        CHECK(t.m[0][0] == 1.0f);
        CHECK(t.m[1][0] == 0.0f);
        CHECK(D::mask(o) == 0xFF);
        CHECK(D::flags(o) == VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR);
        CHECK(D::sbt_offset(o) == 0);
        CHECK(D::custom_index(o) == (F::has_custom_index ? 5u : 0u));
        const auto& mesh_ref = D::mesh_of(o);
        const typename F::mesh* mp = nullptr;
        if constexpr (std::is_pointer_v<std::remove_cvref_t<decltype(mesh_ref)>>) mp = mesh_ref;
        else if constexpr (requires { mesh_ref.get(); }) mp = mesh_ref.get();
        else mp = &mesh_ref;
        CHECK(mp == m.get());
    }
    // The seed emits one render object per surface; the others one per placement.
    CHECK(n == (std::is_same_v<F, test::seed_family> ? 2u : 1u));
}

TEST_CASE("glm adapter: transform[row][col] = m[col][row] for rows 0..2") {
    glm::mat4 m = glm::translate(glm::mat4(1.0f), glm::vec3(4, 5, 6));
    m = glm::rotate(m, 0.7f, glm::vec3(0, 1, 0));
    m = glm::scale(m, glm::vec3(2, 3, 4));
    const rtas::transform3x4 t = rtas::to_transform(m);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 4; ++c) CHECK(t.m[r][c] == m[c][r]);
    CHECK(t.m[0][3] == 4.0f);
    CHECK(t.m[1][3] == 5.0f);
    CHECK(t.m[2][3] == 6.0f);
    // Applying the 3x4 to a point equals glm's m * p.
    const glm::vec4 p(1.5f, -2.0f, 0.25f, 1.0f);
    const glm::vec4 q = m * p;
    for (int r = 0; r < 3; ++r) {
        const float v = t.m[r][0] * p.x + t.m[r][1] * p.y + t.m[r][2] * p.z + t.m[r][3];
        CHECK(v == doctest::Approx(q[r]).epsilon(1e-6));
    }
}

TEST_CASE("transform adapters: float[12], float[3][4], std::array and VkTransformMatrixKHR are row-major") {
    float a[12];
    for (int i = 0; i < 12; ++i) a[i] = float(i);
    const rtas::transform3x4 t = rtas::to_transform(a);
    CHECK(t.m[1][2] == 6.0f);
    CHECK(t.m[2][3] == 11.0f);
    std::array<float, 12> b{};
    std::memcpy(b.data(), a, sizeof a);
    const rtas::transform3x4 tb = rtas::to_transform(b);
    CHECK(std::memcmp(&t, &tb, sizeof t) == 0);
    VkTransformMatrixKHR v;
    std::memcpy(&v, a, sizeof a);
    const rtas::transform3x4 tv = rtas::to_transform(v);
    CHECK(std::memcmp(&t, &tv, sizeof t) == 0);
    CHECK(rtas::index_size(rtas::index_type::u16) == 2);
    CHECK(rtas::index_size(rtas::index_type::u32) == 4);
    CHECK(rtas::index_size(rtas::index_type::none) == 0);
}
