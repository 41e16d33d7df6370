// blas_cache.hpp: identity, state machine, stale handles, removal, bad input, policies, allocation-free hits.
// Typed over the three families of test_types.hpp (RTAS_TEST_FAMILIES), except the few cases about one identity
// route (stable ids of keyed meshes, shared_ptr ABA) or one family's surface checks.
#include <doctest/doctest.h>

#include <memory>
#include <new>
#include <type_traits>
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

// Identity routes differ by family: keyed meshes (flat, ext) are found by mesh_traits::key, the seed's meshes by
// address (shared_ptr route). These helpers give the typed tests one spelling for all three.
template <class F>
std::uint64_t key_of(const typename F::holder& m) {
    if constexpr (F::keyed) return rtas::mesh_access<typename F::mesh>::key(*m);
    else return cache::pointer_key(m.get());
}
// Makes dst also read src's vertex buffer, so dst's captured buffer handles include it.
template <class F>
void share_vertex_buffer(typename F::holder& dst, const typename F::holder& src) {
    const std::uint64_t vb = F::vertex_buffer(src);
    if constexpr (std::is_same_v<F, test::flat_family>) {
        dst->buffers.push_back(vb);
    } else if constexpr (std::is_same_v<F, test::seed_family>) {
        dst->meshBuffers.indexBuffer.buffer = vb; // its own vertex buffer, its indices in src's buffer
    } else { // ext::Geometry names one buffer, fixed at construction: rebuild it over src's buffer
        std::vector<rtas::surface_desc> parts;
        for (std::size_t i = 0; i < dst->PartCount(); ++i) parts.push_back(dst->Part(i));
        dst = std::make_shared<typename F::mesh>(dst->GetUid(), std::move(parts), vb);
    }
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

TEST_CASE_TEMPLATE("state machine: legal transitions, illegal ones answer errors, stale handles detected", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(1, 1, 2);
    auto h = c.request(F::arg(m), 1, r)->handle;
    CHECK(c.wants_build(h));
    CHECK(c.mark_failed(h).code() == rtas::errc::invalid_argument); // queued -> failed is not legal
    CHECK(c.mark_compacted(h, 0x5000, 10).code() == rtas::errc::invalid_argument); // queued -> compacted is not legal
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
    CHECK(c.request(F::arg(m), 2, r)->ready()); // built is ready
    payload small{6};
    REQUIRE(c.replace_payload(h, std::move(small), 0x6000, 4, r));
    CHECK(r.ids == std::vector<int>{5});
    CHECK(c.get(h)->state == rtas::blas_state::compacted);
    CHECK(c.get(h)->device_address == 0x6000);
    CHECK(c.resident_bytes() == 4);
    CHECK(c.request(F::arg(m), 3, r)->device_address == 0x6000);
    const rtas::blas_handle removed = c.remove(F::arg(m), r);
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
    auto h2 = c.request(F::arg(m), 5, r)->handle;
    CHECK(h2.index == h.index);
    CHECK(h2.generation != h.generation);
    CHECK(c.get(h) == nullptr);
    // Failed entries stay failed until removed.
    REQUIRE(c.mark_building(h2));
    REQUIRE(c.mark_failed(h2));
    auto f = c.request(F::arg(m), 6, r);
    CHECK(f->state == rtas::blas_state::failed);
    CHECK_FALSE(f->queued_now);
    CHECK(c.remove_key(key_of<F>(m), r) == h2);
    CHECK_FALSE(c.remove_key(key_of<F>(m), r).valid());
    CHECK(c.empty());
}

TEST_CASE_TEMPLATE("remove(mesh): by each route, only that entry; a freed mesh is never dereferenced", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(1, 1, 2);
    auto other = F::make_mesh(2, 1, 2);
    auto h = c.request(F::arg(m), 1, r)->handle;
    const rtas::blas_handle ho = c.request(F::arg(other), 1, r)->handle;
    build(c, h, 3);
    build(c, ho, 4);
    // The family's own route (reference for keyed meshes, shared_ptr for the seed's).
    CHECK(c.remove(F::arg(m), r) == h);
    CHECK(r.ids == std::vector<int>{3});
    CHECK_FALSE(c.contains(h));
    CHECK(c.contains(ho));
    CHECK(c.resident_bytes() == 100);
    CHECK_FALSE(c.remove(F::arg(m), r).valid()); // nothing left under that mesh
    CHECK(r.ids == std::vector<int>{3});
    // By shared_ptr and by raw pointer: every family accepts both.
    h = c.request(F::arg(m), 2, r)->handle;
    CHECK(c.remove(m, r) == h);
    h = c.request(F::arg(m), 2, r)->handle;
    const typename F::mesh* raw = m.get();
    CHECK(c.remove(raw, r) == h);
    CHECK(c.size() == 1);
    // The mesh dies before its entry is removed: the seed's meshes go by their (freed) address, keyed meshes by
    // their key; neither touches the mesh.
    h = c.request(F::arg(m), 3, r)->handle;
    build(c, h, 5);
    const std::uint64_t key = key_of<F>(m);
    m.reset(); // freed
    if constexpr (F::keyed) {
        (void)raw;
        CHECK(c.remove_key(key, r) == h);
    } else {
        (void)key;
        CHECK(c.remove(raw, r) == h);
    }
    CHECK(r.ids == std::vector<int>{3, 5});
    CHECK(c.contains(ho));
    CHECK(c.size() == 1);
    c.clear(r);
    CHECK(r.ids == std::vector<int>{3, 5, 4});
}

TEST_CASE_TEMPLATE("remove_by_buffer removes exactly the entries capturing that buffer", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    std::vector<typename F::holder> ms;
    for (int i = 0; i < 5; ++i) ms.push_back(F::make_mesh(std::uint64_t(i), 1, 1));
    share_vertex_buffer<F>(ms[3], ms[1]); // mesh 3 also reads mesh 1's vertex buffer
    for (int i = 0; i < 5; ++i) build(c, c.request(F::arg(ms[std::size_t(i)]), 1, r)->handle, i + 1);
    CHECK(c.remove_by_buffer(F::vertex_buffer(ms[1]), r) == 2);
    CHECK(r.ids == std::vector<int>{2, 4}); // ms[1] and ms[3]
    CHECK(c.size() == 3);
    CHECK_FALSE(c.find(key_of<F>(ms[1])).valid());
    CHECK_FALSE(c.find(key_of<F>(ms[3])).valid());
    CHECK(c.find(key_of<F>(ms[0])).valid());
    CHECK(c.find(key_of<F>(ms[2])).valid());
    CHECK(c.find(key_of<F>(ms[4])).valid());
    CHECK(c.remove_by_buffer(0xDEAD, r) == 0);
    CHECK(c.size() == 3);
    c.clear(r);
    CHECK(r.ids.size() == 5);
}

TEST_CASE("set_surfaces(mesh): a queued deformable mesh moved to another buffer is captured again whole") {
    cache c;
    retire_log r;
    flat::mesh m{.id = 1, .surfaces = {test::make_surface(1, 0, 10)}, .buffers = {0xA}, .deformable = true};
    const rtas::blas_handle h = c.request(m, 1, r)->handle;
    m.surfaces = {test::make_surface(2, 0, 20)}; // its vertices now live in buffer 0xB, with more triangles
    m.buffers = {0xB};
    REQUIRE(c.set_surfaces(h, m));
    const auto* e = c.get(h);
    CHECK(e->surfaces[0].vertex_address == test::vertex_address_of(2));
    CHECK(e->triangle_estimate == 20);
    CHECK(e->geometry_hash == rtas::detail::geometry_hash(m, true)); // a later request(m) is a plain hit
    CHECK(c.request(m, 2, r)->handle == h);
    flat::mesh two = m;
    two.surfaces.push_back(test::make_surface(2, 1, 20));
    CHECK(c.set_surfaces(h, two).code() == rtas::errc::update_not_allowed);
    CHECK(c.remove_by_buffer(0xA, r) == 0);
    CHECK(c.remove_by_buffer(0xB, r) == 1); // freeing the new buffer removes the entry that reads it
    CHECK_FALSE(c.contains(h));
    c.clear(r);
}

TEST_CASE_TEMPLATE("keep_all_policy never evicts", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(1, 1, 1);
    build(c, c.request(F::arg(m), 1, r)->handle, 1, 1ull << 40);
    CHECK(c.begin_frame(1000, 999, r) == 0);
    CHECK(c.size() == 1);
    c.clear(r);
}

TEST_CASE_TEMPLATE("lru_policy: evicts least recently used over budget, honours min idle age and pins frames in flight", F, RTAS_TEST_FAMILIES) {
    // Frames only increase and completed never decreases, as the contract requires.
    lru_cache c({}, rtas::lru_policy{.byte_budget = 250, .min_idle_frames = 3});
    retire_log r;
    std::vector<typename F::holder> ms;
    for (int i = 0; i < 4; ++i) ms.push_back(F::make_mesh(std::uint64_t(i), 1, 1));
    CHECK(c.begin_frame(10, 8, r) == 0);
    // ms[i] carries payload i + 1, 100 bytes; all used (and built) at frame 10, LRU order ms[0] .. ms[3].
    for (int i = 0; i < 4; ++i) build(c, c.request(F::arg(ms[std::size_t(i)]), 10, r)->handle, i + 1, 100);
    CHECK(c.resident_bytes() == 400);
    // Frame 11, completed 9: over budget, but frame 10 is in flight: every entry is pinned.
    CHECK(c.begin_frame(11, 9, r) == 0);
    // Frame 12, completed 10: nothing pinned any more, but every entry has been idle 2 < 3 frames.
    CHECK(c.begin_frame(12, 10, r) == 0);
    CHECK(r.ids.empty());
    // ms[0] and ms[2] used again at frame 12 (a request and a touch). LRU order now ms[1], ms[3], ms[0], ms[2].
    REQUIRE(c.request(F::arg(ms[0]), 12, r));
    REQUIRE(c.touch(c.find(key_of<F>(ms[2])), 12));
    // Frame 13, completed 11: ms[1] and ms[3] idle for 3 frames. Evict the LRU first, ms[1] (payload 2), then
    // ms[3] (payload 4): 200 <= 250 stops the walk before the pinned ms[0] and ms[2].
    CHECK(c.begin_frame(13, 11, r) == 2);
    CHECK(r.ids == std::vector<int>{2, 4});
    CHECK(c.resident_bytes() == 200);
    // Budget 0: ms[0] and ms[2] (last used 12) are pinned until completed >= 12, whatever their idle age.
    c.policy().byte_budget = 0;
    CHECK(c.begin_frame(14, 11, r) == 0); // idle 2 frames, and frame 12 in flight
    CHECK(c.begin_frame(15, 11, r) == 0); // idle 3 frames, but frame 12 still in flight: pinned
    CHECK(c.size() == 2);
    CHECK(c.begin_frame(16, 12, r) == 2); // frame 12 completed: LRU first, ms[0] (payload 1) then ms[2] (payload 3)
    CHECK(r.ids == std::vector<int>{2, 4, 1, 3});
    CHECK(c.empty());
    // Not-ready entries are never evicted, even as the least recently used entry of a cache over budget.
    auto q = c.request(F::arg(ms[1]), 16, r); // queued
    REQUIRE(q);
    CHECK(q->queued_now);
    build(c, c.request(F::arg(ms[0]), 16, r)->handle, 5, 100); // ready, more recently used than q
    CHECK(c.begin_frame(100, 99, r) == 1); // the walk skips q and evicts ms[0]
    CHECK(r.ids == std::vector<int>{2, 4, 1, 3, 5});
    CHECK(c.contains(q->handle));
    CHECK(c.get(q->handle)->state == rtas::blas_state::queued);
    c.clear(r);
}

TEST_CASE("lru_policy: min_idle_frames UINT64_MAX never evicts by age (no wrap)") {
    const rtas::lru_policy never{.byte_budget = 0, .min_idle_frames = UINT64_MAX};
    CHECK_FALSE(never.may_evict({.frame = 10, .completed_frame = 9}, {.key = 1, .bytes = 1, .last_used = 9}));
    CHECK_FALSE(never.may_evict({.frame = 1ull << 40, .completed_frame = 1}, {.key = 1, .bytes = 1, .last_used = 0}));
    const rtas::lru_policy one{.byte_budget = 0, .min_idle_frames = 1};
    CHECK(one.may_evict({.frame = 10, .completed_frame = 9}, {.key = 1, .bytes = 1, .last_used = 9}));
    CHECK_FALSE(one.may_evict({.frame = 10, .completed_frame = 9}, {.key = 1, .bytes = 1, .last_used = 10}));
}

TEST_CASE_TEMPLATE("pin: a pinned entry is never evicted; unpin puts it back as used at that frame", F, RTAS_TEST_FAMILIES) {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 0, .min_idle_frames = 2});
    retire_log r;
    std::vector<typename F::holder> ms;
    for (int i = 0; i < 3; ++i) ms.push_back(F::make_mesh(std::uint64_t(i), 1, 1));
    CHECK(c.begin_frame(1, 0, r) == 0);
    std::vector<rtas::blas_handle> h;
    for (int i = 0; i < 3; ++i) {
        h.push_back(c.request(F::arg(ms[std::size_t(i)]), 1, r)->handle);
        build(c, h.back(), i + 1);
    }
    REQUIRE(c.pin(h[1]));
    REQUIRE(c.pin(h[1])); // idempotent
    CHECK(c.pinned(h[1]));
    REQUIRE(c.touch(h[1], 5)); // a touch of a pinned entry keeps it out of the LRU order
    // Budget 0, everything idle: all but the pinned entry go, whatever their order.
    CHECK(c.begin_frame(10, 9, r) == 2);
    CHECK(r.ids == std::vector<int>{1, 3});
    CHECK(c.contains(h[1]));
    // Unpinned at frame 10: used at 10, so evicted once frame 10 completed and it was idle min_idle_frames.
    REQUIRE(c.unpin(h[1], 10));
    CHECK(!c.pinned(h[1]));
    CHECK(c.begin_frame(11, 10, r) == 0); // idle 1 frame
    CHECK(c.begin_frame(12, 11, r) == 1);
    CHECK(r.ids == std::vector<int>{1, 3, 2});
    CHECK(c.pin(h[1]).code() == rtas::errc::stale_handle);
    CHECK(c.unpin(h[1], 12).code() == rtas::errc::stale_handle);
    CHECK(!c.pinned(h[1]));
    c.clear(r);
}

