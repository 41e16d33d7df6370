// request_queue.hpp with mesh_capture.hpp: loader threads capture meshes and push them while the render thread
// drains into the cache each frame. Run under ThreadSanitizer too (the tsan preset). The outcome is deterministic
// whatever the interleaving: every mesh ends up in the cache exactly once, each pusher's requests in its order.
#include <doctest/doctest.h>

#include <atomic>
#include <cstdint>
#include <memory>
#include <thread>
#include <vector>

#include "cpu/test_cache.hpp"
#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/request_queue.hpp"

namespace {
using test::cache;
using test::no_retire;
constexpr int loaders = 4;
constexpr int meshes_per_loader = 250;
} // namespace

TEST_CASE("drain hands the requests over in push order and empties the queue; an empty drain is a no-op") {
    rtas::request_queue q;
    CHECK(q.drain([](rtas::mesh_request&&) { FAIL("nothing was pushed"); }) == 0);
    std::vector<std::shared_ptr<flat::mesh>> meshes;
    for (std::uint64_t i = 0; i < 3; ++i) {
        meshes.push_back(test::flat_family::make_mesh(i, 1, 2));
        auto c = rtas::capture_mesh(*meshes.back());
        REQUIRE(c);
        q.push(std::move(*c), static_cast<std::uint32_t>(10 + i));
    }
    CHECK(q.size() == 3);
    std::vector<std::uint64_t> keys;
    std::vector<std::uint32_t> priorities;
    CHECK(q.drain([&](rtas::mesh_request&& r) {
        keys.push_back(r.mesh.key);
        priorities.push_back(r.priority);
    }) == 3);
    CHECK(keys == std::vector<std::uint64_t>{1000, 1001, 1002});
    CHECK(priorities == std::vector<std::uint32_t>{10, 11, 12});
    CHECK(q.size() == 0);
    CHECK(q.drain([](rtas::mesh_request&&) { FAIL("drained twice"); }) == 0);
}

TEST_CASE("loader threads capture and push while the render thread drains into the cache and the build queue") {
    // The meshes exist before the threads start and nobody modifies them: loaders only read them.
    std::vector<std::shared_ptr<flat::mesh>> keyed;
    std::vector<std::shared_ptr<seedlike::MeshAsset>> unkeyed; // identified by shared_ptr, captured weakly
    for (int i = 0; i < loaders * meshes_per_loader; ++i) {
        if (i % 2 == 0) keyed.push_back(test::flat_family::make_mesh(std::uint64_t(i), 2, 3));
        else unkeyed.push_back(test::seed_family::make_mesh(std::uint64_t(i), 2, 3));
    }

    cache c;
    const rtas::mesh_capture_rules rules = c.capture_rules(); // copied to the loaders before they start
    rtas::request_queue q;
    rtas::build_queue builds;
    std::atomic<int> loaders_done{0};
    std::atomic<int> failed_captures{0};

    std::vector<std::thread> threads;
    for (int t = 0; t < loaders; ++t) {
        threads.emplace_back([&, t] {
            for (int j = 0; j < meshes_per_loader; ++j) {
                const int i = t * meshes_per_loader + j;
                auto captured = i % 2 == 0 ? rtas::capture_mesh(*keyed[std::size_t(i / 2)], rules)
                                           : rtas::capture_mesh(unkeyed[std::size_t(i / 2)], rules);
                if (!captured) {
                    failed_captures.fetch_add(1);
                    continue;
                }
                q.push(std::move(*captured), static_cast<std::uint32_t>(t));
            }
            loaders_done.fetch_add(1, std::memory_order_release);
        });
    }

    // The render thread: one drain per frame until every loader is done and the queue is empty.
    std::uint64_t frame = 0;
    std::size_t submitted = 0, queued_now = 0;
    std::vector<std::uint64_t> last_key_of_loader(loaders, 0);
    bool in_order = true;
    for (;;) {
        const bool all_done = loaders_done.load(std::memory_order_acquire) == loaders;
        ++frame;
        c.begin_frame(frame, frame - 1, no_retire{});
        submitted += q.drain([&](rtas::mesh_request&& r) {
            const std::uint32_t loader = r.priority; // the loader's number, pushed as its priority
            auto got = c.request(std::move(r.mesh), frame, no_retire{});
            REQUIRE(got);
            if (got->queued_now) {
                ++queued_now;
                builds.push({.handle = got->handle, .triangles = got->triangles, .bytes = got->bytes,
                             .priority = r.priority},
                            frame);
            }
            // Each loader pushes its meshes in increasing order; keyed keys (1000 + i) increase with i.
            const std::uint64_t key = c.get(got->handle)->key;
            if (!c.get(got->handle)->by_pointer) {
                if (key <= last_key_of_loader[loader]) in_order = false;
                last_key_of_loader[loader] = key;
            }
        });
        if (all_done && q.size() == 0) break;
        std::this_thread::yield();
    }
    for (std::thread& t : threads) t.join();

    const std::size_t total = std::size_t(loaders) * meshes_per_loader;
    CHECK(failed_captures.load() == 0);
    CHECK(submitted == total);
    CHECK(queued_now == total);
    CHECK(c.size() == total);
    CHECK(builds.size() == total);
    CHECK(in_order);
    for (const auto& m : keyed) {
        const auto h = c.find(m->id);
        REQUIRE(h.valid());
        CHECK(c.get(h)->surfaces.size() == 2);
        CHECK(c.get(h)->buffers == m->buffers);
    }
    for (const auto& m : unkeyed) {
        const auto h = c.find(cache::pointer_key(m.get()));
        REQUIRE(h.valid());
        CHECK(c.wants_build(h)); // the owner is alive: it will be built
    }
    // The same meshes requested on the render thread are hits: one entry per mesh, whichever route it came by.
    for (const auto& m : keyed) CHECK_FALSE(c.request(*m, frame, no_retire{})->queued_now);
    for (const auto& m : unkeyed) CHECK_FALSE(c.request(m, frame, no_retire{})->queued_now);
    c.clear(no_retire{});
}
