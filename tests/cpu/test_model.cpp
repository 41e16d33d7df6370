// Model-based random test: blas_cache (LRU) + build_queue + deferred_delete together against a reference model.
// Checks: no stale BLAS is ever answered ready; every payload is destroyed exactly once, never while a frame in
// flight may use it; nothing is left at shutdown. Fixed seeds, deterministic.
#include <doctest/doctest.h>

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <new>
#include <vector>

#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"

namespace {

struct payload { std::uint64_t id = 0; };

struct payload_info {
    std::uint64_t tag = 0;      // geometry the BLAS was built from (captured vertex address)
    std::uint64_t last_use = 0; // newest frame whose GPU work may read it (build or TLAS)
    int destroyed = 0;
    bool retired = false;
};

struct world {
    std::vector<payload_info> payloads{1}; // id 0 unused
    std::uint64_t completed = 0;           // GPU: every frame <= completed has finished
    bool shutdown = false;
    std::size_t early = 0, double_destroy = 0;
};

struct deleter {
    world* w;
    void operator()(payload&& p) const {
        payload_info& i = w->payloads[p.id];
        if (i.destroyed++) ++w->double_destroy;
        if (!w->shutdown && i.last_use > w->completed) ++w->early;
    }
};

enum class mstate { absent, queued, built, failed };
struct model_mesh {
    mstate state = mstate::absent;
    std::uint64_t payload = 0;
};

constexpr std::size_t keyed_meshes = 24, pointer_meshes = 24;
constexpr std::uint64_t shared_buffers = 5;

struct pool_slot { alignas(seedlike::MeshAsset) unsigned char bytes[sizeof(seedlike::MeshAsset)]; };

void run_model(std::uint64_t seed, std::uint64_t frames_in_flight, std::size_t ops) {
    std::uint64_t st = seed;
    auto rnd = [&](std::uint64_t n) {
        st = st * 6364136223846793005ull + 1442695040888963407ull;
        return (st >> 33) % n;
    };
    world w;
    rtas::basic_deferred_delete<payload, deleter> ring({}, deleter{&w});
    rtas::basic_blas_cache<payload, rtas::lru_policy> cache({}, rtas::lru_policy{.byte_budget = 20 * 1000, .min_idle_frames = 2});
    rtas::build_queue queue({.max_attempts = 3, .aging_per_frame = 1});
    std::uint64_t frame = frames_in_flight;
    auto retire = [&](payload&& p) {
        w.payloads[p.id].retired = true;
        ring.retire(std::move(p), frame);
    };

    // Meshes: keyed (flat, id k) and pointer route (seed shape, fixed storage: a replaced mesh reuses its address).
    std::array<std::uint64_t, keyed_meshes + pointer_meshes> version{};
    std::array<model_mesh, keyed_meshes + pointer_meshes> model{};
    auto tag_of = [&](std::size_t k) { return ((std::uint64_t(k) + 1) << 40) | (version[k] << 8); };
    auto buffers_of = [&](std::size_t k) { return std::array<std::uint64_t, 2>{1000 + k, 9000 + k % shared_buffers}; };
    std::vector<flat::mesh> keyed(keyed_meshes);
    auto refresh_keyed = [&](std::size_t k) {
        auto b = buffers_of(k);
        rtas::surface_desc s = test::make_surface(0, 0, 1 + std::uint32_t(k % 5));
        s.vertex_address = tag_of(k);
        keyed[k] = flat::mesh{.id = k, .surfaces = {s}, .buffers = {b[0], b[1]}};
    };
    for (std::size_t k = 0; k < keyed_meshes; ++k) refresh_keyed(k);
    static pool_slot pool[pointer_meshes];
    std::vector<std::shared_ptr<seedlike::MeshAsset>> ptrs(pointer_meshes);
    auto make_pointer = [&](std::size_t j) {
        const std::size_t k = keyed_meshes + j;
        ptrs[j].reset();
        auto* m = new (pool[j].bytes) seedlike::MeshAsset();
        m->surfaces = {{0, 3 * (1 + std::uint32_t(j % 4))}};
        auto b = buffers_of(k);
        m->meshBuffers = {{b[1]}, {b[0]}, tag_of(k), 1u << 20};
        m->vertexCount = 100;
        m->indexCount = 12;
        ptrs[j] = std::shared_ptr<seedlike::MeshAsset>(m, [](seedlike::MeshAsset* p) { p->~MeshAsset(); });
    };
    for (std::size_t j = 0; j < pointer_meshes; ++j) make_pointer(j);
    auto mesh_of_key = [&](std::uint64_t key) -> std::size_t {
        if (key < keyed_meshes) return std::size_t(key);
        for (std::size_t j = 0; j < pointer_meshes; ++j)
            if (key == rtas::basic_blas_cache<payload>::pointer_key(pool[j].bytes)) return keyed_meshes + j;
        FAIL("unknown key");
        return 0;
    };
    auto forget = [&](std::size_t k) { model[k] = model_mesh{}; };

    std::size_t ready_answers = 0, aba = 0, evictions = 0;
    for (std::size_t op = 0; op < ops; ++op) {
        const std::uint64_t dice = rnd(100);
        if (dice < 40) { // request (what the TLAS packer's lookup does), and use it in this frame's TLAS if ready
            const std::size_t k = std::size_t(rnd(keyed_meshes + pointer_meshes));
            auto r = k < keyed_meshes ? cache.request(keyed[k], frame, retire) : cache.request(ptrs[k - keyed_meshes], frame, retire);
            REQUIRE(r);
            const mstate before = model[k].state;
            CHECK(r->queued_now == (before == mstate::absent));
            if (r->queued_now) {
                model[k].state = mstate::queued;
                queue.push({r->handle, r->triangles, r->bytes, std::uint32_t(rnd(4)), 0, 0}, frame);
            } else {
                CHECK(int(r->state == rtas::blas_state::queued ? mstate::queued
                        : r->ready() ? mstate::built
                        : r->state == rtas::blas_state::failed ? mstate::failed : mstate::absent) == int(before));
            }
            if (r->ready()) {
                ++ready_answers;
                const std::uint64_t id = r->device_address >> 8;
                REQUIRE(id < w.payloads.size());
                payload_info& pi = w.payloads[id];
                CHECK(pi.tag == tag_of(k)); // never a stale BLAS
                CHECK(pi.destroyed == 0);
                CHECK_FALSE(pi.retired);
                CHECK(id == model[k].payload);
                pi.last_use = frame; // referenced by this frame's TLAS
            }
        } else if (dice < 55) { // build a slice
            auto slice = queue.next_slice({.max_builds = std::uint32_t(1 + rnd(4)), .max_triangles = 12}, frame,
                                          [&](rtas::blas_handle h) { return cache.wants_build(h); });
            std::vector<rtas::build_job> jobs(slice.begin(), slice.end());
            for (const rtas::build_job& j : jobs) {
                const auto* e = cache.get(j.handle);
                REQUIRE(e);
                REQUIRE(e->state == rtas::blas_state::queued);
                const std::size_t k = mesh_of_key(e->key);
                const std::uint64_t tag = e->surfaces[0].vertex_address; // built from the captured descs
                const bool current = tag == tag_of(k);
                REQUIRE(cache.mark_building(j.handle));
                const std::uint64_t id = w.payloads.size();
                w.payloads.push_back({tag, frame, 0, false});
                if (rnd(100) < 15) { // the build failed
                    retire(payload{id});
                    if (queue.report_failure(j, frame) == rtas::failure_result::requeued) {
                        REQUIRE(cache.mark_queued(j.handle));
                    } else {
                        REQUIRE(cache.mark_failed(j.handle));
                        if (current) model[k].state = mstate::failed;
                    }
                } else {
                    REQUIRE(cache.mark_built(j.handle, payload{id}, id << 8, 1000 * e->triangle_estimate));
                    if (current) model[k] = {mstate::built, id};
                }
            }
        } else if (dice < 61) { // remove by mesh (keyed: then the geometry is re-uploaded)
            const std::size_t k = std::size_t(rnd(keyed_meshes + pointer_meshes));
            if (k < keyed_meshes) {
                (void)cache.remove(keyed[k], retire);
                ++version[k];
                refresh_keyed(k);
            } else {
                (void)cache.remove(ptrs[k - keyed_meshes], retire);
            }
            forget(k);
        } else if (dice < 64) { // remove by (shared) buffer: every mesh using it re-uploads
            const std::uint64_t b = 9000 + rnd(shared_buffers);
            (void)cache.remove_by_buffer(b, retire);
            for (std::size_t k = 0; k < keyed_meshes + pointer_meshes; ++k) {
                if (buffers_of(k)[1] != b) continue;
                forget(k);
                ++version[k];
                if (k < keyed_meshes) refresh_keyed(k);
                else make_pointer(k - keyed_meshes); // same address, new owner
            }
        } else if (dice < 68) { // free a pointer mesh and allocate a new one at the same address, WITHOUT remove
            const std::size_t j = std::size_t(rnd(pointer_meshes));
            ++version[keyed_meshes + j];
            make_pointer(j);
            forget(keyed_meshes + j);
            ++aba;
        } else if (dice < 85) { // advance the frame: GPU completes, ring collects, cache runs LRU
            ++frame;
            w.completed = frame - frames_in_flight;
            ring.collect(w.completed);
            const std::size_t retired_before = ring.size();
            // Evictions show up as retirements; map them back to the model.
            std::vector<std::uint64_t> evicted;
            auto retire_evict = [&](payload&& p) {
                CHECK(w.payloads[p.id].last_use <= w.completed); // never evict what a frame in flight uses
                evicted.push_back(p.id);
                retire(std::move(p));
            };
            evictions += cache.begin_frame(frame, w.completed, retire_evict);
            CHECK(ring.size() == retired_before + evicted.size());
            for (std::uint64_t id : evicted)
                for (auto& m : model)
                    if (m.state == mstate::built && m.payload == id) m = model_mesh{};
        }
        // else: idle op (time passes within the frame)
        CHECK(w.early == 0);
        CHECK(w.double_destroy == 0);
    }
    // Shutdown: device idle.
    cache.clear(retire);
    w.shutdown = true;
    ring.flush();
    CHECK(ring.empty());
    std::size_t created = w.payloads.size() - 1;
    for (std::size_t id = 1; id < w.payloads.size(); ++id) CHECK(w.payloads[id].destroyed == 1);
    CHECK(w.early == 0);
    CHECK(w.double_destroy == 0);
    MESSAGE("ops " << ops << ", payloads " << created << ", ready answers " << ready_answers << ", evictions "
                   << evictions << ", address reuses " << aba << ", queue gave up " << queue.stats().gave_up);
    CHECK(ready_answers > ops / 20);
    CHECK(evictions > 0);
    CHECK(queue.stats().gave_up > 0);
    ptrs.clear();
}

} // namespace

// The issue asks for at least 100,000 operations per run; each run below does exactly that.
constexpr std::size_t model_ops = 100'000;
static_assert(model_ops >= 100'000);
TEST_CASE("model: 2 frames in flight, 100k operations") { run_model(0xC0FFEE, 2, model_ops); }
TEST_CASE("model: 3 frames in flight, 100k operations") { run_model(0xBADC0DE, 3, model_ops); }
