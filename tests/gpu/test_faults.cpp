// Every fallible Vulkan call the manager makes, failed in turn. One scenario program drives the manager through
// creation, streaming builds under a small budget, compaction, refit of a deformable mesh, LRU eviction and TLAS
// growth, with removals by key and by buffer; for N = 1, 2, ... the N-th VkResult-returning call through the dispatch table (create, allocate, bind,
// map, query results) returns the injected error, until a run completes without reaching N. For each N: the caller
// sees the error (or the out-of-memory retry absorbs it), no mesh is ever ready without a live BLAS, nothing is
// destroyed twice, every object made through the table is gone after shutdown, and once the fault is lifted a later
// frame recovers and the final TLAS traces like the CPU reference. VK_ERROR_DEVICE_LOST (sticky, as a lost device
// is) surfaces as an error and shutdown still destroys each object once. Object tracking in the validation layer
// (the fixture's vkDestroyDevice) reports any leak the wrapped counts miss.
#include <doctest/doctest.h>

#include "support/fault_sweep.hpp"
#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"

#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <vector>

using namespace rtas_test;

namespace {

using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;

constexpr int grid = 8; // cells per side

// What one run of the scenario saw.
struct run_result {
    bool created = false;
    int armed_calls = 0;                 // fallible calls made while the fault was armed
    int injected = 0;                    // failures injected while armed
    int injected_allocate_memory = 0;    // of which vkAllocateMemory returned
    int errors = 0;                      // errors returned to the caller (create, pump, build_tlas, mark_deformed)
    std::optional<rtas::error> first;    // the first of them
    int ready_without_blas = 0;          // frames x entries breaking the invariant
    int failed_for_good = 0;             // entries left failed after recovery (out of memory must never do that)
    int trace_mismatches = -1;           // final trace vs CPU (-1: not traced)
    int stale_tlas = 0;  // frames where tlas() after a failed build_tlas was destroyed before its frame completed
    int stale_blas = 0;  // ... or a BLAS it references was
    int live_after_shutdown = 0;
    int bad_destroys = 0;
    bool traced = false;
    std::uint64_t backed_off = 0;        // builds that failed out of memory and were retried (pump_report)
    std::uint64_t evicted = 0, compacted = 0, refit = 0, tlas_growths = 0;
};

// How the engine drives the scenario.
struct scenario_params {
    std::uint32_t in_flight = 2;
    rtas::build_budget budget{.max_builds = 2}; // small slices: streaming over frames
    int burst = 1;                              // consecutive calls failed from N
    bool staged = false;                        // TLAS instances copied into a device-local buffer
};

struct world_state {
    std::vector<std::unique_ptr<scn::mesh>> meshes;
    world_state() {
        for (std::uint64_t k = 1; k <= 6; ++k)
            meshes.push_back(std::make_unique<scn::mesh>(k, 2, 2, 0.1f * float(k)));
        meshes.push_back(std::make_unique<scn::mesh>(7, 1, 2, 0.5f, /*deform=*/true));
    }
    // Frames 1-4: meshes 1-3 and the deformable one, once each; 5-8: meshes 4-6 and the deformable one, twice each
    // (1-3 go idle: LRU evicts them); from 9: every mesh twice (1-3 come back; 14 instances: the TLAS grows).
    scn::draw_list draws(std::uint64_t frame) const {
        scn::draw_list d;
        std::uint32_t id = 1;
        auto place = [&](const scn::mesh& m, int copies) {
            for (int c = 0; c < copies; ++c) {
                const int cell = int(id) - 1;
                d.objects.push_back({&m, cell % grid, cell / grid, id});
                ++id;
            }
        };
        if (frame <= 4) {
            for (int k = 0; k < 3; ++k) place(*meshes[std::size_t(k)], 1);
            place(*meshes[6], 1);
        } else if (frame <= 8) {
            for (int k = 3; k < 6; ++k) place(*meshes[std::size_t(k)], 2);
            place(*meshes[6], 2);
        } else {
            for (auto& m : meshes) place(*m, 2);
        }
        return d;
    }
};

rtas::vk::manager_create_info scenario_info(const scenario_params& sp) {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = sp.in_flight;
    info.budget = sp.budget;
    info.blas.min_compaction_saving = 0; // lavapipe saves nothing: copy anyway, to exercise compaction
    info.blas.rebuild_after_updates = 3; // refits and full rebuilds of the deformable mesh
    info.blas.compaction_query_capacity = 16;
    info.tlas.initial_instance_capacity = 4; // grows at frames 5 and 9
    if (sp.staged) info.tlas.instance_memory = rtas::vk::instance_memory_mode::staged;
    info.queue.backoff_frames = 1;
    info.queue.max_backoff_frames = 2; // recovery within a few frames
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 1u << 20;
    info.memory.upload_block_size = 1u << 16;
    return info;
}

// An LRU budget below the resident bytes of six meshes: idle meshes are evicted.
rtas::lru_policy scenario_policy() { return {.byte_budget = 1, .min_idle_frames = 2}; }

void note(run_result& r, const rtas::error& e) {
    ++r.errors;
    if (!r.first) r.first = e;
}

constexpr int scenario_frames = 12;
constexpr int max_recovery_frames = 24;

// Runs the scenario on the counting table with counts()'s fault settings as armed by the caller. stop_on_error:
// the engine stops rendering at the first error (device lost); otherwise it carries on, lifts the fault after
// the scenario's frames (clear_faults) and renders until every drawn mesh is ready, then traces.
run_result run_scenario(tracer& tr, bool stop_on_error, const scenario_params& sp = {}) {
    auto& c = counts();
    const int live_before = c.live_objects();
    const int bad_before = c.bad_destroys;
    run_result r;
    world_state w;
    {
        auto made = lru_manager::create(counting_dispatch(), scenario_info(sp), nullptr, scenario_policy());
        if (!made) {
            note(r, made.error());
        } else {
            r.created = true;
            auto& m = *made;
            scn::frame_loop loop(sp.in_flight);
            const auto rays = scn::cell_rays(grid, 2);
            bool stopped = false, traced = false;
            // What tlas() answered after a failed build_tlas: the engine may bind it for that frame, so it must
            // stay alive until that frame completed (or tlas() must answer none).
            VkAccelerationStructureKHR held = VK_NULL_HANDLE;
            std::uint64_t held_frame = 0;
            std::vector<VkAccelerationStructureKHR> last_blas, held_blas; // BLAS the last built TLAS references
            std::vector<std::uint64_t> last_keys, held_keys;               // and their meshes
            std::uint64_t last_built = 0, held_built = 0;                  // the frame that built it
            for (int f = 1; f <= scenario_frames + max_recovery_frames && !stopped && !traced; ++f) {
                const bool recovering = f > scenario_frames;
                if (f == scenario_frames + 1 && !stop_on_error) {
                    r.armed_calls = c.fallible_calls;
                    r.injected = c.injected;
                    r.injected_allocate_memory = c.injected_allocate_memory;
                    c.clear_faults();
                }
                const scn::draw_list dl = w.draws(std::uint64_t(f));
                // Every drawn mesh ready and nothing in flight that could still change it: trace this frame.
                bool settled = recovering;
                for (const auto& o : dl.objects) settled = settled && scn::is_ready_key(m, o.m->id);
                if (f == 10) { // move the deformable mesh: the GPU must be idle for the host write (test-side shortcut)
                    loop.wait_all();
                    w.meshes[6]->set_height(0.75f);
                }
                VkCommandBuffer cmd = loop.begin();
                REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
                if (held != VK_NULL_HANDLE && loop.completed() < held_frame) {
                    r.stale_tlas += !live_structure(held);
                    for (std::size_t k = 0; k < held_blas.size(); ++k)
                        if (!live_structure(held_blas[k])) {
                            ++r.stale_blas;
                            if (r.stale_blas == 1)
                                MESSAGE("frame " << loop.frame() << " (completed " << loop.completed()
                                                 << "): the TLAS tlas() answered after build_tlas failed in frame "
                                                 << held_frame << " (built in frame " << held_built << ") references mesh " << held_keys[k]
                                                 << "'s destroyed BLAS; now " << std::string(rtas::to_string(m.cache().get(m.cache().find(held_keys[k])) ? m.cache().get(m.cache().find(held_keys[k]))->state : rtas::blas_state::absent)) << "; evicted "
                                                 << m.stats().blas_evicted << ", compacted " << m.stats().blas_compacted
                                                 << ", removed " << m.stats().blas_removed);
                        }
                }
                if (f == 2)
                    if (auto q = m.request(*w.meshes[5]); !q) note(r, q.error()); // asked ahead
                if (f == 7) (void)m.remove_by_buffer(w.meshes[1]->vertex_buffer()); // idle now, drawn again from 9
                if (f == 8) (void)m.remove_key(3);
                if (f >= 3 && scn::is_ready_key(m, 7))
                    if (auto d = m.mark_deformed(*w.meshes[6]); !d) note(r, d.error());
                const auto p = m.pump(cmd);
                if (p.first_error) note(r, *p.first_error);
                r.backed_off += p.backed_off;
                auto t = m.build_tlas(cmd, dl);
                if (!t) {
                    note(r, t.error());
                    if (m.tlas() != VK_NULL_HANDLE) {
                        held = m.tlas();
                        held_frame = loop.frame();
                        held_blas = last_blas;
                        held_keys = last_keys;
                        held_built = last_built;
                        if (!live_structure(held)) ++r.stale_tlas;
                    }
                } else {
                    if (t->first_error) note(r, *t->first_error);
                    last_blas.clear();
                    last_keys.clear();
                    last_built = loop.frame();
                    for (const auto& o : dl.objects)
                        if (const auto* e = m.cache().get(m.cache().find(o.m->id)); e && rtas::is_ready(e->state) && e->payload)
                            last_blas.push_back(e->payload->handle), last_keys.push_back(e->key);
                }
                r.ready_without_blas += scn::ready_without_blas(m);
                if (settled && t && t->pack.written == dl.objects.size()) {
                    tr.record(cmd, m.tlas(), rays);
                    traced = true;
                }
                loop.submit();
                if (stop_on_error && r.errors > 0) stopped = true;
            }
            loop.wait_all();
            r.traced = traced;
            if (traced) r.trace_mismatches = scn::mismatches(tr.results(), rays, scn::world(w.draws(999).objects), "final TLAS");
            m.cache().for_each([&](rtas::blas_handle, const auto& e) { r.failed_for_good += e.state == rtas::blas_state::failed; });
            r.evicted = m.stats().blas_evicted;
            r.compacted = m.stats().blas_compacted;
            r.refit = m.stats().blas_refit;
            r.tlas_growths = m.tlas_builder().stats().instance_reallocations;
            m.shutdown();
        }
    }
    if (stop_on_error || !r.created) {
        r.armed_calls = c.fallible_calls;
        r.injected = c.injected;
        r.injected_allocate_memory = c.injected_allocate_memory;
    }
    r.live_after_shutdown = c.live_objects() - live_before;
    r.bad_destroys = c.bad_destroys - bad_before;
    return r;
}

// The injected failure's own result, or its errc, reaches the caller.
bool is_injected(const rtas::error& e, VkResult injected) {
    return e.vk_result == injected || e.code == rtas::errc_from_vk(injected);
}

// What one sweep over N saw.
struct sweep {
    int runs = 0;          // values of N that failed a call
    int surfaced = 0;      // runs whose caller saw an error
    int absorbed = 0;      // runs whose only failures were vkAllocateMemory out of device memory, which the
                           // allocator's fallback to the next memory type absorbed (devices with several: NVIDIA)
    int creation = 0;      // of which manager creation failed
    std::uint64_t backed_off = 0;
    int stale_blas = 0;
};

// Fails the N-th fallible call (and the burst after it), N = 1, 2, ..., until a run never reaches N; checks each
// run. Returns the number of runs that injected a failure.
int every_call(VkResult code, tracer& tr, bool device_lost, const scenario_params& sp, sweep& out) {
    return sweep_each_call(
        {.code = code, .burst = sp.burst, .sticky = device_lost}, [&] { return run_scenario(tr, device_lost, sp); },
        [](const run_result& r) { return r.armed_calls; },
        [&](const run_result& r, int n) {
            ++out.runs;
            out.surfaced += r.first.has_value();
            if (!r.first) {
                // Nothing surfaced: legitimate only where every injected failure was a vkAllocateMemory out of
                // device memory, which the allocator retries on the next suitable memory type.
                ++out.absorbed;
                CAPTURE(n);
                CHECK(code == VK_ERROR_OUT_OF_DEVICE_MEMORY);
                CHECK(r.injected > 0);
                CHECK(r.injected_allocate_memory == r.injected);
            }
            out.creation += !r.created;
            out.backed_off += r.backed_off;
            CAPTURE(n);
            CAPTURE(sp.in_flight);
            CAPTURE(sp.burst);
            CHECK(r.ready_without_blas == 0);
            CHECK(r.bad_destroys == 0);
            CHECK(r.live_after_shutdown == 0);
            CHECK(r.stale_tlas == 0);
            out.stale_blas += r.stale_blas; // checked by its own test case below (a known defect of the frame contract)
            if (device_lost) {
                // A lost device surfaces: the first error is the injected one.
                REQUIRE(r.first.has_value());
                CHECK_MESSAGE(is_injected(*r.first, code), r.first->message);
                return;
            }
            CHECK(r.failed_for_good == 0); // out of memory is retried, never made permanent
            if (r.first) CHECK_MESSAGE(is_injected(*r.first, code), r.first->message);
            if (r.created) { // a later frame recovered and traces like the CPU
                CHECK(r.traced);
                CHECK(r.trace_mismatches == 0);
            } else {
                CHECK(r.first.has_value()); // creation failed: the caller was told
            }
        });
}

TEST_CASE("baseline: the scenario exercises compaction, refit, eviction and TLAS growth, and traces right") {
    tracer tr(1024);
    auto& c = counts();
    c.clear_faults();
    const auto r = run_scenario(tr, false);
    REQUIRE(r.created);
    CHECK(r.errors == 0);
    CHECK(r.trace_mismatches == 0);
    CHECK(r.ready_without_blas == 0);
    CHECK(r.live_after_shutdown == 0);
    CHECK(r.bad_destroys == 0);
    CHECK(r.compacted > 0);
    CHECK(r.refit > 0);
    CHECK(r.evicted > 0);
    CHECK(r.tlas_growths > 0);
    MESSAGE("fallible calls in the scenario frames: " << r.armed_calls << ", compacted " << r.compacted << ", refit " << r.refit
                                          << ", evicted " << r.evicted << ", TLAS growths " << r.tlas_growths);
}

// One sweep per engine shape: two frames in flight with small slices, three with one unbudgeted slice (scratch for
// every build at once), bursts of 4 and 12 consecutive failures (memory short for several frames: the retry must
// outlast more than max_attempts failures), and staged TLAS instances (a device-local instance buffer too).
const scenario_params shapes[] = {
    {.in_flight = 2, .budget = {.max_builds = 2}, .burst = 1},
    {.in_flight = 3, .budget = {}, .burst = 1},
    {.in_flight = 2, .budget = {}, .burst = 4},
    {.in_flight = 2, .budget = {.max_builds = 2}, .burst = 12},
    {.in_flight = 2, .budget = {.max_builds = 3}, .burst = 1, .staged = true},
};

void sweep_all(VkResult code, bool device_lost, const std::string& name) {
    tracer tr(1024);
    const auto t0 = std::chrono::steady_clock::now();
    for (const auto& sp : shapes) {
        sweep sw;
        every_call(code, tr, device_lost, sp, sw);
        CHECK(sw.runs > 20);
        // Every injected failure reached the caller, retried or not, except a vkAllocateMemory that another memory
        // type absorbed (checked run by run above); with a single memory type (lavapipe) nothing can absorb it.
        CHECK(sw.surfaced + sw.absorbed == sw.runs);
        if (gpu().memory.memoryTypeCount == 1) CHECK(sw.absorbed == 0);
        CHECK(sw.creation > 0);
        if (!device_lost) CHECK(sw.backed_off > 0); // the out-of-memory retry was exercised
        MESSAGE(name << ", " << sp.in_flight << " in flight, burst " << sp.burst << std::string(sp.staged ? ", staged" : "") << ": " << sw.runs
                     << " calls failed in turn, " << sw.surfaced << " runs surfaced an error (" << sw.creation
                     << " in create), " << sw.absorbed << " absorbed by another memory type, " << sw.backed_off
                     << " builds backed off, " << sw.stale_blas
                     << " stale BLAS behind tlas() after a failure");
    }
    MESSAGE(name << ": " << std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() << " s");
}

} // namespace

