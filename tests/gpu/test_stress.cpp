// A long seeded random run of the manager on lavapipe, under validation with synchronization validation (the
// fixture): meshes added, removed (by mesh, by key, by buffer; some drawn again in the same frame, as a reload
// would), moved, deformed, evicted under LRU pressure, with the budget changed as it goes, at 2 and 3 frames in
// flight with real fences and the README's frame loop (wait for frame - F, begin_frame(frame, frame - F)).
// Every frame traces a ray per quarter cell in that frame's command buffer; when its fence is waited, the hits must
// equal a CPU trace of the objects drawn that frame whose mesh the cache called ready: nothing not ready is
// instanced, nothing removed is traced after its frame, nothing ready is missing. At the end every mesh is removed
// and the manager shut down: no device memory, buffer or acceleration structure made through the table remains.
// RTAS_STRESS_SEED=<n> replays a seed; RTAS_STRESS_FRAMES=<n> (default 10000) and RTAS_STRESS_SECONDS=<s> (default
// 50) bound each run, whichever comes first.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <random>
#include <vector>

using namespace rtas_test;

namespace {

using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;

constexpr int grid = 8;                 // cells per side
constexpr std::size_t max_meshes = 20;  // alive at once
constexpr int sync_every = 97;          // frames between the engine's idle points (deformations happen there)

std::uint64_t env_u64(const char* name, std::uint64_t fallback) {
    const char* v = std::getenv(name);
    return v != nullptr && *v != '\0' ? std::strtoull(v, nullptr, 10) : fallback;
}

struct placed {
    scn::mesh* m = nullptr;
    int cell = 0;
};

// The engine: meshes it owns, where it draws them, buffers it may free only once their frame completed.
struct engine {
    std::mt19937_64 rng;
    std::uint64_t next_key = 1;
    std::vector<std::unique_ptr<scn::mesh>> meshes;
    std::vector<placed> placements; // at most one per cell
    std::vector<std::pair<std::unique_ptr<scn::mesh>, std::uint64_t>> graveyard; // freed once the frame completed
    explicit engine(std::uint64_t seed) : rng(seed) {}

    int uniform(int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); }
    bool chance(double p) { return std::bernoulli_distribution(p)(rng); }

    bool cell_free(int cell) const {
        return std::none_of(placements.begin(), placements.end(), [&](const placed& p) { return p.cell == cell; });
    }
    int free_cell() {
        for (int tries = 0; tries < 32; ++tries)
            if (const int c = uniform(0, grid * grid - 1); cell_free(c)) return c;
        return -1;
    }
    void add_mesh() {
        const bool deform = chance(0.2);
        meshes.push_back(std::make_unique<scn::mesh>(next_key++, uniform(1, 3), uniform(1, 2), 0.05f * float(uniform(1, 19)), deform));
        const int copies = uniform(0, 2);
        for (int k = 0; k < copies; ++k)
            if (const int c = free_cell(); c >= 0) placements.push_back({meshes.back().get(), c});
    }
    // Stops drawing and owning mesh i; its buffers are freed once `frame` completed.
    void retire_mesh(std::size_t i, std::uint64_t frame) {
        scn::mesh* m = meshes[i].get();
        std::erase_if(placements, [&](const placed& p) { return p.m == m; });
        graveyard.emplace_back(std::move(meshes[i]), frame);
        meshes.erase(meshes.begin() + std::ptrdiff_t(i));
    }
    void collect(std::uint64_t completed) {
        std::erase_if(graveyard, [&](const auto& g) { return g.second <= completed; });
    }
    scn::draw_list draws() const {
        scn::draw_list d;
        for (const placed& p : placements) d.objects.push_back({p.m, p.cell % grid, p.cell / grid, std::uint32_t(p.cell + 1)});
        return d;
    }
};

struct run_stats {
    int frames = 0;
    int traced = 0;
    int mismatched_frames = 0;
    std::uint64_t hits = 0; // rays that hit, over all traced frames
    std::uint64_t removed = 0, removed_by_buffer = 0, reloads = 0, adds = 0, deforms = 0, budget_changes = 0;
    rtas::vk::manager_stats manager{};
};

