// The manager's retained path on lavapipe, under validation with synchronization validation (the fixture): a scene
// of retained instances traced every frame, in that frame's command buffer, at 2 and 3 frames in flight with real
// fences (the README's frame loop), through adds, moves, removes, BLAS arrivals, compaction (the BLAS address
// changes), LRU eviction of a mesh whose instances were removed and its return, a BLAS removed under its instances,
// refits and refit rebuilds of a deformable mesh, and an abandoned frame. When a frame's fence is waited, its hits
// must equal a CPU trace of the live instances whose mesh the cache called ready that frame. Counters prove a frame
// uploads 64 bytes per changed record and that a frame in which nothing changed records no build at all (no copy,
// no barrier: the last TLAS is exact), and that such frames allocate nothing on the host. A frame that records
// nothing traces a TLAS another frame built, so every build is checked not to write a TLAS that a frame still in
// flight traces (synchronization validation does not see that hazard across submissions: an in-place update of the
// last TLAS passes it, and fails this check).
#include <doctest/doctest.h>

#include "cpu/alloc_counter.hpp"
#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"

#include <rtas/glm.hpp>
#include <rtas/vulkan/manager.hpp>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

using namespace rtas_test;

namespace {

using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;

constexpr int grid = 6;

struct placed {
    rtas::instance_handle handle{};
    scn::object o{};
};

struct run_stats {
    int traced = 0;
    int mismatched = 0;
    std::uint64_t hits = 0;
    int skipped = 0, updates = 0, rebuilds = 0;
};

// The real device for objects, but the command-recording functions do nothing and flushes succeed: the library's
// host side alone. Nothing is submitted, so every frame may claim the one before it complete.
rtas::vk::dispatch no_recording() {
    rtas::vk::dispatch d = gpu().d;
    d.CmdPipelineBarrier = [](VkCommandBuffer, VkPipelineStageFlags, VkPipelineStageFlags, VkDependencyFlags, std::uint32_t,
                              const VkMemoryBarrier*, std::uint32_t, const VkBufferMemoryBarrier*, std::uint32_t,
                              const VkImageMemoryBarrier*) {};
    d.CmdCopyBuffer = [](VkCommandBuffer, VkBuffer, VkBuffer, std::uint32_t, const VkBufferCopy*) {};
    d.CmdBuildAccelerationStructuresKHR = [](VkCommandBuffer, std::uint32_t, const VkAccelerationStructureBuildGeometryInfoKHR*,
                                             const VkAccelerationStructureBuildRangeInfoKHR* const*) {};
    d.FlushMappedMemoryRanges = [](VkDevice, std::uint32_t, const VkMappedMemoryRange*) { return VK_SUCCESS; };
    return d;
}

void run(std::uint32_t in_flight) {
    auto& c = counts();
    const int live_before = c.live_objects();
    rtas::vk::manager_create_info info;
    info.frames_in_flight = in_flight;
    info.blas.min_compaction_saving = 0; // lavapipe's compaction saves nothing: copy anyway (a new address)
    info.blas.rebuild_after_updates = 2; // the deformable mesh is rebuilt every third refit
    info.tlas.initial_instance_capacity = 2; // the retained buffers grow during the run
    // Instances count as points (the manager knows no mesh bounds), so moving one across this small scene passes
    // the default growth rule: raise it, the moves here must be updates (the rule is tested on the CPU).
    info.retained.policy.max_growth = 100.0;
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 1u << 20;
    info.memory.upload_block_size = 1u << 16;
    // Budget of one byte: every idle BLAS not pinned by a retained instance is evicted after two idle frames.
    auto made = lru_manager::create(counting_dispatch(), info, nullptr, {.byte_budget = 1, .min_idle_frames = 2});
    REQUIRE(made.has_value());
    auto& m = *made;
    run_stats st;
    {
        scn::mesh a(1, 2, 2, 0.2f), b(2, 1, 1, 0.4f), cm(3, 1, 2, 0.6f), d(4, 1, 2, 0.3f, /*deform=*/true);
        std::vector<placed> live;
        std::uint32_t next_id = 1;
        auto add = [&](scn::mesh& mesh, int cx, int cy) {
            placed p;
            p.o = scn::object{&mesh, cx, cy, next_id++};
            auto h = m.instances().add(mesh, p.o.transform(), rtas::instance_fields{.custom_index = p.o.id});
            REQUIRE_MESSAGE(h.has_value(), h.error().message);
            p.handle = *h;
            live.push_back(p);
        };
        auto remove_at = [&](std::size_t i) {
            REQUIRE(m.instances().remove(live[i].handle).has_value());
            CHECK(m.instances().remove(live[i].handle).code() == rtas::errc::stale_handle); // stale forever
            live.erase(live.begin() + std::ptrdiff_t(i));
        };
        auto move = [&](std::size_t i, int cx, int cy) {
            live[i].o.cx = cx;
            live[i].o.cy = cy;
            REQUIRE(m.instances().set_transform(live[i].handle, live[i].o.transform()).has_value());
        };

        scn::frame_loop loop(in_flight);
        scn::frame_traces traces(in_flight, scn::cell_rays(grid, grid), "retained frame");
        std::vector<VkAccelerationStructureKHR> traced(in_flight, VK_NULL_HANDLE); // what each frame in flight traces
        int overwrites_in_flight = 0;

        bool c_evicted = false, c_back = false, b_removed = false, abandoned = false;
        std::uint64_t compacted_before = 0;
        const int frames = 48;
        for (int f = 1; f <= frames; ++f) {
            const bool deform = f == 20 || f == 24 || f == 28 || f == 32;
            if (deform) { // the engine idles: the host may write the vertices
                loop.wait_all();
                traces.check_all(loop.frame());
                d.set_height(0.1f * float(f % 7 + 1));
            }
            VkCommandBuffer cmd = loop.begin();
            const std::uint64_t frame = loop.frame();
            traces.check(loop.slot(), frame - in_flight);
            REQUIRE(m.begin_frame(frame, loop.completed()).has_value());
            CAPTURE(f);

            // The engine's changes, by frame.
            std::size_t moved = 0; // records this frame changes by handle (moves), when nothing else changes
            if (f == 1) {
                add(a, 0, 0);
                add(a, 1, 0);
                add(b, 2, 0);
                add(cm, 3, 0);
                add(d, 0, 1);
            }
            if (f == 9) { move(0, 4, 4); moved = 1; }
            if (f == 11) { move(1, 5, 4); move(2, 5, 5); moved = 2; }
            if (f == 13) remove_at(0);           // a hole: the TLAS is updated, the count stays
            if (f == 14) add(b, 1, 2);           // takes the dead slot: still an update
            if (f == 15) {                       // C's last instance: C is unpinned and may be evicted
                for (std::size_t i = live.size(); i-- > 0;)
                    if (live[i].o.m == &cm) remove_at(i);
            }
            if (f == 16) {                       // one takes C's dead slot, one goes past the built count: a rebuild
                add(a, 2, 3);
                add(a, 3, 3);
            }
            if (!c_evicted && f > 15 && !m.cache().find(cm.id).valid()) c_evicted = true;
            if (f == 26) {                       // C again: requested, built, and its instance appears
                CHECK(c_evicted);
                add(cm, 4, 1);
                c_back = true;
            }
            if (f == 36) {                       // the engine removes B's BLAS under its instances: holes
                CHECK(m.remove(b));
                b_removed = true;
            }
            if (f == 40) (void)m.request(b);     // and asks for it again: its instances come back when built
            if (f == 30) move(0, 3, 2);          // recorded, then abandoned below
            if (deform) REQUIRE(m.mark_deformed(d).has_value());

            const auto p = m.pump(cmd);
            CHECK_MESSAGE(!p.first_error, (p.first_error ? p.first_error->message : ""));
            const int builds_before = c.cmd_build, copies_before = c[vk_fn::CmdCopyBuffer],
                      barriers_before = c.cmd_barrier;
            const std::size_t allocations_before = test::allocations;
            auto t = m.build_tlas_retained(cmd);
            const std::size_t allocations = test::allocations - allocations_before;
            REQUIRE_MESSAGE(t.has_value(), t.error().message);
            CAPTURE(rtas::to_string(t->decision.reason));
            REQUIRE(m.tlas() == t->tlas);
            CHECK(t->bytes == 64 * t->records);
            // A build never writes a TLAS that a frame still in flight (submitted, its fence not waited) traces.
            if (t->decision.action != rtas::build_action::none)
                for (std::uint32_t s = 0; s < in_flight; ++s)
                    if (traces.pending(s) && traced[s] == t->tlas && ++overwrites_in_flight <= 3)
                        FAIL_CHECK("frame " << frame << " builds into the TLAS frame slot " << s << " still traces");
            switch (t->decision.action) {
            case rtas::build_action::none:
                ++st.skipped;
                // Nothing changed: nothing recorded (no build, no copy, no barrier), nothing allocated.
                CHECK(c.cmd_build == builds_before);
                CHECK(c[vk_fn::CmdCopyBuffer] == copies_before);
                CHECK(c.cmd_barrier == barriers_before);
                CHECK(t->records == 0);
                CHECK(allocations == 0);
                break;
            case rtas::build_action::update:
                ++st.updates;
                CHECK(t->updated);
                CHECK(c.cmd_build == builds_before + 1);
                CHECK(t->records >= 1);
                break;
            case rtas::build_action::rebuild:
                ++st.rebuilds;
                CHECK(!t->updated);
                CHECK(t->records == t->count); // a rebuild uploads the whole (compacted) array
                break;
            }
            if (moved != 0 && p.built == 0 && p.refit == 0 && p.compaction.recorded == 0) {
                // Only moves this frame: an update uploading exactly the moved records.
                CHECK(t->decision.action == rtas::build_action::update);
                CHECK(t->records == moved);
                CHECK(t->bytes == 64 * moved);
            }
            if (f == 13) CHECK(t->decision.action == rtas::build_action::update);
            if (f == 16) CHECK(t->decision.reason == rtas::build_reason::count_grew);
            if (f == 31) CHECK(t->decision.reason == rtas::build_reason::requested); // after the abandoned frame
            if (f >= 2 && f <= 8 && p.built == 0 && p.compaction.recorded == 0 && p.refit == 0)
                CHECK(t->decision.action == rtas::build_action::none); // a static scene records nothing
            // Meshes with retained instances are pinned: the one-byte budget never evicts them.
            CHECK(scn::is_ready_key(m, a.id));
            CHECK(scn::ready_without_blas(m) == 0);

            // What this frame's TLAS must hold: the live instances whose mesh is ready now.
            std::vector<scn::object> ready;
            for (const placed& pl : live)
                if (scn::is_ready_key(m, pl.o.m->id)) ready.push_back(pl.o);
            if (f == 36) CHECK(ready.size() < live.size()); // B's instances are holes this frame

            if (f == 30 && !abandoned) { // the engine drops this frame's command buffer
                REQUIRE(m.abandon_frame().has_value());
                loop.drop();
                abandoned = true;
                continue;
            }
            traces.record(cmd, loop.slot(), m.tlas(), scn::world(ready));
            traced[loop.slot()] = m.tlas();
            loop.submit();
            if (f == 3) compacted_before = m.stats().blas_compacted;
        }
        loop.wait_all();
        traces.check_all(loop.frame());
        st.traced = traces.traced();
        st.hits = traces.hits();
        st.mismatched = traces.mismatched();

        MESSAGE("retained, " << in_flight << " in flight: traced " << st.traced << ", hits " << st.hits << ", skipped "
                               << st.skipped << ", updates " << st.updates << ", rebuilds " << st.rebuilds
                               << ", compacted " << m.stats().blas_compacted << ", refit " << m.stats().blas_refit
                               << ", evicted " << m.stats().blas_evicted);
        CHECK(st.mismatched == 0);
        CHECK(overwrites_in_flight == 0);
        CHECK(st.traced >= frames - 6);
        CHECK(st.hits > 0);
        CHECK(st.skipped > 5);
        CHECK(st.updates > 5);
        CHECK(st.rebuilds >= 3); // first build, count grew, after the abandoned frame
        CHECK(m.stats().blas_compacted > compacted_before); // addresses changed under the instances
        CHECK(m.stats().blas_compacted > 0);
        CHECK(m.stats().blas_refit >= 4);
        CHECK(c_evicted);
        CHECK(c_back);
        CHECK(b_removed);
        CHECK(scn::is_ready_key(m, b.id)); // B came back
        CHECK(m.stats().blas_evicted >= 1);
        CHECK(m.stats().tlas_skipped == std::uint64_t(st.skipped));
        const auto* rt = m.retained_tlas();
        REQUIRE(rt != nullptr);
        CHECK(rt->stats().bytes_uploaded == 64 * rt->stats().records_uploaded);
        CHECK(rt->stats().reader_waits == 0); // a free TLAS was always found: no GPU-side wait on readers
        CHECK(rt->stats().instance_reallocations >= 1);

        // Teardown as an engine would: remove everything, let the frames in flight retire it, then shut down.
        while (!live.empty()) remove_at(live.size() - 1);
        for (scn::mesh* mesh : {&a, &b, &cm, &d}) (void)m.remove(*mesh);
        for (std::uint32_t k = 0; k <= in_flight; ++k) {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            (void)m.pump(cmd);
            REQUIRE(m.build_tlas_retained(cmd).has_value());
            loop.submit();
        }
        loop.wait_all();
        CHECK(m.instances().size() == 0);
        m.shutdown();
    }
    CHECK(c.live_objects() == live_before);
}

} // namespace