TEST_CASE_TEMPLATE("retire(payload, key): every hand-back names the entry's key when the callable takes it", F, RTAS_TEST_FAMILIES) {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 0, .min_idle_frames = 1});
    std::vector<std::pair<int, std::uint64_t>> got;
    auto keyed = [&](payload&& p, std::uint64_t key) { got.emplace_back(p.id, key); };
    std::vector<typename F::holder> ms;
    for (int i = 0; i < 3; ++i) ms.push_back(F::make_mesh(std::uint64_t(i + 10), 1, 1));
    CHECK(c.begin_frame(1, 0, keyed) == 0);
    std::vector<rtas::blas_handle> h;
    for (int i = 0; i < 3; ++i) {
        h.push_back(c.request(F::arg(ms[std::size_t(i)]), 1, keyed)->handle);
        build(c, h.back(), i + 1);
    }
    REQUIRE(c.mark_unbuilt(h[0], keyed));                              // abandoned build
    CHECK(c.remove_key(key_of<F>(ms[1]), keyed) == h[1]);              // removal
    CHECK(c.begin_frame(5, 4, keyed) == 1);                            // eviction
    const std::vector<std::pair<int, std::uint64_t>> want{
        {1, key_of<F>(ms[0])}, {2, key_of<F>(ms[1])}, {3, key_of<F>(ms[2])}};
    CHECK(got == want);
    c.clear(keyed);
}

