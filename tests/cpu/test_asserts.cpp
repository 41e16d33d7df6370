// Programmer errors that rtas catches with RTAS_ASSERT, proved with an RTAS_ASSERT that counts instead of aborting
// (the engine may route RTAS_ASSERT anywhere, config.hpp): each misuse is reported, and what rtas does with the
// assert compiled out is defined behaviour, never a crash.
#include <cstddef>

namespace test {
inline std::size_t assert_failures = 0;
} // namespace test
#define RTAS_ASSERT(cond, msg) ((cond) ? (void)0 : (void)++test::assert_failures)

#include <doctest/doctest.h>

#include <memory>
#include <string>
#include <utility>

#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/result.hpp"

TEST_CASE("result<T>::error() on a value asserts and answers a static 'no error', never null") {
    test::assert_failures = 0;
    rtas::result<int> r = 42;
    const rtas::error& e = r.error();
    CHECK(test::assert_failures == 1);
    CHECK(e.code == rtas::errc::ok);
    CHECK(e.message == "no error");
    rtas::error moved = std::move(r).error();
    CHECK(test::assert_failures == 2);
    CHECK(moved.code == rtas::errc::ok);
    CHECK(r.value() == 42); // the value is untouched
    // An error still moves out whole.
    rtas::result<int> bad = rtas::make_error(rtas::errc::not_found, "gone");
    CHECK(std::move(bad).error().message == "gone");
    CHECK(test::assert_failures == 2);
}

namespace {
struct payload {
    int id = 0;
};
struct no_retire {
    void operator()(payload&&) const {}
};
} // namespace

TEST_CASE("keys of two mesh types never share a BLAS: an error, and an assert in debug builds") {
    test::assert_failures = 0;
    rtas::basic_blas_cache<payload> c;
    flat::mesh m{.id = 800, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    ext::Geometry terrain(800, {test::make_surface(1, 0, 2)}, 7);
    auto a = c.request(m, 1, no_retire{});
    REQUIRE(a);
    CHECK(test::assert_failures == 0);
    auto b = c.request(terrain, 1, no_retire{});
    CHECK(test::assert_failures == 1);
    REQUIRE_FALSE(b); // never the Mesh's BLAS for the TerrainTile
    CHECK(b.code() == rtas::errc::invalid_argument);
    CHECK(b.error().message.find("mesh 800") != std::string::npos);
    CHECK(b.error().message.find("another type") != std::string::npos);
    CHECK(c.size() == 1);
    CHECK(c.request(m, 2, no_retire{})->handle == a->handle); // the owner type still hits
    CHECK(test::assert_failures == 1);
    c.clear(no_retire{});
}

TEST_CASE("a capture submitted under a key of another mesh type is refused the same way; so is other geometry") {
    test::assert_failures = 0;
    rtas::basic_blas_cache<payload> c;
    flat::mesh m{.id = 800, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    REQUIRE(c.request(m, 1, no_retire{}));
    ext::Geometry terrain(800, {test::make_surface(1, 0, 2)}, 7);
    auto captured = rtas::capture_mesh(terrain);
    REQUIRE(captured);
    auto b = c.request(std::move(*captured), 1, no_retire{});
    CHECK(test::assert_failures == 1);
    CHECK(b.code() == rtas::errc::invalid_argument);
    CHECK(b.error().message.find("another type") != std::string::npos);
    CHECK(c.size() == 1);
    flat::mesh other{.id = 800, .surfaces = {test::make_surface(2, 0, 4)}, .buffers = {}};
    auto moved = rtas::capture_mesh(other);
    REQUIRE(moved);
    CHECK(c.request(std::move(*moved), 2, no_retire{})); // a hit: answered, and the assert names the misuse
    CHECK(test::assert_failures == 2);
    c.clear(no_retire{});
}

TEST_CASE("the same key with different geometry is caught under RTAS_ASSERT; copies and deformations are not") {
    test::assert_failures = 0;
    rtas::basic_blas_cache<payload> c;
    flat::mesh m{.id = 5, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    REQUIRE(c.request(m, 1, no_retire{}));
    flat::mesh copy = m;
    REQUIRE(c.request(copy, 1, no_retire{}));
    CHECK(test::assert_failures == 0);
    flat::mesh other = m;
    other.surfaces[0].vertex_address += 1 << 12; // another buffer under the same key
    CHECK(c.request(other, 2, no_retire{})); // release builds answer the cached entry
    CHECK(test::assert_failures == 1);
    // A deformable mesh may move its vertices (refits); only its topology is hashed.
    flat::mesh soft{.id = 6, .surfaces = {test::make_surface(2, 0, 4)}, .buffers = {}, .deformable = true};
    REQUIRE(c.request(soft, 1, no_retire{}));
    soft.surfaces[0].vertex_address += 1 << 12;
    REQUIRE(c.request(soft, 2, no_retire{}));
    CHECK(test::assert_failures == 1);
    soft.surfaces[0].triangle_count = 3;
    REQUIRE(c.request(soft, 3, no_retire{}));
    CHECK(test::assert_failures == 2);
    c.clear(no_retire{});
}

TEST_CASE("a mesh without a key whose address equals a keyed mesh's key is the type clash, never a removal") {
    test::assert_failures = 0;
    rtas::basic_blas_cache<payload> c;
    auto anon = std::make_shared<seedlike::MeshAsset>();
    anon->surfaces = {{0, 3}};
    anon->meshBuffers.vertexBufferAddress = test::vertex_address_of(1);
    anon->meshBuffers.indexBufferAddress = test::index_address_of(1);
    anon->vertexCount = anon->indexCount = 3;
    flat::mesh keyed{.id = rtas::detail::pointer_key(anon.get()), .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    auto k = c.request(keyed, 1, no_retire{});
    REQUIRE(k);
    REQUIRE(c.mark_built(k->handle, payload{1}, 0x5000, 100));
    int retired = 0;
    auto count = [&](payload&&) { ++retired; };
    auto a = c.request(anon, 2, count);
    CHECK(test::assert_failures == 1);
    CHECK(a.code() == rtas::errc::invalid_argument);
    CHECK(retired == 0); // the keyed mesh keeps its BLAS
    CHECK(c.contains(k->handle));
    auto captured = rtas::capture_mesh(anon);
    REQUIRE(captured);
    CHECK(c.request(std::move(*captured), 2, count).code() == rtas::errc::invalid_argument);
    CHECK(test::assert_failures == 2);
    CHECK(retired == 0);
    CHECK(c.contains(k->handle));
    c.clear(no_retire{});
}