TEST_CASE("every fallible call fails in turn with VK_ERROR_OUT_OF_DEVICE_MEMORY") {
    sweep_all(VK_ERROR_OUT_OF_DEVICE_MEMORY, false, "out of device memory");
}

TEST_CASE("every fallible call fails in turn with VK_ERROR_OUT_OF_HOST_MEMORY") {
    sweep_all(VK_ERROR_OUT_OF_HOST_MEMORY, false, "out of host memory");
}

TEST_CASE("VK_ERROR_DEVICE_LOST from any call surfaces as an error; shutdown destroys each object once") {
    sweep_all(VK_ERROR_DEVICE_LOST, true, "device lost");
}

// Issue 7, "the frame contract": after a failed build_tlas, tlas() still answers an older frame's TLAS, and the BLAS
// that TLAS references are not kept alive for this frame's use. Here frames 6 and 7 fail build_tlas (out of memory
// growing the instance ring), so tlas() answers frame 5's TLAS; mesh 6 is compacted in frame 6, its original BLAS
// (which frame 5's TLAS references) retired at frame 6 and destroyed at begin_frame(8, completed 6) while frame 7,
// which could only bind frame 5's TLAS, is still in flight: a GPU use-after-free validation cannot see. Eviction and
// removal retire the same way. Repro: gpu_test_faults -tc="*still in flight*" (2 frames in flight, budget 2
// builds, 12 calls failed from call 28; the failing frame and mesh are printed).
// Fixed by the frame contract: tlas() answers VK_NULL_HANDLE after a failure (and before this frame's build_tlas),
// never an older frame's TLAS.
TEST_CASE("after a failed build_tlas, what tlas() answers stays alive while a frame that may bind it is still in flight") {
    tracer tr(1024);
    for (VkResult code : {VK_ERROR_OUT_OF_DEVICE_MEMORY, VK_ERROR_OUT_OF_HOST_MEMORY}) {
        sweep sw;
        every_call(code, tr, false, {.in_flight = 2, .budget = {.max_builds = 2}, .burst = 12}, sw);
        CHECK(sw.stale_blas == 0);
    }
}