TEST_CASE_TEMPLATE("per-frame path is allocation-free: request hit, find, get, touch, begin_frame", F, RTAS_TEST_FAMILIES) {
    cache c({.initial_capacity = 64});
    retire_log r;
    r.ids.reserve(16);
    std::vector<typename F::holder> ms;
    auto queued = F::make_mesh(99, 2, 2); // never built: hits on a queued entry
    for (int i = 0; i < 32; ++i) ms.push_back(F::make_mesh(std::uint64_t(i), 2, 2));
    for (auto& m : ms) build(c, c.request(F::arg(m), 1, r)->handle, 1);
    REQUIRE(c.request(F::arg(queued), 1, r));
    const std::size_t before = test::allocations;
    std::uint64_t sum = 0;
    for (std::uint64_t f = 2; f < 50; ++f) {
        (void)c.begin_frame(f, f - 2, r);
        for (auto& m : ms) {
            auto a = c.request(F::arg(m), f, r);
            sum += a->device_address;
            (void)c.touch(c.find(key_of<F>(m)), f);
            sum += c.get(a->handle)->bytes;
        }
        sum += c.request(F::arg(queued), f, r)->triangles;
    }
    CHECK(test::allocations == before);
    CHECK(sum > 0);
    c.clear(r);
}

TEST_CASE_TEMPLATE("a build recorded in the current frame pins the entry until that frame completes", F, RTAS_TEST_FAMILIES) {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 0, .min_idle_frames = 0});
    retire_log r;
    auto m = F::make_mesh(1, 1, 1);
    auto h = c.request(F::arg(m), 1, r)->handle; // requested at frame 1 only
    CHECK(c.begin_frame(10, 8, r) == 0);
    build(c, h, 1); // recorded into frame 10's command buffer
    CHECK(c.get(h)->last_used == 10);
    CHECK(c.begin_frame(11, 9, r) == 0);  // frame 10 still in flight
    CHECK(c.contains(h));
    CHECK(c.begin_frame(12, 10, r) == 1); // now it may go
    CHECK(r.ids == std::vector<int>{1});
    CHECK_FALSE(c.contains(h));
}

