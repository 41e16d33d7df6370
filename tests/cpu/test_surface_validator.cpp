// surface_validator.hpp: the one rule set for surfaces, shared by the cache (at request time) and the builder; the
// cache rejects at request() everything the builder would, with errors that name the mesh.
#include <doctest/doctest.h>

#include <memory>
#include <string>
#include <vector>

#include "cpu/test_cache.hpp"
#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/surface_validator.hpp"

namespace {
using test::cache;
using test::no_retire;

bool contains(const std::string& s, const char* what) { return s.find(what) != std::string::npos; }
} // namespace

TEST_CASE("the mandatory vertex formats are exactly the spec's six; others need the device's word") {
    using rtas::vertex_formats;
    int mandatory = 0;
    for (const auto& f : vertex_formats) mandatory += f.mandatory;
    CHECK(mandatory == 6);
    const rtas::surface_limits none{};
    for (VkFormat f : {VK_FORMAT_R32G32_SFLOAT, VK_FORMAT_R32G32B32_SFLOAT, VK_FORMAT_R16G16_SFLOAT,
                       VK_FORMAT_R16G16B16A16_SFLOAT, VK_FORMAT_R16G16_SNORM, VK_FORMAT_R16G16B16A16_SNORM})
        CHECK(none.supports(f));
    CHECK_FALSE(none.supports(VK_FORMAT_R32G32B32A32_SFLOAT)); // not mandatory (the old list claimed it was)
    CHECK_FALSE(none.supports(VK_FORMAT_R8G8B8A8_UNORM));
    CHECK_FALSE(none.supports(VK_FORMAT_UNDEFINED));
    rtas::surface_limits more{};
    more.vertex_format_mask |= 1u << rtas::vertex_format_index(VK_FORMAT_R32G32B32A32_SFLOAT);
    CHECK(more.supports(VK_FORMAT_R32G32B32A32_SFLOAT));
}

TEST_CASE("validator: each rule, its errc, and a message that names what it was given") {
    const rtas::surface_validator v({.max_geometry_count = 2, .max_primitive_count = 100});
    const rtas::surface_desc ok = test::make_surface(0, 0, 4);
    auto one = [&](auto mutate) {
        rtas::surface_desc d = ok;
        mutate(d);
        const rtas::surface_desc two[] = {ok, d};
        return v.check(two, "mesh 800");
    };
    struct expect {
        rtas::errc code;
        const char* what;
    };
    auto check = [&](auto mutate, expect x) {
        auto r = one(mutate);
        REQUIRE_FALSE(r);
        CHECK(r.code() == x.code);
        CAPTURE(r.error().message);
        CHECK(contains(r.error().message, "mesh 800, surface 1: "));
        CHECK(contains(r.error().message, x.what));
    };
    CHECK(v.check(std::span(&ok, 1), "mesh 800"));
    check([](auto& d) { d.index = static_cast<rtas::index_type>(9); }, {rtas::errc::invalid_argument, "index type 9"});
    // The enum is checked first, even on a surface the builder would skip.
    check([](auto& d) { d.index = static_cast<rtas::index_type>(3); d.triangle_count = 0; },
          {rtas::errc::invalid_argument, "index type 3"});
    check([](auto& d) { d.vertex_stride = 6; }, {rtas::errc::invalid_argument, "vertex_stride 6"});
    check([](auto& d) { d.vertex_stride = 1ull << 33; }, {rtas::errc::invalid_argument, "exceeds 2^32-1"});
    check([](auto& d) { d.vertex_address += 2; }, {rtas::errc::invalid_argument, "component size 4"});
    check([](auto& d) { d.vertex_address = 0; }, {rtas::errc::invalid_argument, "vertex_address is 0"});
    check([](auto& d) { d.vertex_stride = 0; }, {rtas::errc::invalid_argument, "vertex_stride is 0"});
    check([](auto& d) { d.vertex_format = VK_FORMAT_R8G8B8A8_UNORM; }, {rtas::errc::unsupported, "vertex_format 37"});
    check([](auto& d) { d.vertex_format = VK_FORMAT_R32G32B32A32_SFLOAT; }, {rtas::errc::unsupported, "vertex_format"});
    check([](auto& d) { d.vertex_format = VK_FORMAT_UNDEFINED; }, {rtas::errc::invalid_argument, "not an acceleration"});
    check([](auto& d) { d.index_address = 0; }, {rtas::errc::invalid_argument, "index_address is 0"});
    check([](auto& d) { d.index_address += 2; }, {rtas::errc::invalid_argument, "index size 4"});
    check([](auto& d) { d.index = rtas::index_type::none; d.max_vertex = 5; }, {rtas::errc::out_of_range, "max_vertex"});
    // Half-float positions: 2-byte components, so stride 6 and a 2-aligned address are fine.
    CHECK(one([](auto& d) { d.vertex_format = VK_FORMAT_R16G16B16A16_SFLOAT; d.vertex_stride = 6; d.vertex_address += 2; }));
    // Per-BLAS limits.
    const rtas::surface_desc three[] = {ok, ok, ok};
    CHECK(v.check(three, "mesh 800").code() == rtas::errc::capacity_exceeded);
    rtas::surface_desc big = ok;
    big.triangle_count = 101;
    big.max_vertex = 1000;
    auto over = v.check(std::span(&big, 1), "mesh 800");
    CHECK(over.code() == rtas::errc::capacity_exceeded);
    CHECK(contains(over.error().message, "maxPrimitiveCount 100"));
    CHECK(v.check(std::span<const rtas::surface_desc>{}, "mesh 800").code() == rtas::errc::invalid_argument);
    rtas::surface_desc empty = ok;
    empty.triangle_count = 0;
    CHECK(contains(v.check(std::span(&empty, 1), "mesh 800").error().message, "no triangles"));
}

