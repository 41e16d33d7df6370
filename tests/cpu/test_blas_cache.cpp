// blas_cache.hpp: identity, state machine, stale handles, removal, bad input, policies, allocation-free hits.
#include <doctest/doctest.h>

#include <vector>

#include "cpu/alloc_counter.hpp"
#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"

namespace {
struct payload {
    int id = 0;
    std::unique_ptr<int> token = std::make_unique<int>(0); // move-only, like a real backend object
};
struct retire_log {
    std::vector<int> ids;
    void operator()(payload&& p) { ids.push_back(p.id); }
};
using cache = rtas::basic_blas_cache<payload>;
using lru_cache = rtas::basic_blas_cache<payload, rtas::lru_policy>;

template <class C>
void build(C& c, rtas::blas_handle h, int id, std::uint64_t bytes = 100) {
    REQUIRE(c.mark_building(h));
    payload p{id};
    REQUIRE(c.mark_built(h, std::move(p), 0x1000u * std::uint64_t(id), bytes));
}
} // namespace

TEST_CASE_TEMPLATE("request: miss queues once, hit answers the same handle, built answers the address", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(1, 3, 4);
    auto a = c.request(F::arg(m), 1, r);
    REQUIRE(a);
    CHECK(a->queued_now);
    CHECK(a->state == rtas::blas_state::queued);
    CHECK_FALSE(a->ready());
    CHECK(a->device_address == 0);
    CHECK(a->triangles == 12);
    auto b = c.request(F::arg(m), 2, r);
    REQUIRE(b);
    CHECK_FALSE(b->queued_now);
    CHECK(b->handle == a->handle);
    const auto* e = c.get(a->handle);
    REQUIRE(e);
    REQUIRE(e->surfaces.size() == 3);
    CHECK(e->surfaces[2].index_address == rtas::mesh_access<typename F::mesh>::surface(*m, 2).index_address);
    CHECK(e->buffers.size() >= 1);
    CHECK(e->last_used == 2);
    build(c, a->handle, 7, 500);
    auto d = c.request(F::arg(m), 3, r);
    REQUIRE(d);
    CHECK(d->ready());
    CHECK(d->device_address == 0x7000);
    CHECK(rtas::blas_ref(*d).address == 0x7000);
    CHECK(c.resident_bytes() == 500);
    c.clear(r);
    CHECK(r.ids == std::vector<int>{7});
}

TEST_CASE_TEMPLATE("captured descs: the entry keeps request-time surfaces after the mesh changes or dies", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(2, 2, 4);
    const rtas::surface_desc before = rtas::mesh_access<typename F::mesh>::surface(*m, 1);
    auto a = c.request(F::arg(m), 1, r);
    REQUIRE(a);
    const std::uint64_t vb = F::vertex_buffer(m);
    m.reset(); // the mesh is gone; the cache must never dereference it
    const auto* e = c.get(a->handle);
    REQUIRE(e);
    CHECK(e->surfaces[1].index_address == before.index_address);
    CHECK(c.remove_by_buffer(vb, r) == 1);
    CHECK(c.get(a->handle) == nullptr);
    CHECK(c.empty());
}

TEST_CASE_TEMPLATE("bad input: error code and message, cache untouched", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto good = F::make_mesh(1, 1, 1);
    REQUIRE(c.request(F::arg(good), 1, r));
    auto bad = F::make_mesh(2, 2, 3);
    F::make_invalid(bad);
    auto res = c.request(F::arg(bad), 1, r);
    REQUIRE_FALSE(res);
    CHECK((res.code() == rtas::errc::invalid_argument || res.code() == rtas::errc::out_of_range));
    CHECK_FALSE(res.error().message.empty());
    CHECK(c.size() == 1);
    auto empty = F::make_mesh(3, 0, 1);
    auto res2 = c.request(F::arg(empty), 1, r);
    CHECK(res2.code() == rtas::errc::invalid_argument);
    CHECK(c.size() == 1);
}

