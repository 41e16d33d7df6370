// TLAS instance packing: the seed's loop (one VkAccelerationStructureInstanceKHR per render object, into a
// std::vector sized to exactly the count every frame, then copied to the mapped buffer; REFERENCE.md section 1,
// defects 3 and 8) against rtas::tlas_packer in its four modes, over the same draw context in the same run, and the
// limit: a memcpy of the same instance bytes (BM_memcpy). plain_cached is the plain mode with
// non_temporal_stores off (plain stores into the same 64-byte aligned destination).
// Items are render objects; instances/s = items_per_second.
#include <benchmark/benchmark.h>

#include <cstring>
#include <new>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "bench_scene.hpp"
#include "rtas/tlas_packer.hpp"

namespace {

enum class scene_kind { seed, unique };

const bench::scene& get_scene(scene_kind k, std::size_t n) {
    // Built once per (kind, size) and kept for the process (benchmarks of one size reuse it).
    static std::vector<std::pair<std::pair<int, std::size_t>, bench::scene>> scenes;
    for (const auto& s : scenes)
        if (s.first == std::pair<int, std::size_t>{int(k), n}) return s.second;
    scenes.emplace_back(std::pair<int, std::size_t>{int(k), n},
                        k == scene_kind::seed ? bench::make_seed_scene(n) : bench::make_unique_scene(n));
    return scenes.back().second;
}

// Instance records at a 64-byte boundary, as in a mapped buffer (vkMapMemory's pointer is aligned to
// minMemoryMapAlignment, at least 64): each record is one cache line. (The default allocator's 16-byte alignment
// would split every record over two lines.)
template <class T>
struct line_allocator {
    using value_type = T;
    static constexpr std::align_val_t line{64};
    line_allocator() = default;
    template <class U>
    line_allocator(const line_allocator<U>&) noexcept {}
    T* allocate(std::size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), line)); }
    void deallocate(T* p, std::size_t) noexcept { ::operator delete(p, line); }
    friend bool operator==(const line_allocator&, const line_allocator&) = default;
};
using instance_buffer = std::vector<VkAccelerationStructureInstanceKHR, line_allocator<VkAccelerationStructureInstanceKHR>>;

// The destination: stands in for the frame's persistently mapped instance buffer (written, never read).
instance_buffer& mapped(std::size_t n) {
    static instance_buffer buf;
    if (buf.size() < n) buf.resize(n);
    return buf;
}

// The seed (QuaternionEngine src/core/raytracing): a vector built per frame, one instance per render object,
// transform[row][col] = m[col][row], customIndex 0, mask 0xFF, SBT 0, TRIANGLE_FACING_CULL_DISABLE; then memcpy into
// the instance buffer. The vector is sized to exactly this frame's count (reallocated every frame).
void seed_pack(const bench::DrawContext& dc, VkAccelerationStructureInstanceKHR* dst) {
    std::vector<VkAccelerationStructureInstanceKHR> instances;
    instances.reserve(dc.OpaqueSurfaces.size());
    for (const bench::RenderObject& ro : dc.OpaqueSurfaces) {
        const std::uint64_t address = ro.sourceMesh->blas_address; // the BLAS lookup (a hit)
        if (address == 0) continue;                                // not ready: skipped
        VkAccelerationStructureInstanceKHR inst{};
        for (int row = 0; row < 3; ++row)
            for (int col = 0; col < 4; ++col) inst.transform.matrix[row][col] = ro.transform[col][row];
        inst.instanceCustomIndex = 0;
        inst.mask = 0xFF;
        inst.instanceShaderBindingTableRecordOffset = 0;
        inst.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
        inst.accelerationStructureReference = address;
        instances.push_back(inst);
    }
    std::memcpy(dst, instances.data(), instances.size() * sizeof(VkAccelerationStructureInstanceKHR));
    benchmark::DoNotOptimize(dst);
    benchmark::ClobberMemory();
}

void BM_seed_baseline(benchmark::State& state, scene_kind k) {
    const std::size_t n = std::size_t(state.range(0));
    const bench::scene& sc = get_scene(k, n);
    auto& dst = mapped(n);
    for (auto _ : state) seed_pack(sc.dc, dst.data());
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
    state.counters["instances_written"] = double(n);
}

