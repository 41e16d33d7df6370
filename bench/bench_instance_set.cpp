// Retained instances: the library CPU time of one frame of rtas::instance_set (move the moving instances, collect,
// stage the changed records into a staging segment) at 10k / 100k / 1M instances with 0%, 1% and 100% of them
// moving, against a memcpy of every record (what re-uploading the whole instance buffer costs at the least) and the
// draw-list path's plain packer over the same placements, in the same run. Items are instances; counters per frame:
// records and bytes uploaded, and the fraction of frames that updated / rebuilt.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstring>
#include <memory>
#include <random>
#include <span>
#include <vector>

#include "bench_scene.hpp"
#include "rtas/instance_set.hpp"
#include "rtas/tlas_packer.hpp"

namespace {

// 1000 meshes with unit boxes; n placements on the unique scene's grid (1024 wide, 7 layers), as bench_packer's.
struct retained_scene {
    rtas::instance_set set;
    std::vector<rtas::instance_handle> order;      // handles in a fixed random order: movers are spread out
    std::vector<rtas::transform3x4> base;          // by handle position in `order`
    std::vector<rtas::instance_handle> added;      // handles in the order they were added (the engine's own order)
    std::vector<rtas::instance_record> staging;    // the frame's staging segment
    std::uint64_t frame = 0;
};

rtas::transform3x4 grid(std::size_t i) {
    rtas::transform3x4 t = rtas::identity_transform;
    t.m[0][3] = float(i % 1024);
    t.m[1][3] = float(i / 1024);
    t.m[2][3] = float(i % 7);
    return t;
}

retained_scene& get_scene(std::size_t n) {
    static std::vector<std::pair<std::size_t, std::unique_ptr<retained_scene>>> scenes;
    for (auto& s : scenes)
        if (s.first == n) return *s.second;
    auto sc = std::make_unique<retained_scene>();
    sc->set = rtas::instance_set({.initial_capacity = std::uint32_t(n), .hole_address = 0xE0000});
    for (std::uint64_t m = 0; m < bench::mesh_count; ++m)
        (void)sc->set.on_blas_ready(m, (m + 1) << 16, rtas::aabb{{-0.5f, -0.5f, -0.5f}, {0.5f, 0.5f, 0.5f}});
    std::vector<rtas::instance_handle> hs;
    hs.reserve(n);
    for (std::size_t i = 0; i < n; ++i) hs.push_back(*sc->set.add({.mesh = i % bench::mesh_count, .transform = grid(i)}));
    sc->added = hs;
    std::vector<std::size_t> perm(n);
    for (std::size_t i = 0; i < n; ++i) perm[i] = i;
    std::shuffle(perm.begin(), perm.end(), std::mt19937_64(42));
    sc->order.reserve(n);
    sc->base.reserve(n);
    for (std::size_t i : perm) {
        sc->order.push_back(hs[i]);
        sc->base.push_back(grid(i));
    }
    sc->staging.resize(n);
    // The first frame builds (and uploads everything); benchmarks measure the frames after it.
    (void)sc->set.collect(++sc->frame);
    (void)sc->set.stage(sc->staging);
    scenes.emplace_back(n, std::move(sc));
    return *scenes.back().second;
}

// One frame: `moving` instances move by a small oscillation, so refit quality holds and the frames update; then
// collect and stage. Movers are the first of the shuffled order (spread over memory: the worst case), or with
// range(2) == 0 the first in add order (an engine walking its own object array). range(3): 0 one set_transform call
// each, 1 all movers in one set_transforms call (prefetched), 2 every instance's transform in one
// set_all_transforms call (by handle index: the engine's array of all transforms, movers changed in it).
void BM_retained(benchmark::State& state) {
    const std::size_t n = std::size_t(state.range(0));
    const std::size_t moving = std::size_t(double(n) * double(state.range(1)) / 100.0);
    retained_scene& sc = get_scene(n);
    const bool shuffled = state.range(2) != 0, batch = state.range(3) == 1, all = state.range(3) == 2;
    // The batch route: this frame's movers and their transforms as two spans (one set_transforms call).
    std::vector<rtas::instance_handle> hs(moving);
    std::vector<rtas::transform3x4> ts[2];
    for (int phase = 0; phase < 2; ++phase) {
        ts[phase].resize(moving);
        for (std::size_t i = 0; i < moving; ++i) {
            hs[i] = shuffled ? sc.order[i] : sc.added[i];
            ts[phase][i] = shuffled ? sc.base[i] : grid(i);
            ts[phase][i].m[2][3] += phase ? 0.25f : 0.0f;
        }
    }
    // The set_all_transforms route: one transform per handle index (add order here), two phases.
    std::vector<rtas::transform3x4> every[2];
    if (all) {
        const auto handles = sc.set.handles();
        for (int phase = 0; phase < 2; ++phase) {
            every[phase].resize(handles.size());
            for (std::size_t i = 0; i < handles.size(); ++i) every[phase][i] = grid(i);
            for (std::size_t i = 0; i < moving; ++i) every[phase][hs[i].index] = ts[phase][i];
        }
    }
    std::uint64_t records = 0, bytes = 0, updates = 0, rebuilds = 0, frames = 0;
    for (auto _ : state) {
        const float dz = (sc.frame & 1) ? 0.25f : 0.0f;
        if (all) {
            (void)sc.set.set_all_transforms(every[sc.frame & 1]);
        } else if (batch) {
            (void)sc.set.set_transforms(hs, ts[sc.frame & 1]);
        } else if (shuffled) {
            for (std::size_t i = 0; i < moving; ++i) {
                rtas::transform3x4 t = sc.base[i];
                t.m[2][3] += dz;
                (void)sc.set.set_transform(sc.order[i], t);
            }
        } else {
            for (std::size_t i = 0; i < moving; ++i) {
                rtas::transform3x4 t = grid(i);
                t.m[2][3] += dz;
                (void)sc.set.set_transform(sc.added[i], t);
            }
        }
        auto plan = sc.set.collect(++sc.frame);
        const std::size_t staged = sc.set.stage(sc.staging);
        benchmark::DoNotOptimize(staged);
        benchmark::ClobberMemory();
        records += plan->records;
        bytes += plan->bytes;
        updates += plan->decision.action == rtas::build_action::update;
        rebuilds += plan->decision.action == rtas::build_action::rebuild;
        ++frames;
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
    state.counters["records_per_frame"] = double(records) / double(frames);
    state.counters["bytes_per_frame"] = double(bytes) / double(frames);
    state.counters["update_frames"] = double(updates) / double(frames);
    state.counters["rebuild_frames"] = double(rebuilds) / double(frames);
}

// The floor of any path that re-sends every record each frame.
void BM_memcpy_all(benchmark::State& state) {
    const std::size_t n = std::size_t(state.range(0));
    std::vector<rtas::instance_record> src(n), dst(n);
    for (std::size_t i = 0; i < n; ++i) src[i].transform = grid(i);
    for (auto _ : state) {
        std::memcpy(dst.data(), src.data(), n * sizeof(rtas::instance_record));
        benchmark::DoNotOptimize(dst.data());
        benchmark::ClobberMemory();
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
    state.counters["bytes_per_frame"] = double(n * sizeof(rtas::instance_record));
}

// The draw-list path over the same placements: plain packing (no coalescing, no Morton order), lookup a hit.
void BM_drawlist_plain(benchmark::State& state) {
    const std::size_t n = std::size_t(state.range(0));
    const bench::scene sc = bench::make_unique_scene(n);
    std::vector<rtas::instance_record> out(n);
    rtas::tlas_packer packer({.coalesce = false, .spatial_order = false, .initial_capacity = n});
    auto lookup = [](const std::shared_ptr<bench::MeshAsset>& m) { return rtas::blas_ref{m->blas_address != 0, m->blas_address}; };
    for (auto _ : state) {
        auto s = packer.pack(sc.dc, out, lookup);
        benchmark::DoNotOptimize(s);
        benchmark::ClobberMemory();
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
}

void moving(benchmark::internal::Benchmark* b) {
    for (std::int64_t n : {10'000, 100'000, 1'000'000}) {
        b->Args({n, 0, 1, 0});
        for (std::int64_t pct : {1, 100})
            for (std::int64_t batch : {0, 1}) b->Args({n, pct, 1, batch});
        b->Args({n, 10, 1, 1}); // at slots() / 10 pairs set_transforms takes its slot-order route
        b->Args({n, 1, 1, 2});
        b->Args({n, 100, 0, 0});
        b->Args({n, 100, 0, 1});
        b->Args({n, 100, 0, 2});
        b->Args({n, 0, 0, 2}); // set_all_transforms with nothing moving: the compare pass alone
    }
    b->ArgNames({"instances", "moving_pct", "shuffled", "call"})->Unit(benchmark::kMicrosecond)->UseRealTime();
}
void sizes(benchmark::internal::Benchmark* b) {
    b->Arg(10'000)->Arg(100'000)->Arg(1'000'000)->ArgName("instances")->Unit(benchmark::kMicrosecond)->UseRealTime();
}

} // namespace

BENCHMARK(BM_retained)->Apply(moving);
BENCHMARK(BM_memcpy_all)->Apply(sizes);
BENCHMARK(BM_drawlist_plain)->Apply(sizes);

BENCHMARK_MAIN();