TEST_CASE("retained: steady frames allocate nothing on the host, static, some or all moving, and upload 64 bytes a mover") {
    // The library's host side alone (no_recording: the validation layer below the recording functions allocates
    // on its own).
    const rtas::vk::dispatch d = no_recording();
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.compaction = false; // no queries: nothing runs to write them
    info.retained.initial_capacity = 1024;
    info.retained.policy.max_growth = 1e9;
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    const auto cmd = reinterpret_cast<VkCommandBuffer>(std::uintptr_t{1}); // never reaches the driver
    {
        // Before any add there is no handle index: an empty span is nothing to do, any other is the wrong size.
        CHECK(m.instances().handles().empty());
        CHECK(m.instances().set_all_transforms({}).has_value());
        const rtas::transform3x4 one[1] = {rtas::identity_transform};
        CHECK(m.instances().set_all_transforms(one).code() == rtas::errc::invalid_argument);
        std::vector<std::unique_ptr<scn::mesh>> meshes;
        for (int i = 0; i < 10; ++i) meshes.push_back(std::make_unique<scn::mesh>(std::uint64_t(i + 1), 1, 1, 0.5f));
        std::vector<rtas::instance_handle> hs;
        std::vector<rtas::instance_handle> movers;
        std::vector<rtas::transform3x4> moved(10);
        REQUIRE(m.begin_frame(1, 0).has_value());
        for (int i = 0; i < 1000; ++i) {
            const rtas::transform3x4 t{{{1, 0, 0, float(i % 40)}, {0, 1, 0, float(i / 40)}, {0, 0, 1, 0}}};
            hs.push_back(*m.instances().add(*meshes[std::size_t(i % 10)], t));
        }
        for (int k = 0; k < 10; ++k) movers.push_back(hs[std::size_t(k * 97)]);
        (void)m.pump(cmd);
        REQUIRE(m.build_tlas_retained(cmd).has_value());
        // Every instance's transform by handle index (set_all_transforms), as an engine moving all of them keeps it.
        REQUIRE(m.instances().handles().size() == 1000);
        std::vector<rtas::transform3x4> all(1000);
        CHECK(m.instances().set_all_transforms(std::span(all).first(999)).code() == rtas::errc::invalid_argument);
        std::size_t steady_allocations = 0;
        int updates = 0, skips = 0, all_moved = 0;
        for (std::uint64_t f = 2; f <= 61; ++f) {
            const int kind = int(f % 3); // 0: every instance moves, 1: ten move, 2: nothing moves
            for (int k = 0; k < 10; ++k) moved[std::size_t(k)] = {{{1, 0, 0, float(k)}, {0, 1, 0, float(f)}, {0, 0, 1, 1}}};
            for (std::size_t i = 0; i < all.size(); ++i)
                all[i] = {{{1, 0, 0, float(i % 40)}, {0, 1, 0, float(i / 40)}, {0, 0, 1, 0.01f * float(f % 2)}}};
            const std::size_t before = test::allocations;
            REQUIRE(m.begin_frame(f, f - 1).has_value());
            if (kind == 0) REQUIRE(m.instances().set_all_transforms(all).has_value());
            if (kind == 1) REQUIRE(m.instances().set_transforms(movers, moved).has_value());
            (void)m.pump(cmd);
            auto t = m.build_tlas_retained(cmd);
            const std::size_t n = test::allocations - before;
            REQUIRE(t.has_value());
            if (f > 10) steady_allocations += n;
            if (kind == 0) {
                CHECK(t->decision.action == rtas::build_action::update);
                CHECK(t->records == 1000); // the ten movers moved back too
                CHECK(t->bytes == 64000);
                CHECK(t->regions == 1); // one run: one copy region
                ++all_moved;
            } else if (kind == 1) {
                CHECK(t->decision.action == rtas::build_action::update);
                CHECK(t->records == 10);
                CHECK(t->bytes == 640);
                ++updates;
            } else {
                CHECK(t->decision.action == rtas::build_action::none);
                CHECK(t->bytes == 0);
                ++skips;
            }
        }
        CHECK(steady_allocations == 0);
        CHECK(all_moved == 20);
        CHECK(updates == 20);
        CHECK(skips == 20);
        m.shutdown();
    }
}