TEST_CASE("bad input: each surface check") {
    cache c;
    retire_log r;
    auto check = [&](auto mutate, rtas::errc want) {
        flat::mesh m{.id = 1, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
        mutate(m.surfaces[0]);
        auto res = c.request(m, 1, r);
        CHECK(res.code() == want);
        CHECK(c.empty());
    };
    check([](rtas::surface_desc& s) { s.vertex_address = 0; }, rtas::errc::invalid_argument);
    check([](rtas::surface_desc& s) { s.vertex_stride = 0; }, rtas::errc::invalid_argument);
    check([](rtas::surface_desc& s) { s.index_address = 0; }, rtas::errc::invalid_argument);
    check([](rtas::surface_desc& s) { s.index_address += 2; }, rtas::errc::invalid_argument);
    check([](rtas::surface_desc& s) { s.vertex_format = VK_FORMAT_UNDEFINED; }, rtas::errc::invalid_argument);
    check([](rtas::surface_desc& s) { s.triangle_count = 0; }, rtas::errc::invalid_argument); // no triangles at all
    check([](rtas::surface_desc& s) { s.index = rtas::index_type::none; s.max_vertex = 5; }, rtas::errc::out_of_range);
    // u16 indices need 2-byte alignment only.
    flat::mesh ok{.id = 2, .surfaces = {test::make_surface(0, 0, 4)}, .buffers = {}};
    ok.surfaces[0].index = rtas::index_type::u16;
    ok.surfaces[0].index_address += 2;
    CHECK(c.request(ok, 1, r));
    rtas::basic_blas_cache<payload> small({.max_surfaces_per_mesh = 2});
    flat::mesh many{.id = 3, .surfaces = {test::make_surface(0, 0, 1), test::make_surface(0, 1, 1), test::make_surface(0, 2, 1)}, .buffers = {}};
    CHECK(small.request(many, 1, r).code() == rtas::errc::out_of_range);
    const flat::mesh* null_mesh = nullptr;
    CHECK(c.request(null_mesh, 1, r).code() == rtas::errc::invalid_argument);
}

TEST_CASE("stable id: copies with the same id share one entry") {
    cache c;
    retire_log r;
    auto m = test::flat_family::make_mesh(1, 2, 2);
    flat::mesh copy = *m;
    auto a = c.request(*m, 1, r);
    auto b = c.request(copy, 1, r);
    auto p = c.request(&copy, 1, r);
    REQUIRE((a && b && p));
    CHECK(a->queued_now);
    CHECK_FALSE(b->queued_now);
    CHECK(a->handle == b->handle);
    CHECK(a->handle == p->handle);
    CHECK(c.size() == 1);
    // By shared_ptr, a keyed mesh is still identified by its key.
    auto sp = std::make_shared<flat::mesh>(copy);
    CHECK(c.request(sp, 1, r)->handle == a->handle);
}

TEST_CASE("shared_ptr route: address reuse by a new owner never returns the old BLAS (ABA)") {
    cache c;
    retire_log r;
    auto m = test::seed_family::make_mesh(1, 1, 2);
    auto a = c.request(m, 1, r);
    REQUIRE(a);
    build(c, a->handle, 1);
    seedlike::MeshAsset* addr = m.get();
    // A different owner at the same address: simulate with an aliasing shared_ptr (own control block).
    auto other_owner = std::make_shared<int>(0);
    std::shared_ptr<seedlike::MeshAsset> impostor(other_owner, addr);
    auto b = c.request(impostor, 2, r);
    REQUIRE(b);
    CHECK(b->queued_now);
    CHECK_FALSE(b->ready());
    CHECK(c.get(a->handle) == nullptr); // old handle stale
    CHECK(r.ids == std::vector<int>{1}); // old payload retired
    // The original owner is now the stranger.
    auto d = c.request(m, 3, r);
    REQUIRE(d);
    CHECK(d->queued_now);
    CHECK(c.size() == 1);
    c.clear(r);
}

TEST_CASE("state machine: legal transitions, illegal ones answer errors, stale handles detected") {
    cache c;
    retire_log r;
    auto m = test::flat_family::make_mesh(1, 1, 2);
    auto h = c.request(*m, 1, r)->handle;
    CHECK(c.wants_build(h));
    CHECK(c.mark_failed(h).code() == rtas::errc::invalid_argument); // queued -> failed is not legal
    CHECK(c.mark_compacting(h).code() == rtas::errc::invalid_argument);
    REQUIRE(c.mark_building(h));
    CHECK_FALSE(c.wants_build(h));
    CHECK(c.mark_building(h).code() == rtas::errc::invalid_argument);
    REQUIRE(c.mark_queued(h)); // retry
    REQUIRE(c.mark_building(h));
    payload p{5};
    CHECK(c.mark_built(h, std::move(p), 0, 10).code() == rtas::errc::invalid_argument); // address 0
    CHECK(p.token != nullptr); // not consumed on error
    REQUIRE(c.mark_built(h, std::move(p), 0x5000, 10));
    CHECK(c.get(h)->state == rtas::blas_state::built);
    REQUIRE(c.mark_compacting(h));
    CHECK(c.request(*m, 2, r)->ready()); // compacting is still ready
    payload small{6};
    REQUIRE(c.replace_payload(h, std::move(small), 0x6000, 4, r));
    CHECK(r.ids == std::vector<int>{5});
    CHECK(c.get(h)->state == rtas::blas_state::compacted);
    CHECK(c.get(h)->device_address == 0x6000);
    CHECK(c.resident_bytes() == 4);
    CHECK(c.request(*m, 3, r)->device_address == 0x6000);
    const rtas::blas_handle removed = c.remove(*m, r);
    CHECK(removed == h);
    CHECK(r.ids == std::vector<int>{5, 6});
    CHECK(c.resident_bytes() == 0);
    // Stale everywhere.
    payload late{7};
    CHECK(c.mark_built(h, std::move(late), 0x7000, 1).code() == rtas::errc::stale_handle);
    CHECK(late.token != nullptr);
    CHECK(c.mark_building(h).code() == rtas::errc::stale_handle);
    CHECK(c.touch(h, 4).code() == rtas::errc::stale_handle);
    CHECK(c.get(h) == nullptr);
    CHECK_FALSE(c.contains(h));
    // Re-request: same slot, new generation; the old handle stays stale.
    auto h2 = c.request(*m, 5, r)->handle;
    CHECK(h2.index == h.index);
    CHECK(h2.generation != h.generation);
    CHECK(c.get(h) == nullptr);
    // Failed entries stay failed until removed.
    REQUIRE(c.mark_building(h2));
    REQUIRE(c.mark_failed(h2));
    auto f = c.request(*m, 6, r);
    CHECK(f->state == rtas::blas_state::failed);
    CHECK_FALSE(f->queued_now);
    CHECK(c.remove_key(m->id, r) == h2);
    CHECK_FALSE(c.remove_key(m->id, r).valid());
}

TEST_CASE("remove by pointer never dereferences: a freed mesh pointer is fine") {
    cache c;
    retire_log r;
    auto m = test::seed_family::make_mesh(1, 1, 2);
    auto h = c.request(m, 1, r)->handle;
    build(c, h, 3);
    const seedlike::MeshAsset* raw = m.get();
    m.reset(); // freed
    CHECK(c.remove(raw, r) == h);
    CHECK(r.ids == std::vector<int>{3});
}

TEST_CASE("remove_by_buffer removes exactly the entries capturing that buffer") {
    cache c;
    retire_log r;
    std::vector<std::shared_ptr<flat::mesh>> ms;
    for (int i = 0; i < 5; ++i) ms.push_back(test::flat_family::make_mesh(std::uint64_t(i), 1, 1));
    ms[3]->buffers.push_back(ms[1]->buffers[0]); // mesh 3 also reads mesh 1's vertex buffer
    for (int i = 0; i < 5; ++i) build(c, c.request(*ms[std::size_t(i)], 1, r)->handle, i + 1);
    CHECK(c.remove_by_buffer(ms[1]->buffers[0], r) == 2);
    CHECK(r.ids.size() == 2);
    CHECK(c.size() == 3);
    CHECK_FALSE(c.find(ms[1]->id).valid());
    CHECK_FALSE(c.find(ms[3]->id).valid());
    CHECK(c.find(ms[0]->id).valid());
    CHECK(c.remove_by_buffer(0xDEAD, r) == 0);
    c.clear(r);
    CHECK(r.ids.size() == 5);
}

TEST_CASE("keep_all_policy never evicts") {
    cache c;
    retire_log r;
    auto m = test::flat_family::make_mesh(1, 1, 1);
    build(c, c.request(*m, 1, r)->handle, 1, 1ull << 40);
    CHECK(c.begin_frame(1000, 999, r) == 0);
    CHECK(c.size() == 1);
    c.clear(r);
}

TEST_CASE("lru_policy: evicts least recently used over budget, honours min idle age and pins frames in flight") {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 250, .min_idle_frames = 3});
    retire_log r;
    std::vector<std::shared_ptr<flat::mesh>> ms;
    for (int i = 0; i < 4; ++i) ms.push_back(test::flat_family::make_mesh(std::uint64_t(i), 1, 1));
    for (int i = 0; i < 4; ++i) build(c, c.request(*ms[std::size_t(i)], 10, r)->handle, i + 1, 100);
    CHECK(c.resident_bytes() == 400);
    // Frame 12, completed 11: all idle < 3 frames -> nothing.
    CHECK(c.begin_frame(12, 11, r) == 0);
    // Mesh 0 and 2 used again at frame 12.
    (void)c.request(*ms[0], 12, r);
    (void)c.touch(c.find(ms[2]->id), 12);
    // Frame 13, completed 10: everything was used at frame >= 10 -> pinned (last_used 10 <= 10 is not pinned).
    CHECK(c.begin_frame(13, 9, r) == 0); // last_used 10 > 9: pinned
    // Frame 14, completed 12: 1 and 3 idle for 4 frames: evict the LRU first (mesh 1), then 3 -> 200 <= 250 stops.
    CHECK(c.begin_frame(14, 12, r) == 2);
    CHECK(r.ids == std::vector<int>{2, 4});
    CHECK(c.resident_bytes() == 200);
    // Still over? no. Make budget tiny: 0 and 2 used at 12, pinned until completed >= 12, idle >= 3 at 15.
    c.policy().byte_budget = 0;
    CHECK(c.begin_frame(14, 11, r) == 0); // pinned by frame 12 in flight
    CHECK(c.begin_frame(15, 12, r) == 2);
    CHECK(c.empty());
    // Not-ready entries are never evicted.
    auto q = c.request(*ms[1], 16, r);
    CHECK(c.begin_frame(100, 99, r) == 0);
    CHECK(c.contains(q->handle));
    c.clear(r);
}