TEST_CASE("a refit that fails out of memory stays pending and is recorded by a later pump; the trace follows the deformed mesh") {
    // Three deformable meshes marked once (not every frame, which would re-arm a dropped refit): the pump whose
    // refit batch hits an out-of-memory scratch growth keeps those refits and a later pump records them.
    auto& c = counts();
    c.clear_faults();
    std::vector<std::unique_ptr<scn::mesh>> ms;
    for (std::uint64_t k = 1; k <= 3; ++k) ms.push_back(std::make_unique<scn::mesh>(k, 2, 8, 0.2f * float(k), true));
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.budget = {.max_builds = 1};
    info.blas.rebuild_after_updates = 1;  // the second refit of each is a full rebuild: build-sized scratch x3
    info.memory.scratch_block_size = 256; // so that scratch growth needs a new block (the call that fails)
    {
        auto made = rtas::vk::manager::create(counting_dispatch(), info);
        REQUIRE(made);
        auto& m = *made;
        scn::frame_loop loop(2);
        tracer tr(1024);
        scn::draw_list dl;
        for (std::uint32_t i = 0; i < 3; ++i) dl.objects.push_back({ms[i].get(), int(i), 0, i + 1});
        const auto rays = scn::cell_rays(3, 1);
        auto frame = [&](auto&& before_pump, bool trace) {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()));
            before_pump();
            auto p = m.pump(cmd);
            REQUIRE(m.build_tlas(cmd, dl));
            if (trace) tr.record(cmd, m.tlas(), rays);
            loop.submit();
            return p;
        };
        for (int f = 0; f < 8; ++f) (void)frame([] {}, false);
        for (auto& mp : ms) REQUIRE(scn::is_ready_key(m, mp->id));
        loop.wait_all();
        for (std::size_t i = 0; i < ms.size(); ++i) ms[i]->set_height(0.9f - 0.1f * float(i));
        (void)frame([&] { REQUIRE(m.mark_deformed(*ms[0])); }, false); // its first refit: an update
        loop.wait_all();
        for (std::size_t i = 0; i < ms.size(); ++i) ms[i]->set_height(0.95f - 0.1f * float(i));
        const auto refits_before = m.stats().blas_refit;
        const auto p = frame(
            [&] {
                for (auto& mp : ms) REQUIRE(m.mark_deformed(*mp));
                CHECK(m.pending().refits == 3);
                c.fail_nth = c.fallible_calls + 1; // the pump's next fallible call: the scratch growth
                c.fail_count = 1;
                c.fail_result = VK_ERROR_OUT_OF_DEVICE_MEMORY;
            },
            false);
        CHECK(c.injected == 1);
        c.clear_faults();
        REQUIRE(p.first_error.has_value());
        CHECK(p.first_error->code == rtas::errc::out_of_device_memory);
        CHECK(p.refit_failed >= 1);
        CHECK(p.refit_retried == p.refit_failed);
        CHECK(p.refit + p.refit_failed == 3);
        CHECK(m.pending().refits == p.refit_failed); // kept, not dropped
        CHECK_FALSE(m.settled());
        CHECK(rtas::vk::frame_problems(p).message().find("failed refit") != std::string::npos);
        for (int f = 0; f < 3; ++f) (void)frame([] {}, false);
        CHECK(m.stats().blas_refit - refits_before == 3); // every marked refit happened
        CHECK(m.pending().refits == 0);
        (void)frame([] {}, true);
        loop.wait_all();
        CHECK(scn::mismatches(tr.results(), rays, scn::world(dl.objects), "after the failed refit") == 0);
        m.shutdown();
    }
    CHECK(c.live_objects() == 0);
}

