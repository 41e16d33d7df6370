// Seed defects 6, 7 and 8: a tiny re-implementation of the seed's logic shows the bad outcome; rtas passes.
#include <doctest/doctest.h>

#include <map>
#include <memory>
#include <set>
#include <unordered_map>
#include <vector>

#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/tlas_packer.hpp"

namespace {
// A GPU timeline: frame f is "in flight" until completed >= f. Objects record the newest frame using them.
struct gpu_model {
    std::uint64_t completed = 0;
    std::map<int, std::uint64_t> last_use; // object -> newest frame that referenced it
    std::set<int> destroyed_while_in_use;
    void destroy(int id) {
        if (last_use[id] > completed) destroyed_while_in_use.insert(id);
    }
};
} // namespace

TEST_CASE("seed defect 6: one fence wait with two frames in flight destroys a BLAS the other frame still reads") {
    constexpr std::uint64_t frames_in_flight = 2;
    // Frame 10 builds a TLAS referencing BLAS 1, then the mesh is removed during frame 10.
    // Frame 11 starts: the seed waits for frame 11's slot fence, i.e. frame 9 (10 is still in flight), and flushes
    // every pending delete.
    {
        gpu_model gpu;
        std::vector<int> seed_pending;
        gpu.last_use[1] = 10;
        seed_pending.push_back(1);                   // removeBLASForMesh during frame 10
        gpu.completed = 11 - frames_in_flight;       // fence of frame 9
        for (int id : seed_pending) gpu.destroy(id); // flushPendingDeletes: everything
        CHECK(gpu.destroyed_while_in_use.count(1) == 1); // the seed's bug, reproduced
    }
    {
        gpu_model gpu;
        struct deleter { gpu_model* g; void operator()(int&& id) const { g->destroy(id); } };
        rtas::basic_deferred_delete<int, deleter> ring({}, deleter{&gpu});
        gpu.last_use[1] = 10;
        ring.retire(1, 10); // retired with the frame that last used it
        for (std::uint64_t frame = 11; frame < 20; ++frame) {
            gpu.completed = frame - frames_in_flight;
            ring.collect(gpu.completed);
            if (frame == 11) CHECK(ring.size() == 1); // frame 10 still in flight: kept
        }
        CHECK(ring.empty());
        CHECK(gpu.destroyed_while_in_use.empty());
    }
}

TEST_CASE("seed defect 7: keyed by raw pointer, a new mesh at a freed mesh's address gets the old BLAS (ABA)") {
    // Allocator that hands back the block just freed, as real allocators often do.
    struct reuse_pool {
        alignas(std::max_align_t) unsigned char block[4096];
    };
    static reuse_pool pool;
    using mesh = seedlike::MeshAsset;
    auto make_at_same_address = [](std::uint64_t n) {
        mesh* m = new (pool.block) mesh(*test::seed_family::make_mesh(n, 1, 2));
        return std::shared_ptr<mesh>(m, [](mesh* p) { p->~mesh(); });
    };
    auto first = make_at_same_address(1);
    mesh* const addr = first.get();

    // The seed: unordered_map<MeshAsset*, BLAS>.
    std::unordered_map<const mesh*, int> seed_cache;
    seed_cache[first.get()] = 111; // BLAS of mesh 1
    first.reset();
    auto second = make_at_same_address(2); // different geometry, same address
    REQUIRE(second.get() == addr);
    auto it = seed_cache.find(second.get());
    REQUIRE(it != seed_cache.end());
    CHECK(it->second == 111); // mesh 2 would be traced with mesh 1's BLAS

    // rtas: shared_ptr route remembers the owner.
    struct payload { int id; };
    struct retire { std::vector<int>* out; void operator()(payload&& p) const { out->push_back(p.id); } };
    std::vector<int> retired;
    rtas::basic_blas_cache<payload> cache;
    second.reset();
    auto a = make_at_same_address(1);
    auto r1 = cache.request(a, 1, retire{&retired});
    REQUIRE(r1);
    REQUIRE(cache.mark_building(r1->handle));
    REQUIRE(cache.mark_built(r1->handle, payload{111}, 0x1110000, 100));
    CHECK(cache.request(a, 2, retire{&retired})->ready());
    a.reset();
    auto b = make_at_same_address(2);
    REQUIRE(b.get() == addr);
    auto r2 = cache.request(b, 3, retire{&retired});
    REQUIRE(r2);
    CHECK_FALSE(r2->ready()); // never the old BLAS
    CHECK(r2->queued_now);
    CHECK(r2->handle != r1->handle);
    CHECK(cache.get(r1->handle) == nullptr);
    CHECK(retired == std::vector<int>{111});
    // The entry captured mesh 2's surfaces, not mesh 1's.
    CHECK(cache.get(r2->handle)->surfaces[0].vertex_address == test::vertex_address_of(2));
    // Removal by buffer after the mesh is gone: works on captured handles, no dereference.
    b.reset();
    CHECK(cache.remove_by_buffer(2 * 2 + 1, retire{&retired}) == 1);
    CHECK(cache.empty());

    // Copies sharing one geometry: the seed keys by pointer and builds twice; a stable id builds once.
    auto g = test::flat_family::make_mesh(5, 1, 2);
    flat::mesh copy = *g;
    std::unordered_map<const flat::mesh*, int> seed_builds;
    seed_builds[g.get()]++;
    seed_builds[&copy]++;
    CHECK(seed_builds.size() == 2); // two builds of one geometry
    std::size_t queued = 0;
    queued += cache.request(*g, 1, retire{&retired})->queued_now;
    queued += cache.request(copy, 1, retire{&retired})->queued_now;
    CHECK(queued == 1);
    cache.clear(retire{&retired});
}

TEST_CASE("seed defect 8: one render object per surface becomes one instance per mesh placement") {
    auto m = test::seed_family::make_mesh(1, 5, 2);
    seedlike::DrawContext dc;
    test::seed_family::place(dc, m, test::translation(1, 0, 0));
    test::seed_family::place(dc, m, test::translation(2, 0, 0));
    REQUIRE(dc.OpaqueSurfaces.size() == 10);
    // The seed: one instance per render object.
    std::vector<rtas::instance_record> seed_instances;
    for (const auto& ro : dc.OpaqueSurfaces) {
        rtas::instance_record r{};
        r.transform = rtas::to_transform3x4(ro.transform);
        r.blas_address = 0x1000;
        seed_instances.push_back(r);
    }
    CHECK(seed_instances.size() == 10); // each placement instanced 5 times
    rtas::tlas_packer p;
    std::vector<rtas::instance_record> out(10);
    auto s = p.pack(dc, out, [](const std::shared_ptr<seedlike::MeshAsset>&) { return rtas::blas_ref{true, 0x1000}; });
    REQUIRE(s);
    CHECK(s->written == 2);
    CHECK(s->coalesced == 8);
}