TEST_CASE("retained: a BLAS retired after the last build forces a rebuild; one retired before this frame's build does not; a failed build keeps the rule") {
    // An update reads its source TLAS, and the BLAS that source names must still exist while it runs. A mesh
    // removed after frame 2's TLAS was recorded is retired with frame 2 and may be destroyed once frame 2 completes,
    // before or while frame 3's update runs: frame 3 must rebuild. A mesh removed in frame 4 before its build lives
    // until frame 4 completes: frame 4 may update. Recording is a no-op (as above): only the decisions matter.
    const rtas::vk::dispatch d = no_recording();
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.compaction = false;
    info.retained.policy.max_growth = 1e9;
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    const auto cmd = reinterpret_cast<VkCommandBuffer>(std::uintptr_t{1});
    {
        scn::mesh a(1, 1, 1, 0.5f), b(2, 1, 1, 0.5f), c(3, 1, 1, 0.5f), e(4, 1, 1, 0.5f);
        std::vector<rtas::instance_handle> movers;
        auto frame = [&](std::uint64_t f, auto&& before_build) {
            REQUIRE(m.begin_frame(f, f - 1).has_value());
            const rtas::transform3x4 t{{{1, 0, 0, float(f)}, {0, 1, 0, 0}, {0, 0, 1, 0}}};
            REQUIRE(m.instances().set_transform(movers[0], t).has_value());
            before_build();
            (void)m.pump(cmd);
            auto r = m.build_tlas_retained(cmd);
            REQUIRE(r.has_value());
            return r->decision.action;
        };
        REQUIRE(m.begin_frame(1, 0).has_value());
        // A placement the set refuses requests nothing: no BLAS is queued for it.
        const float nan = std::numeric_limits<float>::quiet_NaN();
        CHECK(m.instances().add(c, {{{nan, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}}}).code() == rtas::errc::non_finite_transform);
        CHECK(m.instances().add(c, rtas::identity_transform, {.mask = 0x1FF}).code() == rtas::errc::out_of_range);
        CHECK(m.cache().size() == 0);
        for (int i = 0; i < 20; ++i) {
            const rtas::transform3x4 t{{{1, 0, 0, float(i)}, {0, 1, 0, 1}, {0, 0, 1, 0}}};
            movers.push_back(*m.instances().add(a, t));
        }
        (void)*m.instances().add(b, rtas::identity_transform);
        (void)*m.instances().add(c, rtas::identity_transform);
        (void)*m.instances().add(e, rtas::identity_transform);
        (void)m.pump(cmd);
        REQUIRE(m.build_tlas_retained(cmd).has_value());
        auto nothing = [] {};
        CHECK(frame(2, nothing) == rtas::build_action::update);
        CHECK(m.remove(b)); // after frame 2's build: b's BLAS is retired with frame 2, and TLAS 2 names it
        CHECK(frame(3, nothing) == rtas::build_action::rebuild);
        CHECK(frame(4, [&] { CHECK(m.remove(c)); }) == rtas::build_action::update); // retired with frame 4
        CHECK(frame(5, nothing) == rtas::build_action::update); // TLAS 4 names the hole BLAS where c was
        // A frame whose record fails after a removal: e's BLAS is retired with frame 6, whose TLAS is never
        // recorded, so frame 7's update would read TLAS 5, which names it, after frame 6 completed: a rebuild.
        REQUIRE(m.begin_frame(6, 5).has_value());
        CHECK(m.remove(e));
        (void)m.pump(cmd);
        CHECK(m.build_tlas_retained(VK_NULL_HANDLE).code() == rtas::errc::invalid_argument);
        CHECK(frame(7, nothing) == rtas::build_action::rebuild);
        CHECK(frame(8, nothing) == rtas::build_action::update); // the note went with frame 7's build
        m.shutdown();
    }
}