void BM_rtas(benchmark::State& state, scene_kind k, bool coalesce, bool order, bool non_temporal) {
    const std::size_t n = std::size_t(state.range(0));
    const bench::scene& sc = get_scene(k, n);
    auto& dst = mapped(n);
    const std::span<rtas::instance_record> out(reinterpret_cast<rtas::instance_record*>(dst.data()), n);
    rtas::tlas_packer packer(
        {.coalesce = coalesce, .spatial_order = order, .initial_capacity = n, .non_temporal_stores = non_temporal});
    auto lookup = [](const std::shared_ptr<bench::MeshAsset>& m) { return rtas::blas_ref{m->blas_address != 0, m->blas_address}; };
    std::size_t written = 0;
    if (!packer.pack(sc.dc, out, lookup)) state.SkipWithError("pack failed"); // warm-up: scratch reaches its peak
    for (auto _ : state) {
        auto s = packer.pack(sc.dc, out, lookup);
        written = s ? s->written : 0;
        benchmark::DoNotOptimize(out.data());
        benchmark::ClobberMemory();
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
    state.counters["instances_written"] = double(written);
}

// The limit: a memcpy of the same instance bytes (n records of 64 bytes, as the plain packer writes them) into the
// same destination. Throughput relative to it: memcpy time / packer time (1 = as fast as copying the records).
void BM_memcpy(benchmark::State& state, scene_kind k) {
    const std::size_t n = std::size_t(state.range(0));
    const bench::scene& sc = get_scene(k, n);
    auto& dst = mapped(n);
    instance_buffer src(n);
    const std::span<rtas::instance_record> out(reinterpret_cast<rtas::instance_record*>(src.data()), n);
    rtas::tlas_packer packer({.initial_capacity = n});
    auto lookup = [](const std::shared_ptr<bench::MeshAsset>& m) { return rtas::blas_ref{m->blas_address != 0, m->blas_address}; };
    if (!packer.pack(sc.dc, out, lookup)) state.SkipWithError("pack failed"); // the records the packer writes
    std::memcpy(dst.data(), src.data(), n * sizeof(VkAccelerationStructureInstanceKHR)); // warm-up
    for (auto _ : state) {
        std::memcpy(dst.data(), src.data(), n * sizeof(VkAccelerationStructureInstanceKHR));
        benchmark::DoNotOptimize(dst.data());
        benchmark::ClobberMemory();
    }
    state.SetItemsProcessed(std::int64_t(state.iterations()) * std::int64_t(n));
    state.SetBytesProcessed(std::int64_t(state.iterations()) * std::int64_t(n * sizeof(VkAccelerationStructureInstanceKHR)));
    state.counters["instances_written"] = double(n);
}

void sizes(benchmark::internal::Benchmark* b) {
    b->Arg(10'000)->Arg(100'000)->Arg(1'000'000)->Unit(benchmark::kMillisecond)->UseRealTime();
}

} // namespace

// Per scene: the memcpy limit, the seed's loop and rtas's modes, named BM_<what>/<scene>[/<mode>].
int main(int argc, char** argv) {
    const std::pair<scene_kind, std::string> scenes[] = {{scene_kind::seed, "seed"}, {scene_kind::unique, "unique"}};
    const struct {
        const char* name;
        bool coalesce, order, non_temporal;
    } modes[] = {{"plain", false, false, true},   {"plain_cached", false, false, false}, {"coalesce", true, false, true},
                 {"morton", false, true, true}, {"both", true, true, true}};
    for (const auto& [kind, scene] : scenes) {
        benchmark::RegisterBenchmark(("BM_memcpy/" + scene).c_str(), BM_memcpy, kind)->Apply(sizes);
        benchmark::RegisterBenchmark(("BM_seed_baseline/" + scene).c_str(), BM_seed_baseline, kind)->Apply(sizes);
        for (const auto& m : modes)
            benchmark::RegisterBenchmark(("BM_rtas/" + scene + "/" + m.name).c_str(), BM_rtas, kind, m.coalesce, m.order,
                                         m.non_temporal)
                ->Apply(sizes);
    }
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    benchmark::RunSpecifiedBenchmarks();
    benchmark::Shutdown();
    return 0;
}