TEST_CASE("validator: find() names the rule and the surface without formatting; explain() gives check()'s error") {
    const rtas::surface_validator v({.max_geometry_count = 2, .max_primitive_count = 100});
    const rtas::surface_desc ok = test::make_surface(0, 0, 4);
    using rule = rtas::surface_rule;
    auto at_1 = [&](auto mutate, rule expected) {
        rtas::surface_desc d = ok;
        mutate(d);
        const rtas::surface_desc two[] = {ok, d};
        const rtas::surface_fault f = v.find(two);
        CHECK(static_cast<bool>(f));
        CHECK(f.rule == expected);
        CHECK(f.surface == 1);
        const auto checked = v.check(two, "mesh 800");
        REQUIRE_FALSE(checked);
        const rtas::error e = v.explain(f, two, "mesh 800");
        CHECK(e.code == checked.code());
        CHECK(e.message == checked.error().message);
    };
    at_1([](auto& d) { d.index = static_cast<rtas::index_type>(9); }, rule::index_type);
    at_1([](auto& d) { d.vertex_format = VK_FORMAT_UNDEFINED; }, rule::vertex_format);
    at_1([](auto& d) { d.vertex_format = VK_FORMAT_R8G8B8A8_UNORM; }, rule::vertex_format_unsupported);
    at_1([](auto& d) { d.vertex_address = 0; }, rule::vertex_address_null);
    at_1([](auto& d) { d.vertex_address += 2; }, rule::vertex_address_alignment);
    at_1([](auto& d) { d.vertex_stride = 0; }, rule::vertex_stride_zero);
    at_1([](auto& d) { d.vertex_stride = 6; }, rule::vertex_stride_alignment);
    at_1([](auto& d) { d.vertex_stride = 1ull << 33; }, rule::vertex_stride_range);
    at_1([](auto& d) { d.index = rtas::index_type::none; d.max_vertex = 5; }, rule::max_vertex);
    at_1([](auto& d) { d.index_address = 0; }, rule::index_address_null);
    at_1([](auto& d) { d.index_address += 2; }, rule::index_address_alignment);
    // Per-BLAS rules, once every surface passed.
    const rtas::surface_desc three[] = {ok, ok, ok};
    CHECK(v.find(three).rule == rule::geometry_count);
    CHECK(v.explain(v.find(three), three, "x").message == v.check(three, "x").error().message);
    rtas::surface_desc big = ok;
    big.triangle_count = 101;
    big.max_vertex = 1000;
    CHECK(v.find(std::span(&big, 1)).rule == rule::primitive_count);
    CHECK(v.find(std::span<const rtas::surface_desc>{}).rule == rule::no_surfaces);
    rtas::surface_desc empty = ok;
    empty.triangle_count = 0;
    CHECK(v.find(std::span(&empty, 1)).rule == rule::no_triangles);
    // A valid BLAS: no fault, and the surface-only rules pass a surface without triangles.
    CHECK_FALSE(v.find(std::span(&ok, 1)));
    CHECK(v.find(empty) == rule::none);
    static_assert(rtas::surface_validator{}.find(rtas::surface_desc{}) == rule::none, "find() is usable in constant expressions");
}

TEST_CASE("cache: a corrupt index_type is an error, not a division by zero") {
    cache c;
    flat::mesh m{.id = 5, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    m.surfaces[0].index = static_cast<rtas::index_type>(200);
    auto r = c.request(m, 1, no_retire{});
    CHECK(r.code() == rtas::errc::invalid_argument);
    CHECK(contains(r.error().message, "mesh 5, surface 0: index type 200"));
    CHECK(c.empty());
}

TEST_CASE("cache: request() rejects what the builder would, with the device's limits, naming the mesh") {
    cache c({.limits = {.max_geometry_count = 4, .max_primitive_count = 64}});
    auto reject = [&](auto mutate, rtas::errc code) {
        flat::mesh m{.id = 800, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
        mutate(m.surfaces[0]);
        auto r = c.request(m, 1, no_retire{});
        CHECK(r.code() == code);
        CHECK(contains(r.error().message, "mesh 800"));
        CHECK(c.empty());
    };
    reject([](auto& d) { d.vertex_stride = 6; }, rtas::errc::invalid_argument);
    reject([](auto& d) { d.vertex_address += 1; }, rtas::errc::invalid_argument);
    reject([](auto& d) { d.vertex_format = VK_FORMAT_R8G8B8A8_UNORM; }, rtas::errc::unsupported);
    reject([](auto& d) { d.vertex_stride = 1ull << 33; }, rtas::errc::invalid_argument);
    reject([](auto& d) { d.triangle_count = 65; d.max_vertex = 1000; }, rtas::errc::capacity_exceeded);
    // The limits can be replaced later (the manager hands over the builder's once it exists).
    rtas::surface_limits more = c.validator().limits();
    more.vertex_format_mask |= 1u << rtas::vertex_format_index(VK_FORMAT_R8G8B8A8_UNORM);
    c.set_surface_limits(more);
    flat::mesh bytes{.id = 801, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    bytes.surfaces[0].vertex_format = VK_FORMAT_R8G8B8A8_UNORM;
    CHECK(c.request(bytes, 1, no_retire{}));
    // A mesh without a key is named by its address.
    auto seed = test::seed_family::make_mesh(1, 1, 2);
    seed->meshBuffers.vertexBufferAddress += 1;
    auto r = c.request(seed, 1, no_retire{});
    REQUIRE_FALSE(r);
    CHECK(contains(r.error().message, "mesh 0x"));
    c.clear(no_retire{});
}