TEST_CASE("a lost device while reading a compacted size gives that compaction up instead of reading every frame") {
    // VK_ERROR_DEVICE_LOST from vkGetQueryPoolResults, once and sticky (as a lost device is). Before, the object
    // kept its query slot and was read again every frame with the same error, so pending().compactions never
    // reached 0 and an engine waiting for settled() waited for ever. Now the BLAS stays as built (uncompacted and
    // valid) and the error says device_lost; a later build on the lost device gives up at once (fatal).
    auto& c = counts();
    for (bool sticky : {false, true}) {
        CAPTURE(sticky);
        c.clear_faults();
        scn::mesh m1(1, 1, 4, 0.2f), m2(2, 1, 4, 0.4f);
        rtas::vk::manager_create_info info;
        info.frames_in_flight = 2;
        info.blas.min_compaction_saving = 0; // lavapipe saves nothing: compact anyway
        {
            auto made = rtas::vk::manager::create(counting_dispatch(), info);
            REQUIRE(made);
            auto& m = *made;
            scn::frame_loop loop(2);
            int query_reads = 0, lost = 0, other_errors = 0;
            for (int f = 1; f <= 12; ++f) {
                VkCommandBuffer cmd = loop.begin();
                REQUIRE(m.begin_frame(loop.frame(), loop.completed()));
                REQUIRE(m.request(m1));
                if (f >= 3) (void)m.request(m2);
                if (f == 3) { // mesh 1 was built in frame 1, which has completed: this pump reads its query first
                    c.fail_nth = c.fallible_calls + 1;
                    c.fail_count = 1;
                    c.fail_result = VK_ERROR_DEVICE_LOST;
                    c.fail_sticky = sticky;
                }
                const int q0 = c[vk_fn::GetQueryPoolResults];
                const auto p = m.pump(cmd);
                query_reads += c[vk_fn::GetQueryPoolResults] - q0;
                if (p.first_error) (p.first_error->code == rtas::errc::device_lost ? lost : other_errors)++;
                loop.submit();
            }
            loop.wait_all();
            CHECK(lost >= 1);
            CHECK(other_errors == 0);
            CHECK(m.blas_builder().stats().compactions_given_up == 1); // mesh 1's, once
            CHECK(m.pending().compactions == 0);
            const auto* e1 = m.cache().get(m.cache().find(1));
            REQUIRE(e1 != nullptr);
            CHECK(rtas::is_ready(e1->state)); // uncompacted, as built
            const auto* e2 = m.cache().get(m.cache().find(2));
            REQUIRE(e2 != nullptr);
            if (sticky) {
                CHECK(query_reads == 1);                         // never read again
                CHECK(e2->state == rtas::blas_state::failed);    // its build failed on the lost device: given up at once
                CHECK(m.stats().blas_failed == 1);
                CHECK(m.pending().builds == 0);
            } else {
                CHECK(rtas::is_ready(e2->state)); // the device came back (the injection was one call): mesh 2 built
                CHECK(m.stats().blas_compacted >= 1); // and compacted
            }
            c.clear_faults();
            m.shutdown();
        }
        CHECK(c.live_objects() == 0);
    }
}