TEST_CASE_TEMPLATE("mark_unbuilt: a ready entry goes back to queued, its payload retired, bytes released", F, RTAS_TEST_FAMILIES) {
    cache c;
    retire_log r;
    auto m = F::make_mesh(1, 1, 1);
    auto h = c.request(F::arg(m), 1, r)->handle;
    CHECK(c.mark_unbuilt(h, r).error().code == rtas::errc::invalid_argument); // queued: nothing to undo
    build(c, h, 7, 300);
    CHECK(c.resident_bytes() == 300);
    REQUIRE(c.mark_unbuilt(h, r));
    CHECK(r.ids == std::vector<int>{7});
    CHECK(c.get(h)->state == rtas::blas_state::queued);
    CHECK(c.wants_build(h));
    CHECK(c.resident_bytes() == 0);
    CHECK_FALSE(c.request(F::arg(m), 2, r)->ready());
    build(c, h, 8); // builds again
    CHECK(c.request(F::arg(m), 2, r)->ready());
    CHECK(c.mark_unbuilt(rtas::blas_handle{}, r).error().code == rtas::errc::stale_handle);
    c.clear(r);
}

TEST_CASE("shared_ptr route: a dead owner's queued entry is never built, and collect_expired removes it") {
    cache c;
    retire_log r;
    auto queued = test::seed_family::make_mesh(1, 1, 2);
    auto built = test::seed_family::make_mesh(2, 1, 2);
    auto alive = test::seed_family::make_mesh(3, 1, 2);
    const rtas::blas_handle hq = c.request(queued, 1, r)->handle;
    const rtas::blas_handle hb = c.request(built, 1, r)->handle;
    const rtas::blas_handle ha = c.request(alive, 1, r)->handle;
    build(c, hb, 2);
    CHECK(c.wants_build(hq));
    queued.reset(); // its buffers are gone with it: the captured addresses must never be built from
    built.reset();
    CHECK_FALSE(c.wants_build(hq));
    CHECK(c.wants_build(ha));
    CHECK(c.contains(hb)); // still cached until collected (keep_all never evicts)
    CHECK(c.collect_expired(r) == 2);
    CHECK_FALSE(c.contains(hq));
    CHECK_FALSE(c.contains(hb));
    CHECK(c.contains(ha));
    CHECK(r.ids == std::vector<int>{2}); // the built one's payload went to retire (the deferred-delete ring)
    CHECK(c.resident_bytes() == 0);
    CHECK(c.collect_expired(r) == 0);
    c.clear(r);
}