TEST_CASE("retained: an update that fails growing its TLAS after a removal keeps the forced rebuild for the next frame") {
    // Frame 2 removes b (its BLAS retired with frame 2), then its update fails creating the TLAS it writes (the
    // first update writes a second TLAS). Frame 3's update would read TLAS 1, which names b's BLAS, destroyed once
    // frame 2 completes: frame 3 must rebuild. Recording is a no-op (as above): only the decisions matter.
    const rtas::vk::dispatch d = with_failing_create_as(no_recording(), VK_ERROR_OUT_OF_DEVICE_MEMORY);
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.compaction = false;
    info.tlas.initial_instance_capacity = 2; // each TLAS is created small and grows when first written
    info.retained.policy.max_growth = 1e9;
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    const auto cmd = reinterpret_cast<VkCommandBuffer>(std::uintptr_t{1});
    {
        scn::mesh a(1, 1, 1, 0.5f), b(2, 1, 1, 0.5f);
        REQUIRE(m.begin_frame(1, 0).has_value());
        for (int i = 0; i < 8; ++i) (void)*m.instances().add(a, {{{1, 0, 0, float(i)}, {0, 1, 0, 0}, {0, 0, 1, 0}}});
        (void)*m.instances().add(b, rtas::identity_transform);
        (void)m.pump(cmd);
        auto first = m.build_tlas_retained(cmd);
        REQUIRE(first.has_value());
        CHECK(first->decision.action == rtas::build_action::rebuild);
        REQUIRE(m.begin_frame(2, 0).has_value()); // frame 1 in flight: the update writes another TLAS, created now
        CHECK(m.remove(b));
        (void)m.pump(cmd);
        create_as_fails() = true;
        auto failed = m.build_tlas_retained(cmd);
        create_as_fails() = false;
        REQUIRE_FALSE(failed.has_value());
        CHECK(failed.code() == rtas::errc::out_of_device_memory);
        REQUIRE(m.begin_frame(3, 2).has_value()); // frame 2 (its command buffer held b's last use) completed
        (void)m.pump(cmd);
        auto third = m.build_tlas_retained(cmd);
        REQUIRE(third.has_value());
        CHECK(third->decision.action == rtas::build_action::rebuild);
        m.shutdown();
    }
}