namespace {
struct rres {
    bool created = false;
    int errors = 0, live_after = 0, bad = 0, mism = -1, armed = 0, ready_wo = 0, failed_for_good = 0;
    bool traced = false;
    std::string first;
};
rres run_retained(tracer& tr, int burst_frames_end = 12) {
    auto& c = counts();
    const int live0 = c.live_objects(), bad0 = c.bad_destroys;
    rres r;
    std::vector<std::unique_ptr<scn::mesh>> ms;
    for (std::uint64_t k = 1; k <= 4; ++k) ms.push_back(std::make_unique<scn::mesh>(k, 1, 2, 0.1f * float(k)));
    auto note = [&](const rtas::error& e) { if (r.first.empty()) r.first = e.message; ++r.errors; };
    {
        rtas::vk::manager_create_info info;
        info.frames_in_flight = 2;
        info.tlas.initial_instance_capacity = 4;
        info.blas.min_compaction_saving = 0;
        info.queue.backoff_frames = 1;
        info.queue.max_backoff_frames = 2;
        info.memory.acceleration_structure_block_size = 1u << 20;
        info.memory.scratch_block_size = 1u << 16;
        info.memory.upload_block_size = 1u << 16;
        auto made = rtas::vk::manager::create(counting_dispatch(), info);
        if (!made) { note(made.error()); r.armed = c.fallible_calls; return r; }
        r.created = true;
        auto& m = *made;
        scn::frame_loop loop(2);
        struct placed { scn::object o; rtas::instance_handle h; };
        std::vector<placed> objs;
        std::vector<scn::object> to_add;
        const auto rays = scn::cell_rays(8, 2);
        std::uint32_t id = 1;
        for (int f = 1; f <= burst_frames_end + 24 && !r.traced; ++f) {
            if (f == burst_frames_end + 1) { r.armed = c.fallible_calls; c.clear_faults(); }
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()));
            if (f == 1) for (int i = 0; i < 3; ++i, ++id) to_add.push_back({ms[std::size_t(i)].get(), int(id - 1) % 8, int(id - 1) / 8, id});
            if (f == 4) for (int i = 0; i < 6; ++i, ++id) to_add.push_back({ms[std::size_t(i % 4)].get(), int(id - 1) % 8, int(id - 1) / 8, id});
            for (std::size_t i = 0; i < to_add.size();) {
                const auto& o = to_add[i];
                auto h = m.instances().add(*o.m, o.transform(), rtas::instance_fields{.custom_index = o.id});
                if (!h) { note(h.error()); ++i; continue; }
                objs.push_back({o, *h});
                to_add.erase(to_add.begin() + std::ptrdiff_t(i));
            }
            if (f == 6) {
                (void)m.remove_key(2);
                std::erase_if(objs, [](const placed& p) { return p.o.m->id == 2; });
                std::erase_if(to_add, [](const scn::object& o) { return o.m->id == 2; });
            }
            if (f == 8 && !objs.empty()) {
                objs[0].o.cx = 7; objs[0].o.cy = 1;
                if (auto s = m.instances().set_transform(objs[0].h, objs[0].o.transform()); !s) note(s.error());
            }
            const auto p = m.pump(cmd);
            if (p.first_error) note(*p.first_error);
            auto t = m.build_tlas_retained(cmd);
            if (!t) note(t.error());
            r.ready_wo += scn::ready_without_blas(m);
            bool settled = f > burst_frames_end && to_add.empty() && t.has_value();
            for (const auto& pl : objs) settled = settled && scn::is_ready_key(m, pl.o.m->id);
            if (settled) { tr.record(cmd, m.tlas(), rays); r.traced = true; }
            loop.submit();
        }
        loop.wait_all();
        if (r.traced) {
            std::vector<scn::object> os;
            for (const auto& pl : objs) os.push_back(pl.o);
            r.mism = scn::mismatches(tr.results(), rays, scn::world(os), "retained final");
        }
        m.cache().for_each([&](rtas::blas_handle, const auto& e) { r.failed_for_good += e.state == rtas::blas_state::failed; });
        m.shutdown();
    }
    r.live_after = c.live_objects() - live0;
    r.bad = c.bad_destroys - bad0;
    return r;
}
} // namespace