TEST_CASE("collect_expired is O(1) and allocation-free for keyed meshes, allocation-free with owners") {
    cache c({.initial_capacity = 8});
    retire_log r;
    auto keyed = test::flat_family::make_mesh(1, 1, 1);
    REQUIRE(c.request(*keyed, 1, r));
    auto owned = test::seed_family::make_mesh(2, 1, 1);
    REQUIRE(c.request(owned, 1, r));
    const std::size_t before = test::allocations;
    for (int i = 0; i < 100; ++i) CHECK(c.collect_expired(r) == 0);
    CHECK(test::allocations == before);
    c.clear(r);
}

TEST_CASE("failed entries are listed with the error that ended them") {
    cache c;
    retire_log r;
    auto a = test::flat_family::make_mesh(10, 1, 1);
    auto b = test::flat_family::make_mesh(11, 1, 1);
    const rtas::blas_handle ha = c.request(*a, 1, r)->handle;
    REQUIRE(c.request(*b, 1, r));
    CHECK(c.failed().empty());
    REQUIRE(c.mark_building(ha));
    REQUIRE(c.mark_failed(ha, rtas::make_error(rtas::errc::out_of_device_memory, "mesh 10: storage failed")));
    const auto f = c.failed();
    REQUIRE(f.size() == 1);
    CHECK(f[0].handle == ha);
    CHECK(f[0].key == key_of<test::flat_family>(a));
    CHECK_FALSE(f[0].by_pointer);
    CHECK(f[0].failure.code == rtas::errc::out_of_device_memory);
    CHECK(f[0].failure.message == "mesh 10: storage failed");
    CHECK(c.get(ha)->name() == "mesh " + std::to_string(f[0].key));
    CHECK(c.remove_key(f[0].key, r) == ha);
    CHECK(c.failed().empty());
    c.clear(r);
}