TEST_CASE("retained: past maxInstanceCount until enough are removed, then a rebuild fits; an abandoned build is not answered") {
    // maxInstanceCount lowered to 100 (what the TLAS paths read from the device).
    const rtas::vk::dispatch d = with_as_properties(no_recording(), [](VkPhysicalDeviceAccelerationStructurePropertiesKHR& p) {
        p.maxInstanceCount = 100;
    });
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.compaction = false;
    info.tlas.initial_instance_capacity = 16; // within the lowered limit
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE_MESSAGE(made.has_value(), (made ? std::string() : made.error().message));
    auto& m = *made;
    const auto cmd = reinterpret_cast<VkCommandBuffer>(std::uintptr_t{1});
    {
        scn::mesh a(1, 1, 1, 0.5f);
        std::vector<rtas::instance_handle> hs;
        auto add = [&](int i) {
            const rtas::transform3x4 t{{{1, 0, 0, float(i % 10)}, {0, 1, 0, float(i / 10)}, {0, 0, 1, 0}}};
            hs.push_back(*m.instances().add(a, t));
        };
        REQUIRE(m.begin_frame(1, 0).has_value());
        for (int i = 0; i < 100; ++i) add(i);
        (void)m.pump(cmd);
        auto first = m.build_tlas_retained(cmd);
        REQUIRE(first.has_value());
        CHECK(first->count == 100);
        // One more than the device takes: refused, in this frame and the next.
        for (std::uint64_t f = 2; f <= 3; ++f) {
            REQUIRE(m.begin_frame(f, f - 1).has_value());
            if (f == 2) add(100);
            (void)m.pump(cmd);
            CHECK(m.build_tlas_retained(cmd).code() == rtas::errc::capacity_exceeded);
        }
        // Twenty removed: 81 live, while 101 slots exist until a rebuild compacts the holes. The rebuild fits.
        REQUIRE(m.begin_frame(4, 3).has_value());
        for (int i = 0; i < 20; ++i) REQUIRE(m.instances().remove(hs[std::size_t(i)]).has_value());
        (void)m.pump(cmd);
        auto fits = m.build_tlas_retained(cmd);
        REQUIRE(fits.has_value());
        CHECK(fits->decision.action == rtas::build_action::rebuild);
        CHECK(fits->count == 81);
        REQUIRE(m.retained_tlas() != nullptr);
        CHECK(m.retained_tlas()->tlas() == fits->tlas);

        // A frame whose build is abandoned: its TLAS never ran, so none is answered until the next build.
        REQUIRE(m.begin_frame(5, 4).has_value());
        REQUIRE(m.instances().set_transform(hs[50], rtas::identity_transform).has_value());
        (void)m.pump(cmd);
        auto lost = m.build_tlas_retained(cmd);
        REQUIRE(lost.has_value());
        CHECK(lost->decision.action == rtas::build_action::update);
        REQUIRE(m.abandon_frame().has_value());
        CHECK(m.retained_tlas()->tlas() == VK_NULL_HANDLE);
        REQUIRE(m.begin_frame(6, 4).has_value());
        (void)m.pump(cmd);
        auto again = m.build_tlas_retained(cmd);
        REQUIRE(again.has_value());
        CHECK(again->decision.action == rtas::build_action::rebuild);
        CHECK(m.retained_tlas()->tlas() == again->tlas);
        m.shutdown();
    }
}

