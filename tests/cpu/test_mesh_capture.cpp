// mesh_capture.hpp and blas_cache::request(captured_mesh&&): a capture holds what the cache would capture itself,
// is checked by the same validator, and submitting it gives the same entry as requesting the mesh. Typed over the
// three families of test_types.hpp.
#include <doctest/doctest.h>

#include <memory>
#include <string>
#include <vector>

#include "cpu/test_types.hpp"
#include "support/named_meshes.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/mesh_capture.hpp"

namespace {
struct payload {
    int id = 0;
};
struct retire_log {
    std::vector<int> ids;
    void operator()(payload&& p) { ids.push_back(p.id); }
};
using cache = rtas::basic_blas_cache<payload>;
} // namespace
using rtas_test::named_tile;
using rtas_test::plain_tile;

TEST_CASE("mesh_traits::name is copied at capture and kept by the entry; a reused slot forgets it") {
    named_tile rock{1, {test::make_surface(1, 0, 4)}, "rock"};
    auto c = rtas::capture_mesh(rock);
    REQUIRE(c);
    CHECK(c->debug_name == "rock");
    rock.name = "renamed after capture";
    CHECK(c->debug_name == "rock"); // a copy: the mesh is not read again
    cache k;
    retire_log r;
    auto direct = k.request(named_tile{2, {test::make_surface(1, 1, 4)}, "crate"}, 1, r);
    REQUIRE(direct);
    CHECK(k.get(direct->handle)->debug_name == "crate");
    auto submitted = k.request(std::move(*c), 1, r);
    REQUIRE(submitted);
    CHECK(k.get(submitted->handle)->debug_name == "rock");
    // The freed slot's strings are reused by the next entry, which has no name.
    k.remove_key(2, r);
    auto plain = k.request(plain_tile{3, {test::make_surface(1, 2, 4)}}, 2, r);
    REQUIRE(plain);
    CHECK(k.get(plain->handle)->debug_name.empty());
    k.clear(r);
}

TEST_CASE_TEMPLATE("a capture holds the mesh's surfaces, buffers and estimates, as a request would capture them", F, RTAS_TEST_FAMILIES) {
    auto m = F::make_mesh(3, 2, 5);
    auto c = rtas::capture_mesh(F::arg(m));
    REQUIRE(c);
    CHECK(c->by_pointer == !F::keyed);
    CHECK(c->owner.expired() == F::keyed); // only a mesh identified by address is remembered (weakly)
    CHECK(c->surfaces.size() == 2);
    CHECK(c->triangle_estimate == 10);

    cache direct;
    retire_log r;
    auto want = direct.request(F::arg(m), 1, r);
    REQUIRE(want);
    const auto& e = *direct.get(want->handle);
    CHECK(c->key == e.key);
    CHECK(c->buffers == e.buffers);
    CHECK(c->byte_estimate == e.byte_estimate);
    CHECK(c->geometry_hash == e.geometry_hash);
    CHECK(c->name() == e.name());
    for (std::size_t s = 0; s < 2; ++s) {
        CHECK(c->surfaces[s].vertex_address == e.surfaces[s].vertex_address);
        CHECK(c->surfaces[s].index_address == e.surfaces[s].index_address);
        CHECK(c->surfaces[s].triangle_count == e.surfaces[s].triangle_count);
    }

    cache submitted;
    auto got = submitted.request(std::move(*c), 1, r);
    REQUIRE(got);
    CHECK(got->queued_now);
    CHECK(got->state == rtas::blas_state::queued);
    CHECK(got->triangles == want->triangles);
    CHECK(submitted.get(got->handle)->surfaces.size() == 2);
    // The mesh requested directly afterwards is the same entry.
    auto again = submitted.request(F::arg(m), 2, r);
    REQUIRE(again);
    CHECK_FALSE(again->queued_now);
    CHECK(again->handle == got->handle);
    direct.clear(r);
    submitted.clear(r);
}

TEST_CASE_TEMPLATE("an invalid mesh fails its capture with the request's own error; nothing is captured", F, RTAS_TEST_FAMILIES) {
    auto m = F::make_mesh(4, 2, 3);
    F::make_invalid(m);
    cache c;
    retire_log r;
    auto direct = c.request(F::arg(m), 1, r);
    auto captured = rtas::capture_mesh(F::arg(m), c.capture_rules());
    REQUIRE_FALSE(direct);
    REQUIRE_FALSE(captured);
    CHECK(captured.code() == direct.code());
    CHECK(captured.error().message == direct.error().message);
    CHECK(c.empty());
}

TEST_CASE_TEMPLATE("submission checks the capture again against the cache's limits", F, RTAS_TEST_FAMILIES) {
    auto m = F::make_mesh(5, 2, 3);
    auto loose = rtas::capture_mesh(F::arg(m)); // default rules: counts unchecked
    REQUIRE(loose);
    cache strict(rtas::blas_cache_create_info{.limits = {.max_primitive_count = 4}});
    CHECK_FALSE(rtas::capture_mesh(F::arg(m), strict.capture_rules())); // 6 triangles > 4
    retire_log r;
    auto got = strict.request(std::move(*loose), 1, r);
    REQUIRE_FALSE(got);
    CHECK(got.code() == rtas::errc::capacity_exceeded);
    CHECK(got.error().message.find(rtas::capture_mesh(F::arg(m))->name()) == 0); // names the mesh
    CHECK(strict.empty());

    cache few(rtas::blas_cache_create_info{.max_surfaces_per_mesh = 1});
    auto two = rtas::capture_mesh(F::arg(m));
    REQUIRE(two);
    CHECK(few.request(std::move(*two), 1, r).code() == rtas::errc::out_of_range);
    CHECK(few.empty());
}

TEST_CASE("a mesh without a key captured by shared_ptr: dead before submission is not_found, and ABA is caught") {
    using F = test::seed_family;
    cache c;
    retire_log r;
    auto old_mesh = F::make_mesh(6, 1, 2);
    auto dead = rtas::capture_mesh(old_mesh);
    REQUIRE(dead);
    old_mesh.reset();
    auto refused = c.request(std::move(*dead), 1, r);
    CHECK(refused.code() == rtas::errc::not_found);
    CHECK(c.empty());

    // An entry of a dead mesh at an address that a live, newly captured mesh now has: the old entry goes.
    auto first = F::make_mesh(7, 1, 2);
    auto h = c.request(first, 1, r)->handle;
    REQUIRE(c.mark_building(h));
    REQUIRE(c.mark_built(h, payload{7}, 0x7000, 64));
    std::weak_ptr<F::mesh> watch = first;
    const std::uint64_t first_key = cache::pointer_key(first.get());
    first.reset();
    REQUIRE(watch.expired());
    // Place a new mesh at the freed address by capturing a copy whose key is forced to it (a real reuse of the
    // address is what test_blas_cache checks; here the cache sees exactly that situation).
    auto second = F::make_mesh(8, 1, 2);
    auto cap = rtas::capture_mesh(second);
    REQUIRE(cap);
    cap->key = first_key;
    auto got = c.request(std::move(*cap), 2, r);
    REQUIRE(got);
    CHECK(got->queued_now);
    CHECK(got->handle != h);
    CHECK_FALSE(c.contains(h));
    CHECK(r.ids == std::vector<int>{7}); // the dead mesh's BLAS was retired
    c.clear(r);
}