run_stats stress(std::uint32_t in_flight, std::uint64_t seed, int max_frames, double seconds) {
    auto& c = counts();
    const int live_before = c.live_objects();
    const VkDeviceSize bytes_before = c.live_memory_bytes;
    const int bad_before = c.bad_destroys;
    run_stats st;
    engine eng(seed);
    rtas::vk::manager_create_info info;
    info.frames_in_flight = in_flight;
    info.blas.min_compaction_saving = 0; // lavapipe's compaction saves nothing: copy anyway
    info.blas.rebuild_after_updates = 4;
    info.tlas.initial_instance_capacity = 8;
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 1u << 20;
    info.memory.upload_block_size = 1u << 16;
    // A budget of a few meshes' bytes: idle meshes are evicted and come back when drawn again.
    auto made = lru_manager::create(counting_dispatch(), info, nullptr, {.byte_budget = 16u << 10, .min_idle_frames = 4});
    REQUIRE(made.has_value());
    auto& m = *made;
    {
        scn::frame_loop loop(in_flight);
        scn::frame_traces traces(in_flight, scn::cell_rays(grid, grid), "stress frame");
        rtas::build_budget budget = info.budget;
        for (int i = 0; i < 6; ++i) eng.add_mesh();
        const auto t0 = std::chrono::steady_clock::now();
        for (int f = 1; f <= max_frames; ++f) {
            if (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() > seconds) break;
            const bool sync = f % sync_every == 0;
            if (sync) { // the engine idles (a loading point): results of every frame in flight are in
                loop.wait_all();
                traces.check_all(loop.frame());
            }
            VkCommandBuffer cmd = loop.begin();
            const std::uint64_t frame = loop.frame();
            traces.check(loop.slot(), frame - in_flight); // the slot's last frame completed: compare its trace
            REQUIRE(m.begin_frame(frame, loop.completed()).has_value());
            eng.collect(loop.completed());

            // The engine's changes this frame.
            if (eng.meshes.size() < max_meshes && eng.chance(0.15)) {
                eng.add_mesh();
                ++st.adds;
            }
            if (!eng.meshes.empty() && eng.chance(0.08)) {
                const std::size_t i = std::size_t(eng.uniform(0, int(eng.meshes.size()) - 1));
                scn::mesh& victim = *eng.meshes[i];
                const int how = eng.uniform(0, 2);
                if (how == 0) (void)m.remove(victim);
                else if (how == 1) (void)m.remove_key(victim.id);
                else st.removed_by_buffer += m.remove_by_buffer(victim.vertex_buffer());
                if (eng.chance(0.3)) ++st.reloads; // a reload: drawn again at once, so it is re-requested this frame
                else eng.retire_mesh(i, frame);
                ++st.removed;
            }
            for (int k = eng.uniform(0, 2); k > 0 && !eng.placements.empty(); --k) { // moves
                auto& p = eng.placements[std::size_t(eng.uniform(0, int(eng.placements.size()) - 1))];
                if (const int cell = eng.free_cell(); cell >= 0) p.cell = cell;
            }
            if (eng.chance(0.12) && !eng.meshes.empty()) { // show or hide a mesh (LRU pressure)
                scn::mesh* mm = eng.meshes[std::size_t(eng.uniform(0, int(eng.meshes.size()) - 1))].get();
                if (eng.chance(0.5)) std::erase_if(eng.placements, [&](const placed& p) { return p.m == mm; });
                else if (const int cell = eng.free_cell(); cell >= 0) eng.placements.push_back({mm, cell});
            }
            if (f % 50 == 0) { // budget changes
                const int kind = eng.uniform(0, 3);
                budget = kind == 0   ? rtas::build_budget{.max_builds = 1}
                         : kind == 1 ? rtas::build_budget{.max_builds = std::uint32_t(eng.uniform(2, 8))}
                         : kind == 2 ? rtas::build_budget{.max_triangles = std::uint64_t(eng.uniform(1, 40))}
                                     : rtas::build_budget{};
                ++st.budget_changes;
            }
            if (sync) // deformations: the GPU is idle, the host may write the vertices
                for (auto& mesh : eng.meshes)
                    if (mesh->deformable) {
                        mesh->set_height(0.05f * float(eng.uniform(1, 19)));
                        ++st.deforms;
                    }
            for (auto& mesh : eng.meshes)
                if (mesh->deformable && m.cache().find(mesh->id).valid()) {
                    auto d = m.mark_deformed(*mesh);
                    CHECK_MESSAGE(d.has_value(), d.error().message);
                }

            const auto p = m.pump(cmd, budget);
            CHECK_MESSAGE(!p.first_error, (p.first_error ? p.first_error->message : ""));
            const scn::draw_list dl = eng.draws();
            auto t = m.build_tlas(cmd, dl);
            REQUIRE_MESSAGE(t.has_value(), t.error().message);
            CHECK(t->bad_meshes == 0);
            CHECK(t->failed_meshes == 0);
            CHECK(scn::ready_without_blas(m) == 0);
            // What this frame's TLAS must hold: the drawn objects whose mesh is ready now.
            std::vector<scn::object> ready;
            for (const auto& o : dl.objects)
                if (scn::is_ready_key(m, o.m->id)) ready.push_back(o);
            CHECK(t->pack.written <= dl.objects.size());
            traces.record(cmd, loop.slot(), m.tlas(), scn::world(ready));
            loop.submit();
            ++st.frames;
        }
        loop.wait_all();
        traces.check_all(loop.frame());
        st.traced = traces.traced();
        st.hits = traces.hits();
        st.mismatched_frames = traces.mismatched();

        // Teardown as an engine would: remove everything, let the frames in flight retire it, then shut down.
        for (auto& mesh : eng.meshes) (void)m.remove(*mesh);
        eng.placements.clear();
        for (std::uint32_t k = 0; k <= in_flight; ++k) {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            (void)m.pump(cmd);
            REQUIRE(m.build_tlas(cmd, eng.draws()).has_value());
            loop.submit();
        }
        loop.wait_all();
        REQUIRE(m.begin_frame(loop.frame() + 1, loop.frame()).has_value());
        CHECK(m.cache().size() == 0);
        CHECK(m.deletes().size() == 0);
        st.manager = m.stats();
    }
    m.shutdown();
    CHECK(c.live_objects() == live_before);
    CHECK(c.live_memory_bytes == bytes_before); // device memory in use back to zero
    CHECK(c.bad_destroys == bad_before);
    return st;
}