TEST_CASE("per-frame path is allocation-free: request hit, find, get, touch, begin_frame") {
    cache c({.initial_capacity = 64});
    retire_log r;
    r.ids.reserve(16);
    std::vector<std::shared_ptr<flat::mesh>> ms;
    auto sm = test::seed_family::make_mesh(99, 2, 2);
    for (int i = 0; i < 32; ++i) ms.push_back(test::flat_family::make_mesh(std::uint64_t(i), 2, 2));
    for (auto& m : ms) build(c, c.request(*m, 1, r)->handle, 1);
    (void)c.request(sm, 1, r);
    const std::size_t before = test::allocations;
    std::uint64_t sum = 0;
    for (std::uint64_t f = 2; f < 50; ++f) {
        (void)c.begin_frame(f, f - 2, r);
        for (auto& m : ms) {
            auto a = c.request(*m, f, r);
            sum += a->device_address;
            (void)c.touch(c.find(m->id), f);
            sum += c.get(a->handle)->bytes;
        }
        sum += c.request(sm, f, r)->triangles;
    }
    CHECK(test::allocations == before);
    CHECK(sum > 0);
    c.clear(r);
}

TEST_CASE("a build recorded in the current frame pins the entry until that frame completes") {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 0, .min_idle_frames = 0});
    retire_log r;
    auto m = test::flat_family::make_mesh(1, 1, 1);
    auto h = c.request(*m, 1, r)->handle; // requested at frame 1 only
    CHECK(c.begin_frame(10, 8, r) == 0);
    build(c, h, 1); // recorded into frame 10's command buffer
    CHECK(c.get(h)->last_used == 10);
    CHECK(c.begin_frame(11, 9, r) == 0);  // frame 10 still in flight
    CHECK(c.begin_frame(12, 10, r) == 1); // now it may go
    CHECK(r.ids == std::vector<int>{1});
}
