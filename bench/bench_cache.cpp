// The per-frame bookkeeping paths: blas_cache::request on meshes that are all built (the hot lookup the TLAS
// packer makes once per render object), build_queue::next_slice under each kind of budget, and
// deferred_delete retire + collect.

#include <benchmark/benchmark.h>

#include <cstdint>
#include <memory>
#include <vector>

#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"

namespace {

struct keyed_mesh { // traits detected from members; identity by key
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};
struct unkeyed_mesh { // no key: identity by shared_ptr (the seed's MeshAsset)
    std::vector<rtas::surface_desc> surfaces;
};
} // namespace

template <>
struct rtas::mesh_traits<unkeyed_mesh> {
    static std::size_t surface_count(const unkeyed_mesh& m) { return m.surfaces.size(); }
    static rtas::surface_desc surface(const unkeyed_mesh& m, std::size_t i) { return m.surfaces[i]; }
};

namespace {

struct payload {
    std::uint64_t as = 0;
};
struct drop {
    void operator()(payload&&) const noexcept {}
};
using cache_t = rtas::basic_blas_cache<payload>;

rtas::surface_desc surface_of(std::uint64_t i) {
    return {.vertex_address = (i + 1) << 20, .vertex_stride = 64, .max_vertex = 1023,
            .index_address = ((i + 1) << 20) + 4096, .triangle_count = 100};
}

// Requests every mesh once (queued), then builds them all.
template <class Meshes>
void fill_built(cache_t& c, const Meshes& meshes) {
    std::vector<rtas::blas_handle> hs;
    for (const auto& m : meshes) hs.push_back(c.request(m, 0, drop{})->handle);
    for (auto h : hs) {
        (void)c.mark_building(h);
        (void)c.mark_built(h, payload{h.index}, 0x10000ull * (h.index + 1), 1000);
    }
}

template <class Meshes>
void request_all(benchmark::State& state, cache_t& c, const Meshes& meshes) {
    std::uint64_t frame = 1;
    for (auto _ : state) {
        std::uint64_t sum = 0;
        for (const auto& m : meshes) {
            auto r = c.request(m, frame, drop{});
            sum += r->device_address;
        }
        benchmark::DoNotOptimize(sum);
        ++frame;
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(meshes.size()));
}

// Every mesh built in a cache of its own, then requested once per iteration.
template <class Meshes>
void request_built(benchmark::State& state, const Meshes& meshes) {
    cache_t c({.initial_capacity = std::uint32_t(meshes.size())});
    fill_built(c, meshes);
    request_all(state, c, meshes);
    c.clear(drop{});
}

// Keyed meshes (const Mesh&): map lookup by key.
void BM_cache_request_built_keyed(benchmark::State& state) {
    const std::size_t n = std::size_t(state.range(0));
    std::vector<keyed_mesh> meshes(n);
    for (std::size_t i = 0; i < n; ++i) meshes[i] = {i + 1, {surface_of(i)}};
    request_built(state, meshes);
}

// Unkeyed meshes (std::shared_ptr<Mesh>, the seed): lookup by address plus the owner check (ABA-safe).
void BM_cache_request_built_shared_ptr(benchmark::State& state) {
    const std::size_t n = std::size_t(state.range(0));
    std::vector<std::shared_ptr<unkeyed_mesh>> meshes;
    for (std::size_t i = 0; i < n; ++i) meshes.push_back(std::make_shared<unkeyed_mesh>(unkeyed_mesh{{surface_of(i)}}));
    request_built(state, meshes);
}

// Push `jobs` jobs, then drain the queue a slice at a time under the budget; items are jobs.
// Budget kinds: 0 = 1 build per slice (the seed), 1 = 100k triangles, 2 = 64 MiB, 3 = unlimited.
void BM_build_queue_next_slice(benchmark::State& state) {
    const std::size_t jobs = std::size_t(state.range(0));
    rtas::build_budget budget{};
    switch (state.range(1)) {
    case 0: budget.max_builds = 1; break;
    case 1: budget.max_triangles = 100'000; break;
    case 2: budget.max_bytes = 64ull << 20; break;
    default: break;
    }
    rtas::build_queue q({.initial_capacity = jobs});
    std::uint64_t st = 99, frame = 0, slices = 0;
    for (auto _ : state) {
        for (std::size_t i = 0; i < jobs; ++i) {
            st = st * 6364136223846793005ull + 1442695040888963407ull;
            const std::uint64_t tris = 100 + (st >> 33) % 20'000;
            (void)q.push({.handle = {std::uint32_t(i), 1}, .triangles = tris, .bytes = tris * 128,
                          .priority = std::uint32_t((st >> 20) % 4)}, frame);
        }
        while (!q.next_slice(budget, ++frame).empty()) ++slices;
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(jobs));
    state.counters["slices_per_iteration"] = double(slices) / double(state.iterations());
}

// Frames of `per_frame` retires at value f, each frame collecting what frame f - 2 retired (2 frames in flight).
void BM_deferred_delete_retire_collect(benchmark::State& state) {
    const std::size_t per_frame = std::size_t(state.range(0));
    struct counting_deleter {
        std::uint64_t* n;
        void operator()(std::uint64_t&& v) const noexcept { *n += v & 1; }
    };
    std::uint64_t deleted = 0;
    rtas::basic_deferred_delete<std::uint64_t, counting_deleter> ring({.initial_capacity = 4 * per_frame},
                                                                     counting_deleter{&deleted});
    std::uint64_t frame = 2;
    for (auto _ : state) {
        for (std::size_t i = 0; i < per_frame; ++i) ring.retire(std::uint64_t(i), frame);
        benchmark::DoNotOptimize(ring.collect(frame - 2));
        ++frame;
    }
    ring.flush();
    benchmark::DoNotOptimize(deleted);
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(per_frame));
}

} // namespace

BENCHMARK(BM_cache_request_built_keyed)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_cache_request_built_shared_ptr)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_build_queue_next_slice)->ArgsProduct({{10'000}, {0, 1, 2, 3}})->ArgNames({"jobs", "budget"})
    ->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_deferred_delete_retire_collect)->Arg(1'000)->Arg(100'000)->Unit(benchmark::kMicrosecond)->UseRealTime();

BENCHMARK_MAIN();