TEST_CASE("retained: a removed mesh's instances wait for its key and come back; remove_mesh drops them; glm transforms") {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.retained.policy.max_growth = 100.0; // instances count as points here: the move must stay an update
    auto made = rtas::vk::manager::create(gpu().d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    {
        scn::mesh a(31, 1, 1, 0.2f), b(32, 1, 1, 0.4f);
        const auto rays = scn::cell_rays(4, 1);
        tracer tr(static_cast<std::uint32_t>(rays.size()));
        scn::frame_loop loop(2);
        // Frames of the retained loop (with `act` in the first) until the manager settled, then one traced frame;
        // returns the mismatches against `expect`.
        auto frames = [&](auto&& act, std::span<const scn::object> expect, const char* what) {
            for (int f = 0; f < 12; ++f) {
                VkCommandBuffer cmd = loop.begin();
                REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
                if (f == 0) act();
                (void)m.pump(cmd);
                auto t = m.build_tlas_retained(cmd);
                REQUIRE_MESSAGE(t.has_value(), t.error().message);
                const bool last = f >= 3 && m.settled();
                if (last) tr.record(cmd, m.tlas(), rays);
                loop.submit();
                if (last) break;
            }
            loop.wait_all();
            return scn::mismatches(tr.results(), rays, scn::world(expect), what);
        };
        auto glm_of = [](const rtas::transform3x4& t) { // column-major, as an engine keeps it
            glm::mat4 g(1.0f);
            for (int r = 0; r < 3; ++r)
                for (int c = 0; c < 4; ++c) g[c][r] = t.m[r][c];
            return g;
        };
        const scn::object oa{&a, 0, 0, 1}, ob{&b, 1, 0, 2}, ob_moved{&b, 3, 0, 2};
        rtas::instance_handle ha{}, hb{};
        CHECK(frames([&] {
            ha = m.instances().add(a, glm_of(oa.transform()), {.custom_index = oa.id}).value(); // a glm::mat4
            hb = m.instances().add(b, ob.transform(), {.custom_index = ob.id}).value();
        }, std::vector{oa, ob}, "both added") == 0);
        // The mesh is removed (its BLAS retired): its instance is an invisible hole, still in the set.
        CHECK(frames([&] { CHECK(m.remove(a)); }, std::vector{ob}, "a removed") == 0);
        CHECK(m.instances().contains(ha));
        // Built again under the same key (a level streamed back in): the waiting placement comes back.
        CHECK(frames([&] { REQUIRE(m.request(a).has_value()); }, std::vector{oa, ob}, "a back") == 0);
        // remove_mesh drops every instance of the mesh for good; set_transform takes a glm::mat4 too.
        CHECK(frames([&] {
            CHECK(m.instances().remove_mesh(a) == 1);
            CHECK(m.instances().remove_mesh(a) == 0);
            REQUIRE(m.instances().set_transform(hb, glm_of(ob_moved.transform())).has_value());
            // What compiled before the transform_source overloads still does: a braced list, a type that converts.
            REQUIRE(m.instances().set_transform(hb, {{{1, 0, 0, 3}, {0, 1, 0, 0}, {0, 0, 1, 0}}}).has_value());
            struct engine_matrix {
                rtas::transform3x4 t;
                operator rtas::transform3x4() const { return t; }
            };
            REQUIRE(m.instances().set_transform(hb, engine_matrix{ob_moved.transform()}).has_value());
        }, std::vector{ob_moved}, "a's instances removed, b moved") == 0);
        CHECK_FALSE(m.instances().contains(ha));
        CHECK(m.instances().size() == 1);
        CHECK(frames([&] { (void)m.request(a); }, std::vector{ob_moved}, "a built, no instance") == 0);
        loop.wait_all();
    }
    m.shutdown();
}

TEST_CASE("retained: one frame in flight (updates in place)") { run(1); }
TEST_CASE("retained: two frames in flight") { run(2); }
TEST_CASE("retained: three frames in flight") { run(3); }
