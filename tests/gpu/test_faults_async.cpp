// pump_async (builds in their own command buffer, refits and copies in the graphics one) with every fallible call
// failing in turn: at the Vulkan level (counting_dispatch, device and host out of memory) and at the allocator level
// (faulty_allocator: sub-allocations and flushes that reach no fallible Vulkan call, such as the refit builder's
// scratch). Lavapipe has one queue family, so both command buffers go to one queue in order (the single-queue
// path of async builds); the two-family ownership transfers run on the NVIDIA machine (test_device_budgets). The
// scenario: six meshes under a budget of two builds a frame, one deformable and refit five times (every third refit
// a full rebuild), compaction, a removal by key, a frame abandoned after pump_async and one after build_tlas. Each
// run: nothing leaks or is destroyed twice, no mesh is ready without a BLAS or failed for good, no validation
// message, and once the faults are lifted the TLAS traces like the CPU with no refit left pending.
#include <doctest/doctest.h>

#include "support/fault_sweep.hpp"
#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"

#include <rtas/vulkan/manager.hpp>

#include <algorithm>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

using namespace rtas_test;

namespace {

// Two command buffers a frame (build, graphics) and a fence, `in_flight` frames deep.
struct async_loop {
    std::uint32_t n;
    std::vector<VkCommandBuffer> bcmd, gcmd;
    std::vector<VkFence> fence;
    std::vector<bool> pending;
    std::uint64_t frame = 0, completed = 0;
    explicit async_loop(std::uint32_t in_flight) : n(in_flight), bcmd(in_flight), gcmd(in_flight), fence(in_flight), pending(in_flight) {
        auto& c = gpu();
        VkCommandBufferAllocateInfo ai{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
        ai.commandPool = c.pool;
        ai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
        ai.commandBufferCount = n;
        vkAllocateCommandBuffers(c.device, &ai, bcmd.data());
        vkAllocateCommandBuffers(c.device, &ai, gcmd.data());
        for (auto& f : fence) {
            VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
            vkCreateFence(c.device, &fci, nullptr, &f);
        }
    }
    ~async_loop() {
        auto& c = gpu();
        wait_all();
        for (auto f : fence) vkDestroyFence(c.device, f, nullptr);
        vkFreeCommandBuffers(c.device, c.pool, n, bcmd.data());
        vkFreeCommandBuffers(c.device, c.pool, n, gcmd.data());
    }
    std::uint32_t slot() const { return std::uint32_t(frame % n); }
    void begin() {
        ++frame;
        const std::uint32_t s = slot();
        if (pending[s]) {
            vkWaitForFences(gpu().device, 1, &fence[s], VK_TRUE, UINT64_MAX);
            vkResetFences(gpu().device, 1, &fence[s]);
            pending[s] = false;
        }
        if (frame > n) completed = std::max(completed, frame - n);
        VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
        vkResetCommandBuffer(bcmd[s], 0);
        vkResetCommandBuffer(gcmd[s], 0);
        vkBeginCommandBuffer(bcmd[s], &bi);
        vkBeginCommandBuffer(gcmd[s], &bi);
    }
    void submit() {
        const std::uint32_t s = slot();
        vkEndCommandBuffer(bcmd[s]);
        vkEndCommandBuffer(gcmd[s]);
        VkCommandBuffer both[2] = {bcmd[s], gcmd[s]}; // one queue: build first, submission order
        VkSubmitInfo si{VK_STRUCTURE_TYPE_SUBMIT_INFO};
        si.commandBufferCount = 2;
        si.pCommandBuffers = both;
        vkQueueSubmit(gpu().queue, 1, &si, fence[s]);
        pending[s] = true;
    }
    void drop() {
        vkEndCommandBuffer(bcmd[slot()]);
        vkEndCommandBuffer(gcmd[slot()]);
    }
    void wait_all() {
        for (std::uint32_t s = 0; s < n; ++s)
            if (pending[s]) {
                vkWaitForFences(gpu().device, 1, &fence[s], VK_TRUE, UINT64_MAX);
                vkResetFences(gpu().device, 1, &fence[s]);
                pending[s] = false;
            }
    }
};

struct ares {
    bool created = false;
    int errors = 0, live_after = 0, bad = 0, armed = 0, ready_wo = 0, failed_for_good = 0, mism = -1, validation = 0;
    bool traced = false;
    std::uint64_t refit_failed = 0, refit_retried = 0, refits = 0, compacted = 0, backed_off = 0;
    int lost_refits = 0;
    std::string first;
};

// abandon_at: frames abandoned after pump_async (before build_tlas: f == abandon_at; after it: abandon_at + 3).
ares run_async(int armed_end = 12, int abandon_at = 6) {
    auto& c = counts();
    const int live0 = c.live_objects(), bad0 = c.bad_destroys, val0 = validation_message_count();
    ares r;
    auto note = [&](const rtas::error& e) { if (r.first.empty()) r.first = e.message; ++r.errors; };
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.budget = rtas::build_budget{.max_builds = 2};
    info.blas.min_compaction_saving = 0;
    info.blas.compaction_query_capacity = 4;
    info.blas.rebuild_after_updates = 3;
    info.queue.backoff_frames = 1;
    info.queue.max_backoff_frames = 2;
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 4096;
    info.blas.initial_scratch_size = 0; // every scratch grows on first use: refit scratch fails mid-pump
    info.memory.upload_block_size = 1u << 16;
    info.device.async = {.enabled = true, .build_queue_family = gpu().queue_family, .graphics_queue_family = gpu().queue_family};
    {
        auto made = rtas::vk::basic_manager<rtas::keep_all_policy, faulty_allocator>::create(counting_dispatch(), info);
        if (!made) { note(made.error()); r.armed = armed_calls_now(); r.live_after = c.live_objects() - live0; r.bad = c.bad_destroys - bad0; return r; }
        r.created = true;
        auto& m = *made;
        std::vector<std::unique_ptr<scn::mesh>> ms;
        for (std::uint64_t k = 1; k <= 5; ++k) ms.push_back(std::make_unique<scn::mesh>(k, 1, 2, 0.1f * float(k)));
        ms.push_back(std::make_unique<scn::mesh>(6, 1, 2, 0.5f, /*deform=*/true));
        scn::draw_list dl;
        for (std::size_t i = 0; i < ms.size(); ++i) dl.objects.push_back({ms[i].get(), int(i), 0, std::uint32_t(i + 1)});
        const auto rays = scn::cell_rays(8, 2);
        tracer tr(1024);
        {
            async_loop loop(2);
            for (int f = 1; f <= armed_end + 30 && !r.traced; ++f) {
                if (f == armed_end + 1) { r.armed = armed_calls_now(); clear_all_faults(); }
                if (f == 8) { // deform once (GPU idle for the host write), marked below in frames 8 only
                    loop.wait_all();
                    ms[5]->set_height(0.75f);
                }
                loop.begin();
                const std::uint32_t s = loop.slot();
                if (auto bf = m.begin_frame(loop.frame, loop.completed); !bf) { note(bf.error()); loop.drop(); continue; }
                if ((f == 4 || f == 5 || f == 8 || f == 10 || f == 11) && scn::is_ready_key(m, 6))
                    if (auto d = m.mark_deformed(*ms[5]); !d) note(d.error());
                if (f == 8 && !scn::is_ready_key(m, 6)) { // not ready: the deformed geometry is read at build anyway
                    if (m.cache().find(6).valid()) if (auto d = m.mark_deformed(*ms[5]); !d) note(d.error());
                }
                if (f == 7) (void)m.remove_key(2);
                const auto p = m.pump_async(loop.bcmd[s], loop.gcmd[s]);
                if (p.first_error) note(*p.first_error);
                r.refit_failed += p.refit_failed;
                r.refit_retried += p.refit_retried;
                if (m.pending().refits < p.refit_retried) ++r.lost_refits; // a refit kept for retry is still pending
                r.refits += p.refit;
                r.backed_off += p.backed_off;
                if (f == abandon_at) {
                    if (auto ab = m.abandon_frame(); !ab) note(ab.error());
                    loop.drop();
                    continue;
                }
                auto t = m.build_tlas(loop.gcmd[s], dl);
                if (!t) note(t.error());
                else if (t->first_error) note(*t->first_error);
                if (f == abandon_at + 3) {
                    if (auto ab = m.abandon_frame(); !ab) note(ab.error());
                    loop.drop();
                    continue;
                }
                r.ready_wo += scn::ready_without_blas(m);
                bool settled = f > armed_end && t && t->pack.written == dl.objects.size() && m.pending().refits == 0;
                if (settled) { tr.record(loop.gcmd[s], m.tlas(), rays); r.traced = true; }
                loop.submit();
            }
            loop.wait_all();
        }
        if (r.traced) r.mism = scn::mismatches(tr.results(), rays, scn::world(dl.objects), "async final");
        m.cache().for_each([&](rtas::blas_handle, const auto& e) { r.failed_for_good += e.state == rtas::blas_state::failed; });
        r.compacted = m.stats().blas_compacted;
        m.shutdown();
    }
    r.live_after = c.live_objects() - live0;
    r.bad = c.bad_destroys - bad0;
    r.validation = validation_message_count() - val0;
    return r;
}
} // namespace

TEST_CASE("pump_async with every fallible call failing in turn, at the Vulkan and the allocator level") {
    clear_all_faults();
    const ares base = run_async();
    REQUIRE(base.created);
    CHECK(base.errors == 0);
    CHECK(base.traced);
    CHECK(base.mism == 0);
    CHECK(base.refits >= 4);
    CHECK(base.compacted >= 1);
    std::uint64_t retried = 0;
    for (VkResult code : {VK_ERROR_OUT_OF_DEVICE_MEMORY, VK_ERROR_OUT_OF_HOST_MEMORY, allocator_level}) {
        for (int burst : {1, 4}) {
            const int runs = sweep_each_call(
                {.code = code, .burst = burst}, [] { return run_async(); }, [](const ares& r) { return r.armed; },
                [&](const ares& r, int n) {
                    retried += r.refit_retried;
                    CAPTURE(code);
                    CAPTURE(burst);
                    CAPTURE(n);
                    CAPTURE(r.first);
                    CHECK(r.live_after == 0);
                    CHECK(r.bad == 0);
                    CHECK(r.ready_wo == 0);
                    CHECK(r.failed_for_good == 0);
                    CHECK(r.validation == 0);
                    CHECK(r.lost_refits == 0);
                    if (r.created) {
                        CHECK(r.traced);
                        CHECK(r.mism == 0);
                    }
                });
            CHECK(runs > 10);
        }
    }
    CHECK(retried > 0); // the allocator level reached the refit builder's scratch: refits kept and recorded later
}