void run(std::uint32_t in_flight) {
    const std::uint64_t seed = env_u64("RTAS_STRESS_SEED", 20261217u + in_flight);
    const double seconds = double(env_u64("RTAS_STRESS_SECONDS", 50));
    const int frames = int(env_u64("RTAS_STRESS_FRAMES", 10000));
    std::fprintf(stderr, "rtas_test: stress seed %llu, %u frames in flight (replay: RTAS_STRESS_SEED=%llu)\n",
                 static_cast<unsigned long long>(seed), in_flight, static_cast<unsigned long long>(seed));
    CAPTURE(seed);
    const auto t0 = std::chrono::steady_clock::now();
    const run_stats st = stress(in_flight, seed, frames, seconds);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    CHECK(st.frames >= 1000);
    CHECK(st.traced >= st.frames);
    CHECK(st.mismatched_frames == 0);
    CHECK(st.hits > std::uint64_t(st.traced) * 8); // the scene is not empty: frames trace real instances
    CHECK(st.removed > 0);
    CHECK(st.removed_by_buffer > 0);
    CHECK(st.deforms > 0);
    MESSAGE("seed " << seed << ", " << in_flight << " in flight: " << st.frames << " frames in " << s << " s, "
                    << st.traced << " traced (" << st.hits << " hits), " << st.adds << " adds, " << st.removed << " removals ("
                    << st.removed_by_buffer << " by buffer, " << st.reloads << " reloads), " << st.deforms
                    << " deformations, " << st.budget_changes << " budget changes; BLAS built " << st.manager.blas_built
                    << ", refit " << st.manager.blas_refit << ", compacted " << st.manager.blas_compacted << ", evicted "
                    << st.manager.blas_evicted << "; TLAS builds " << st.manager.tlas_builds << ", updates "
                    << st.manager.tlas_updates);
    if (st.frames >= 5000) CHECK(st.manager.blas_evicted > 0); // LRU pressure (short replays may see none)
    CHECK(st.manager.blas_refit > 0);
    CHECK(st.manager.blas_compacted > 0);
}

} // namespace

TEST_CASE("stress: two frames in flight") { run(2); }
TEST_CASE("stress: three frames in flight") { run(3); }