// The retained path under the same sweep as the draw-list scenario above: instances added over two frames,
// a mesh removed by key, one moved; every fallible call of the first 12 frames fails in turn (bursts of 1 and 4,
// device and host out of memory). Nothing leaks or is destroyed twice, no mesh is ready without a BLAS or failed
// for good, and the final retained TLAS traces like the CPU.
TEST_CASE("every fallible call fails in turn on the retained path; it recovers and traces right") {
    tracer tr(1024);
    auto& c = counts();
    c.clear_faults();
    const rres base = run_retained(tr);
    REQUIRE(base.created);
    CHECK(base.errors == 0);
    CHECK(base.mism == 0);
    CHECK(base.armed > 20); // the sweep reaches the retained TLAS's growth, uploads and flushes
    MESSAGE("retained sweep: " << base.armed << " fallible calls in the armed frames");
    for (VkResult code : {VK_ERROR_OUT_OF_DEVICE_MEMORY, VK_ERROR_OUT_OF_HOST_MEMORY}) {
        for (int burst : {1, 4}) {
            const int runs = sweep_each_call(
                {.code = code, .burst = burst}, [&] { return run_retained(tr); }, [](const rres& r) { return r.armed; },
                [&](const rres& r, int n) {
                    CAPTURE(n);
                    CAPTURE(burst);
                    CAPTURE(r.first);
                    CHECK(r.live_after == 0);
                    CHECK(r.bad == 0);
                    CHECK(r.ready_wo == 0);
                    CHECK(r.failed_for_good == 0);
                    if (r.created) {
                        CHECK(r.traced);
                        CHECK(r.mism == 0);
                    }
                });
            CHECK(runs == base.armed);
        }
    }
}