TEST_CASE("bad_alloc during a miss propagates and leaves the cache as it was: no leaked slot, no lost entry") {
    // The n-th allocation of the miss fails (n = 1, 2, ... until the request goes through), each on a freshly built
    // cache with 0..40 entries, so that slot, free-list, capture and key-map growth each fail once.
    for (std::uint64_t prior = 0; prior <= 40; ++prior) {
        CAPTURE(prior);
        std::size_t failures = 0;
        for (std::size_t n = 1;; ++n) {
            CAPTURE(n);
            cache c;
            retire_log r;
            std::vector<test::flat_family::holder> ms;
            for (std::uint64_t k = 0; k < prior; ++k) {
                ms.push_back(test::flat_family::make_mesh(k, 1, 1));
                REQUIRE(c.request(*ms.back(), 1, r));
            }
            // Odd counts: one freed slot, which the new entry must take back. Even counts: a new slot, and at 8,
            // 16 and 32 entries the key map grows during the miss.
            std::uint32_t freed = rtas::blas_handle::invalid_index;
            if (prior % 2 == 1) {
                freed = c.remove_key(rtas::mesh_access<flat::mesh>::key(*ms.back()), r).index;
                ms.pop_back();
            }
            auto fresh = test::flat_family::make_mesh(1000, 3, 2);
            test::fail_in = n;
            bool threw = false, ok = false;
            try {
                ok = c.request(*fresh, 2, r).has_value();
            } catch (const std::bad_alloc&) {
                threw = true;
            }
            const bool reached = test::fail_in == 0; // disarmed before doctest's own allocations
            test::fail_in = 0;
            CHECK((threw || ok));
            for (const auto& m : ms) CHECK(c.find(rtas::mesh_access<flat::mesh>::key(*m)).valid()); // none lost
            if (threw) {
                ++failures;
                CHECK(c.size() == ms.size());
                CHECK_FALSE(c.find(key_of<test::flat_family>(fresh)).valid());
                // The slot the failed miss had picked is still free: the next entry takes it.
                const auto again = c.request(*fresh, 3, r);
                REQUIRE(again);
                CHECK(again->handle.index == (freed != rtas::blas_handle::invalid_index ? freed : ms.size()));
                CHECK(c.size() == ms.size() + 1);
                c.clear(r);
                continue;
            }
            CHECK_FALSE(reached); // the request needed fewer than n allocations
            CHECK(c.size() == ms.size() + 1);
            c.clear(r);
            break;
        }
        CHECK(failures > 0);
    }
}
