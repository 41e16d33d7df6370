// rtas/vulkan/device_budgets.hpp on lavapipe, under validation: the GPU-time budget (timestamps read back without
// waiting, the cost model fitted from them, slices clamped to the time), the byte budget from VK_EXT_memory_budget
// (budget numbers injected through the dispatch table), compaction turning itself off where it saves nothing
// (lavapipe's compacted size is the original's) and staying on where it saves (NVIDIA), and the single-queue path
// of async builds.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"

#include <rtas/vulkan/manager.hpp>
#include <rtas/vulkan/stats_string.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <string>
#include <vector>

using namespace rtas_test;

namespace {

// Meshes of varied size (one strip of n x n quads per surface, n = 2..25: 8 to 1250 triangles a surface), placed one
// per cell of a `cols`-wide grid.
struct stream_scene {
    std::vector<std::unique_ptr<scn::mesh>> meshes;
    scn::draw_list draws;
    int cols = 0;
    stream_scene(int count, int cols_, bool varied = true) : cols(cols_) {
        for (int i = 0; i < count; ++i) {
            const int n = varied ? 2 + (i * 7) % 24 : 4;
            meshes.push_back(std::make_unique<scn::mesh>(std::uint64_t(i + 1), 1 + i % 2, n, 0.1f + 0.01f * float(i % 10)));
            draws.objects.push_back({meshes.back().get(), i % cols, i / cols, std::uint32_t(i + 1)});
        }
    }
    int rows() const { return (int(meshes.size()) + cols - 1) / cols; }
};

rtas::vk::manager_create_info base_info() {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR;
    return info;
}

template <class Manager>
rtas::vk::pump_report frame(Manager& mgr, scn::frame_loop& loop, const scn::draw_list& draws) {
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    auto rep = mgr.pump(cmd);
    CHECK_FALSE(rep.first_error.has_value());
    REQUIRE(mgr.build_tlas(cmd, draws).has_value());
    loop.submit();
    return rep;
}

// ---- memory budget injection: the real query, then the test's numbers for the followed heap -------------------
PFN_vkGetPhysicalDeviceMemoryProperties2 g_real_memory_properties2 = nullptr;
VkDeviceSize g_heap_budget = 0; // injected heapBudget (0: the driver's)
VkDeviceSize g_heap_usage = 0;  // injected heapUsage

void VKAPI_CALL injected_memory_properties2(VkPhysicalDevice pd, VkPhysicalDeviceMemoryProperties2* p) {
    g_real_memory_properties2(pd, p);
    for (auto* s = static_cast<VkBaseOutStructure*>(p->pNext); s != nullptr; s = s->pNext)
        if (s->sType == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MEMORY_BUDGET_PROPERTIES_EXT && g_heap_budget != 0) {
            auto* b = reinterpret_cast<VkPhysicalDeviceMemoryBudgetPropertiesEXT*>(s);
            for (std::uint32_t h = 0; h < p->memoryProperties.memoryHeapCount; ++h) {
                b->heapBudget[h] = g_heap_budget;
                b->heapUsage[h] = g_heap_usage;
            }
        }
}

PFN_vkEnumerateDeviceExtensionProperties g_real_enumerate = nullptr;
// The physical device's extensions without VK_EXT_memory_budget.
VkResult VKAPI_CALL enumerate_without_budget(VkPhysicalDevice pd, const char* layer, std::uint32_t* count,
                                             VkExtensionProperties* out) {
    std::uint32_t n = 0;
    g_real_enumerate(pd, layer, &n, nullptr);
    std::vector<VkExtensionProperties> all(n);
    g_real_enumerate(pd, layer, &n, all.data());
    std::erase_if(all, [](const VkExtensionProperties& e) {
        return std::strcmp(e.extensionName, VK_EXT_MEMORY_BUDGET_EXTENSION_NAME) == 0;
    });
    if (out == nullptr) {
        *count = std::uint32_t(all.size());
        return VK_SUCCESS;
    }
    const std::uint32_t k = std::min<std::uint32_t>(*count, std::uint32_t(all.size()));
    std::copy_n(all.begin(), k, out);
    *count = k;
    return k < all.size() ? VK_INCOMPLETE : VK_SUCCESS;
}

} // namespace

TEST_CASE("GPU-time budget: timestamps read without waiting fit the cost model, and the time clamps each slice") {
    stream_scene sc(160, 16);
    rtas::vk::manager_create_info info = base_info();
    info.compaction = false;
    info.budget = {.max_builds = 64, .max_triangles = 4000}; // the warm-up slices: a few meshes a frame
    info.device.gpu_time.frame_ns = 400e3; // 0.4 ms of lavapipe time per frame
    info.device.gpu_time.queue_family_index = gpu().queue_family;
    info.device.gpu_time.fit.min_samples = 4;
    auto made = rtas::vk::manager::create(gpu().d, info);
    REQUIRE_MESSAGE(made, (made ? "" : made.error().message));
    auto mgr = std::move(*made);
    scn::frame_loop loop(2);

    std::map<std::uint64_t, rtas::vk::pump_report> pumped;
    int clamped = 0, warmup_frames = 0, over_alone = 0;
    std::vector<double> rel_errors;
    for (int f = 0; f < 400; ++f) {
        auto rep = frame(mgr, loop, sc.draws);
        pumped[loop.frame()] = rep;
        const auto st = mgr.device_stats(); // as pump saw it: samples arrive in begin_frame only
        REQUIRE(st.timed);
        if (!st.ready[0]) {
            ++warmup_frames;
            CHECK(st.last_budget.max_cost == 0); // the configured budget until the fit has samples
        } else if (rep.built > 0) {
            // The slice the time allowed: within max_cost as the model priced it, or one job alone.
            const double priced = st.last_budget.cost_per_build * rep.built + st.last_budget.cost_per_triangle * double(rep.triangles);
            CHECK(st.last_budget.max_cost > 0);
            if (rep.built == 1) over_alone += priced > st.last_budget.max_cost;
            else CHECK(priced <= st.last_budget.max_cost * (1 + 1e-9));
            if (mgr.queue().size() > 0 && rep.built < 64) ++clamped; // the configured 64 builds would have taken more
        }
        // The newest timed frame against what the model predicts for its builds now.
        const std::uint64_t timed = st.timer.last_frame;
        if (st.ready[0] && timed != 0 && pumped.count(timed) && pumped[timed].built > 0) {
            const auto& p = pumped[timed];
            const double predicted = st.estimate[0].predict(p.built, double(p.triangles));
            const double measured = st.timer.last_ns[0];
            if (measured > 0) rel_errors.push_back(std::fabs(predicted - measured) / measured);
        }
        if (mgr.queue().empty() && f > 10) break;
    }
    loop.wait_all();
    const auto st = mgr.device_stats();
    MESSAGE("lavapipe build cost: " << st.estimate[0].per_item << " ns per build + " << st.estimate[0].per_unit
                                    << " ns per triangle, " << st.samples[0] << " samples; " << warmup_frames
                                    << " warm-up frames, " << clamped << " clamped, " << over_alone << " alone over");
    CHECK(mgr.queue().empty());
    CHECK(mgr.stats().blas_built == sc.meshes.size());
    CHECK(st.samples[0] >= 4);
    CHECK(st.timer.timed >= st.samples[0]);
    CHECK(st.timer.given_up == 0);
    CHECK(st.estimate[0].per_item + st.estimate[0].per_unit > 0);
    CHECK(warmup_frames >= 4);
    CHECK(clamped > 0);
    // The estimates in the stats string, as integers.
    const std::string text = rtas::vk::stats_string(mgr);
    CHECK(text.find("device:\n  timed: true\n") != std::string::npos);
    CHECK(text.find("  build_samples: " + std::to_string(st.samples[0]) + "\n") != std::string::npos);
    CHECK(text.find("  build_ps_per_unit: " + std::to_string(std::uint64_t(st.estimate[0].per_unit * 1000.0 + 0.5)) + "\n") !=
          std::string::npos);
    // How well the fit predicts lavapipe's frames is reported, not asserted: lavapipe builds on CPU threads that
    // share the machine with the other tests (ctest -j), and its times carry that load (a median error of 0.08 alone,
    // 1.7 beside a parallel suite). Convergence itself is the CPU test's (tests/cpu/test_cost_model.cpp).
    REQUIRE(rel_errors.size() >= 4);
    std::sort(rel_errors.begin(), rel_errors.end());
    MESSAGE("median relative prediction error " << rel_errors[rel_errors.size() / 2]);
    WARN(rel_errors[rel_errors.size() / 2] < 1.0);
}

TEST_CASE("GPU-time budget: a failed timestamp read is the frame's problem, in band, and the next frame reads on") {
    // begin_frame's timestamp read used to drop its error: a lost device showed nowhere in the frame.
    auto& c = counts();
    c.clear_faults();
    stream_scene sc(24, 8);
    rtas::vk::manager_create_info info = base_info();
    info.compaction = false; // the only vkGetQueryPoolResults are the timer's
    info.budget = {.max_builds = 4};
    info.device.gpu_time.frame_ns = 400e3;
    info.device.gpu_time.queue_family_index = gpu().queue_family;
    auto made = rtas::vk::manager::create(counting_dispatch(), info);
    REQUIRE_MESSAGE(made, (made ? "" : made.error().message));
    auto mgr = std::move(*made);
    scn::frame_loop loop(2);
    for (int f = 0; f < 4; ++f) (void)frame(mgr, loop, sc.draws);
    loop.wait_all();
    const auto timed_before = mgr.device_stats().timer.timed;
    VkCommandBuffer cmd = loop.begin();
    c.fail_nth = c.fallible_calls + 1; // begin_frame's first fallible call: a frame's timestamp read
    c.fail_count = 1;
    c.fail_result = VK_ERROR_DEVICE_LOST;
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    CHECK(c.injected == 1);
    c.clear_faults();
    REQUIRE(mgr.problems().timing_error.has_value());
    CHECK(mgr.problems().timing_error->code == rtas::errc::device_lost);
    CHECK(mgr.problems().any());
    CHECK(mgr.problems().message().find("GPU timestamps") != std::string::npos);
    (void)mgr.pump(cmd);
    REQUIRE(mgr.build_tlas(cmd, sc.draws).has_value());
    loop.submit();
    (void)frame(mgr, loop, sc.draws);
    CHECK_FALSE(mgr.problems().timing_error.has_value()); // reset by the next begin_frame
    loop.wait_all();
    (void)frame(mgr, loop, sc.draws);
    CHECK(mgr.device_stats().timer.timed > timed_before); // later frames are timed again
    loop.wait_all();
    mgr.shutdown();
}

TEST_CASE("memory budget: the LRU byte budget follows the reported heap budget, and a drop evicts idle BLAS") {
    rtas::vk::dispatch d = gpu().d;
    g_real_memory_properties2 = d.GetPhysicalDeviceMemoryProperties2;
    d.GetPhysicalDeviceMemoryProperties2 = &injected_memory_properties2;
    g_heap_budget = VkDeviceSize{16} << 30;
    g_heap_usage = VkDeviceSize{1} << 30;

    stream_scene sc(24, 8);
    rtas::vk::manager_create_info info = base_info();
    info.device.memory = {.enabled = true, .fraction = 0.5};
    const rtas::lru_policy configured{.byte_budget = 4096, .min_idle_frames = 2}; // alone, it would evict every idle BLAS
    using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;
    auto made = lru_manager::create(d, info, nullptr, configured);
    REQUIRE_MESSAGE(made, (made ? "" : made.error().message));
    auto mgr = std::move(*made);
    scn::frame_loop loop(2);
    for (int f = 0; f < 40 && !(mgr.queue().empty() && f > 4); ++f) frame(mgr, loop, sc.draws);
    REQUIRE(mgr.queue().empty());
    frame(mgr, loop, sc.draws);
    auto st = mgr.device_stats();
    REQUIRE(st.memory_budget); // lavapipe lists VK_EXT_memory_budget
    const std::uint64_t resident = mgr.cache().resident_bytes();
    CHECK(resident > 0);
    CHECK(st.memory.heap_budget == g_heap_budget);
    CHECK(st.memory.heap_usage == g_heap_usage);
    // fraction x (budget - (usage - what rtas holds)), read at this frame's begin_frame (nothing was built since).
    CHECK(st.byte_budget == std::uint64_t(0.5 * double(g_heap_budget - (g_heap_usage - resident))));
    CHECK(mgr.cache().policy().byte_budget == st.byte_budget);
    CHECK(mgr.stats().blas_evicted == 0);

    // The device reports less headroom: others use all but a quarter of what rtas holds. Only the first 4 meshes
    // stay on screen; the idle ones go, least recently used first, until rtas fits the eighth it may keep.
    g_heap_budget = g_heap_usage - resident + resident / 4;
    scn::draw_list few;
    few.objects.assign(sc.draws.objects.begin(), sc.draws.objects.begin() + 4);
    for (int f = 0; f < 8; ++f) frame(mgr, loop, few);
    loop.wait_all();
    st = mgr.device_stats();
    CHECK(mgr.stats().blas_evicted > 0);
    CHECK(st.byte_budget < resident / 4);
    CHECK(mgr.cache().resident_bytes() < resident);
    CHECK(mgr.cache().resident_bytes() <= std::max<std::uint64_t>(st.byte_budget, 1) + resident / 2);
    mgr.shutdown();
    g_heap_budget = 0;
}

TEST_CASE("memory budget: without VK_EXT_memory_budget the configured byte budget stands") {
    rtas::vk::dispatch d = gpu().d;
    g_real_enumerate = d.EnumerateDeviceExtensionProperties;
    d.EnumerateDeviceExtensionProperties = &enumerate_without_budget;
    rtas::vk::manager_create_info info = base_info();
    info.device.memory = {.enabled = true, .fraction = 0.5};
    using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;
    auto made = lru_manager::create(d, info, nullptr, rtas::lru_policy{.byte_budget = 12345});
    REQUIRE(made);
    auto mgr = std::move(*made);
    stream_scene sc(4, 4);
    scn::frame_loop loop(2);
    for (int f = 0; f < 4; ++f) frame(mgr, loop, sc.draws);
    loop.wait_all();
    CHECK_FALSE(mgr.device_stats().memory_budget);
    CHECK(mgr.cache().policy().byte_budget == 12345);
}

// Decided by what the device measured: lavapipe's compacted size is the original's (0% saved), NVIDIA's driver saves
// about 18-20% (docs/DEVICES.md; also what the nvsim layer makes of lavapipe). Either way the advice must follow the
// measurement: a library that turned compaction off while it saves, or kept it on while it saves nothing, fails.
TEST_CASE("compaction follows the measured saving: off where it saves nothing (lavapipe: 0%) and keeps sampling "
          "rarely, on where it saves (NVIDIA)") {
    const auto& d = counting_dispatch();
    counts().reset();
    stream_scene sc(64, 8);
    rtas::vk::manager_create_info info = base_info();
    info.budget = {.max_builds = 4};
    info.device.compaction = {.min_saving = 0.02, .min_samples = 4, .sample_every = 8, .decay = 1};
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE(made);
    auto mgr = std::move(*made);
    scn::frame_loop loop(2);
    std::vector<int> queries_per_frame;
    for (int f = 0; f < 60 && !(mgr.queue().empty() && f > 20); ++f) {
        const int before = counts()[vk_fn::CmdWriteAccelerationStructuresPropertiesKHR];
        frame(mgr, loop, sc.draws);
        queries_per_frame.push_back(counts()[vk_fn::CmdWriteAccelerationStructuresPropertiesKHR] - before);
    }
    loop.wait_all();
    for (int f = 0; f < 3; ++f) frame(mgr, loop, sc.draws); // the last queries are read
    loop.wait_all();
    const auto st = mgr.device_stats();
    const bool saves = st.compaction_saving >= info.device.compaction.min_saving;
    MESSAGE(gpu().device_name << ": compaction saving " << st.compaction_saving << " over " << st.compaction_samples
                              << " queries, compaction " << std::string(saves ? "pays" : "saves nothing") << ", "
                              << mgr.stats().blas_compacted << " BLAS compacted");
    // NVIDIA's driver really compacts: there the measurement must say so.
    // Where compaction must save: NVIDIA's driver, and lavapipe under the nvsim layer (its build sizes are inflated).
    const char* nvsim = std::getenv("RTAS_EXPECT_NVSIM");
    if (gpu().driver_id == VK_DRIVER_ID_NVIDIA_PROPRIETARY || (nvsim != nullptr && std::string(nvsim) == "1")) CHECK(saves);
    CHECK(mgr.stats().blas_built == sc.meshes.size());
    CHECK(st.compaction_samples >= 4);
    CHECK(mgr.blas_builder().stats().compaction_queries_in_use == 0);
    int queries = 0;
    for (int q : queries_per_frame) queries += q;
    const std::size_t n = queries_per_frame.size();
    REQUIRE(n > 8);
    if (!saves) {
        CHECK_FALSE(st.compaction_enabled);
        CHECK(mgr.stats().blas_compacted == 0); // nothing saved: never copied
        // The first builds asked (4 queries before the first answers arrive, a frame or two of builds more), then
        // only one build in eight.
        CHECK(queries < 32);
        CHECK(st.builds_without_compaction > 24);
        // The last frames of the stream asked for no query at all, or for the rare sample.
        for (std::size_t i = n - 6; i < n; ++i) CHECK(queries_per_frame[i] <= 1);
    } else {
        // Compaction pays: it stays on, every static build asks, and the BLAS are compacted (a few whose own
        // saving is below min_compaction_saving may keep their original).
        CHECK(st.compaction_enabled);
        CHECK(st.compaction_saving < 1.0);
        CHECK(st.builds_without_compaction == 0);
        CHECK(queries == int(sc.meshes.size()));
        CHECK(mgr.stats().blas_compacted > 0);
        CHECK(mgr.stats().blas_compacted * 2 >= sc.meshes.size());
    }
}

TEST_CASE("learn_compaction false: every static build asks for compaction, as before") {
    const auto& d = counting_dispatch();
    counts().reset();
    stream_scene sc(24, 8);
    rtas::vk::manager_create_info info = base_info();
    info.budget = {.max_builds = 4};
    info.device.learn_compaction = false;
    auto made = rtas::vk::manager::create(d, info);
    REQUIRE(made);
    auto mgr = std::move(*made);
    scn::frame_loop loop(2);
    for (int f = 0; f < 12; ++f) frame(mgr, loop, sc.draws);
    loop.wait_all();
    CHECK(counts()[vk_fn::CmdWriteAccelerationStructuresPropertiesKHR] == 24);
    CHECK(mgr.device_stats().compaction_enabled);
}

// async_build_options::transfers(): ownership barriers only across two families with exclusive ownership.
static_assert(!rtas::vk::async_build_options{}.transfers());
static_assert(!rtas::vk::async_build_options{.enabled = true, .build_queue_family = 1, .graphics_queue_family = 1}.transfers());
static_assert(rtas::vk::async_build_options{.enabled = true, .build_queue_family = 1, .graphics_queue_family = 0}.transfers());
static_assert(!rtas::vk::async_build_options{.enabled = true, .build_queue_family = 1, .graphics_queue_family = 0,
                                             .ownership = rtas::vk::queue_ownership::concurrent}
                   .transfers());

TEST_CASE("async builds, single-queue path: builds in their own command buffer and a semaphore; validation-clean") {
    auto& c = gpu();
    stream_scene sc(20, 5);
    auto deform = std::make_unique<scn::mesh>(100, 1, 3, 0.3f, /*deform=*/true);
    sc.draws.objects.push_back({deform.get(), 0, sc.rows(), 100});
    rtas::vk::manager_create_info info = base_info();
    info.budget = {.max_builds = 3};
    info.blas.min_compaction_saving = 0; // lavapipe saves nothing: copy anyway (copies go into the graphics buffer)
    info.device.learn_compaction = false;
    info.device.async = {.enabled = true, .build_queue_family = c.queue_family, .graphics_queue_family = c.queue_family};
    info.device.gpu_time = {.frame_ns = 1e6, .queue_family_index = c.queue_family};
    auto made = rtas::vk::manager::create(c.d, info);
    REQUIRE_MESSAGE(made, (made ? "" : made.error().message));
    auto mgr = std::move(*made);

    // Without the option, pump_async is refused.
    {
        auto plain = rtas::vk::manager::create(c.d, base_info());
        REQUIRE(plain);
        REQUIRE(plain->begin_frame(1, 0));
        VkCommandBuffer cmd = begin_commands();
        auto rep = plain->pump_async(cmd, cmd);
        REQUIRE(rep.first_error.has_value());
        CHECK(rep.first_error->code == rtas::errc::invalid_argument);
        REQUIRE(plain->build_tlas(cmd, sc.draws));
        submit_and_wait(cmd);
    }

    // Two frames in flight; per slot a build and a graphics command buffer, a semaphore between them, one fence.
    constexpr std::uint32_t slots = 2;
    VkCommandBuffer build_cmd[slots], graphics_cmd[slots];
    VkSemaphore built[slots];
    VkFence fence[slots];
    for (std::uint32_t s = 0; s < slots; ++s) {
        build_cmd[s] = *rtas_support::allocate_commands(c);
        graphics_cmd[s] = *rtas_support::allocate_commands(c);
        VkSemaphoreCreateInfo sci{VK_STRUCTURE_TYPE_SEMAPHORE_CREATE_INFO};
        vkCreateSemaphore(c.device, &sci, nullptr, &built[s]);
        VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
        fci.flags = VK_FENCE_CREATE_SIGNALED_BIT;
        vkCreateFence(c.device, &fci, nullptr, &fence[s]);
    }
    tracer tracers[slots];
    const auto rays = scn::cell_rays(sc.cols, sc.rows() + 1);
    std::uint64_t completed = 0;
    int refits = 0, compactions = 0;
    std::uint64_t last = 0;
    for (std::uint64_t frame = 1; frame <= 40; ++frame) {
        const std::uint32_t s = std::uint32_t(frame % slots);
        vkWaitForFences(c.device, 1, &fence[s], VK_TRUE, UINT64_MAX);
        vkResetFences(c.device, 1, &fence[s]);
        if (frame > slots) completed = frame - slots;
        VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
        vkResetCommandBuffer(build_cmd[s], 0);
        vkResetCommandBuffer(graphics_cmd[s], 0);
        vkBeginCommandBuffer(build_cmd[s], &bi);
        vkBeginCommandBuffer(graphics_cmd[s], &bi);
        REQUIRE(mgr.begin_frame(frame, completed));
        if (frame % 3 == 0 && mgr.cache().find(100).valid()) (void)mgr.mark_deformed(*deform); // a refit, same vertices
        auto rep = mgr.pump_async(build_cmd[s], graphics_cmd[s]);
        CHECK_FALSE(rep.first_error.has_value());
        refits += int(rep.refit);
        compactions += int(rep.compaction.recorded);
        REQUIRE(mgr.build_tlas(graphics_cmd[s], sc.draws));
        tracers[s].record(graphics_cmd[s], mgr.tlas(), rays);
        vkEndCommandBuffer(build_cmd[s]);
        vkEndCommandBuffer(graphics_cmd[s]);
        // The engine's semaphore: on one queue submission order would do; the two-queue engine needs it.
        const VkPipelineStageFlags wait_stage = VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR;
        VkSubmitInfo submits[2]{{VK_STRUCTURE_TYPE_SUBMIT_INFO}, {VK_STRUCTURE_TYPE_SUBMIT_INFO}};
        submits[0].commandBufferCount = 1;
        submits[0].pCommandBuffers = &build_cmd[s];
        submits[0].signalSemaphoreCount = 1;
        submits[0].pSignalSemaphores = &built[s];
        submits[1].waitSemaphoreCount = 1;
        submits[1].pWaitSemaphores = &built[s];
        submits[1].pWaitDstStageMask = &wait_stage;
        submits[1].commandBufferCount = 1;
        submits[1].pCommandBuffers = &graphics_cmd[s];
        REQUIRE(vkQueueSubmit(c.queue, 2, submits, fence[s]) == VK_SUCCESS);
        last = frame;
        if (frame > 12 && mgr.queue().empty() && compactions > 0 && refits > 2) break;
    }
    vkWaitForFences(c.device, slots, fence, VK_TRUE, UINT64_MAX);
    CHECK(mgr.queue().empty());
    CHECK(mgr.stats().blas_built == sc.meshes.size() + 1);
    CHECK(refits > 2);
    CHECK(compactions > 0);
    CHECK(mgr.device_stats().samples[0] > 0); // the build phase was timed in the build command buffer
    // The last frame's TLAS holds every mesh and traces like the CPU.
    const auto ref = scn::world(sc.draws.objects);
    CHECK(scn::mismatches(tracers[last % slots].results(), rays, ref, "async single queue") == 0);
    mgr.shutdown();
    for (std::uint32_t s = 0; s < slots; ++s) {
        vkDestroySemaphore(c.device, built[s], nullptr);
        vkDestroyFence(c.device, fence[s], nullptr);
        VkCommandBuffer both[2] = {build_cmd[s], graphics_cmd[s]};
        vkFreeCommandBuffers(c.device, c.pool, 2, both);
    }
}

// ---- two queue families: runs where the device has a second family with compute (the NVIDIA machine); lavapipe
// has one queue family, so these cases skip there. A device of its own on the fixture's instance (its validation
// layer, synchronization validation included, fails the test on any message): the graphics family's queue and
// the second family's, builds submitted to the second and the TLAS built on the first, with the engine's semaphore.
namespace {
struct qmesh {
    std::uint64_t key = 0;
    rtas::surface_desc surface{};
    bool deformable = false;
};
struct qobject {
    const qmesh* m = nullptr;
    rtas::transform3x4 transform{};
    std::uint32_t id = 0;
};
struct qdraws {
    std::vector<qobject> objects;
};
} // namespace

template <>
struct rtas::mesh_traits<qmesh> {
    static std::uint64_t key(const qmesh& m) { return m.key; }
    static std::size_t surface_count(const qmesh&) { return 1; }
    static rtas::surface_desc surface(const qmesh& m, std::size_t) { return m.surface; }
    static bool deformable(const qmesh& m) { return m.deformable; }
};
template <>
struct rtas::draw_traits<qdraws> {
    static const std::vector<qobject>& objects(const qdraws& d) { return d.objects; }
    static const qmesh& mesh(const qobject& o) { return *o.m; }
    static rtas::transform3x4 transform(const qobject& o) { return o.transform; }
    static std::uint32_t custom_index(const qobject& o) { return o.id; }
};

namespace {

void two_queue_streaming(rtas::vk::queue_ownership ownership) {
    auto& c = gpu();
    const rtas::vk::feature_request wanted[] = {{.ray_query = true, .ray_tracing_pipeline = true},
                                                {.ray_query = true, .ray_tracing_pipeline = false},
                                                {.ray_query = false, .ray_tracing_pipeline = true}};
    auto candidates = rtas_support::list_devices(c.inst, wanted);
    REQUIRE(candidates);
    const rtas_support::device_candidate* cand = nullptr;
    for (const auto& k : *candidates)
        if (k.physical_device == c.physical_device) cand = &k;
    REQUIRE(cand != nullptr);
    auto made_dev = rtas_support::create_device(c.inst, *cand, {.async_compute_queue = true});
    REQUIRE_MESSAGE(made_dev, (made_dev ? "" : made_dev.error().message));
    rtas_support::device_context dev = std::move(*made_dev);
    REQUIRE(dev.async_family != UINT32_MAX);
    auto create_semaphore = reinterpret_cast<PFN_vkCreateSemaphore>(vkGetDeviceProcAddr(dev.device, "vkCreateSemaphore"));
    auto destroy_semaphore = reinterpret_cast<PFN_vkDestroySemaphore>(vkGetDeviceProcAddr(dev.device, "vkDestroySemaphore"));
    auto reset_command_buffer = reinterpret_cast<PFN_vkResetCommandBuffer>(vkGetDeviceProcAddr(dev.device, "vkResetCommandBuffer"));

    // 24 meshes of n x n quads in host-visible buffers (written before the first submit: nothing to transfer), one
    // of them deformable (refit on the graphics queue after its build on the other).
    std::vector<rtas_support::buffer> buffers;
    std::vector<std::unique_ptr<qmesh>> meshes;
    qdraws draws;
    for (int i = 0; i < 24; ++i) {
        const int n = 2 + (i * 5) % 20;
        std::vector<float> v;
        std::vector<std::uint32_t> idx;
        for (int y = 0; y <= n; ++y)
            for (int x = 0; x <= n; ++x) v.insert(v.end(), {float(x) / float(n), float(y) / float(n), 0.1f * float(i % 3)});
        for (int y = 0; y < n; ++y)
            for (int x = 0; x < n; ++x) {
                const std::uint32_t a = std::uint32_t(y * (n + 1) + x), b = a + 1, cc = a + std::uint32_t(n + 1), dd = cc + 1;
                idx.insert(idx.end(), {a, b, dd, a, dd, cc});
            }
        const VkDeviceSize vbytes = v.size() * sizeof(float), bytes = vbytes + idx.size() * 4;
        auto b = rtas_support::make_buffer(dev, bytes, geometry_usage, rtas_support::memory_kind::host_visible);
        REQUIRE(b);
        std::memcpy(b->mapped, v.data(), vbytes);
        std::memcpy(static_cast<char*>(b->mapped) + vbytes, idx.data(), idx.size() * 4);
        buffers.push_back(*b);
        auto m = std::make_unique<qmesh>();
        m->key = std::uint64_t(i + 1);
        m->deformable = i == 0;
        m->surface = {.vertex_address = b->address, .vertex_stride = 12, .max_vertex = std::uint32_t((n + 1) * (n + 1) - 1),
                      .index_address = b->address + vbytes, .triangle_count = std::uint32_t(2 * n * n)};
        draws.objects.push_back({m.get(), {{{1, 0, 0, float(i % 6)}, {0, 1, 0, float(i / 6)}, {0, 0, 1, 0}}}, std::uint32_t(i)});
        meshes.push_back(std::move(m));
    }

    rtas::vk::manager_create_info info = base_info();
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    info.budget = {.max_builds = 4};
    info.blas.min_compaction_saving = 0; // copies on the graphics queue of BLAS built on the other, wherever it saves
    info.device.learn_compaction = false;
    info.device.async = {.enabled = true, .build_queue_family = dev.async_family, .graphics_queue_family = dev.queue_family,
                         .ownership = ownership};
    info.device.gpu_time = {.frame_ns = 1e6, .queue_family_index = dev.queue_family};
    if (ownership == rtas::vk::queue_ownership::concurrent)
        info.memory.concurrent_queue_families[0] = dev.queue_family, info.memory.concurrent_queue_families[1] = dev.async_family;
    {
        auto made = rtas::vk::manager::create(dev.d, info);
        REQUIRE_MESSAGE(made, (made ? "" : made.error().message));
        auto mgr = std::move(*made);

        constexpr std::uint32_t slots = 2;
        VkCommandBuffer build_cmd[slots], graphics_cmd[slots];
        VkSemaphore built[slots];
        VkFence fence[slots];
        for (std::uint32_t s = 0; s < slots; ++s) {
            VkCommandBufferAllocateInfo ai{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
            ai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
            ai.commandBufferCount = 1;
            ai.commandPool = dev.async_pool;
            REQUIRE(dev.fn.AllocateCommandBuffers(dev.device, &ai, &build_cmd[s]) == VK_SUCCESS);
            ai.commandPool = dev.pool;
            REQUIRE(dev.fn.AllocateCommandBuffers(dev.device, &ai, &graphics_cmd[s]) == VK_SUCCESS);
            VkSemaphoreCreateInfo sci{VK_STRUCTURE_TYPE_SEMAPHORE_CREATE_INFO};
            REQUIRE(create_semaphore(dev.device, &sci, nullptr, &built[s]) == VK_SUCCESS);
            VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
            fci.flags = VK_FENCE_CREATE_SIGNALED_BIT;
            REQUIRE(dev.fn.CreateFence(dev.device, &fci, nullptr, &fence[s]) == VK_SUCCESS);
        }
        int refits = 0, compactions = 0;
        std::uint64_t completed = 0;
        for (std::uint64_t frame = 1; frame <= 60; ++frame) {
            const std::uint32_t s = std::uint32_t(frame % slots);
            dev.fn.WaitForFences(dev.device, 1, &fence[s], VK_TRUE, UINT64_MAX);
            dev.fn.ResetFences(dev.device, 1, &fence[s]);
            if (frame > slots) completed = frame - slots; // both submissions of that frame are done: its fence
            VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
            reset_command_buffer(build_cmd[s], 0);
            reset_command_buffer(graphics_cmd[s], 0);
            dev.fn.BeginCommandBuffer(build_cmd[s], &bi);
            dev.fn.BeginCommandBuffer(graphics_cmd[s], &bi);
            REQUIRE(mgr.begin_frame(frame, completed));
            if (frame % 4 == 0 && mgr.cache().find(1).valid()) (void)mgr.mark_deformed(*meshes[0]);
            auto rep = mgr.pump_async(build_cmd[s], graphics_cmd[s]);
            CHECK_FALSE(rep.first_error.has_value());
            refits += int(rep.refit);
            compactions += int(rep.compaction.recorded);
            REQUIRE(mgr.build_tlas(graphics_cmd[s], draws));
            dev.fn.EndCommandBuffer(build_cmd[s]);
            dev.fn.EndCommandBuffer(graphics_cmd[s]);
            // The build queue signals; the graphics queue waits at the AS-build stage (rtas/vulkan/async_builds.hpp).
            // The build submission is fenced through the graphics one: it waits for the semaphore.
            VkSubmitInfo b{VK_STRUCTURE_TYPE_SUBMIT_INFO};
            b.commandBufferCount = 1;
            b.pCommandBuffers = &build_cmd[s];
            b.signalSemaphoreCount = 1;
            b.pSignalSemaphores = &built[s];
            REQUIRE(dev.fn.QueueSubmit(dev.async_queue, 1, &b, VK_NULL_HANDLE) == VK_SUCCESS);
            const VkPipelineStageFlags wait_stage = VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR;
            VkSubmitInfo g{VK_STRUCTURE_TYPE_SUBMIT_INFO};
            g.waitSemaphoreCount = 1;
            g.pWaitSemaphores = &built[s];
            g.pWaitDstStageMask = &wait_stage;
            g.commandBufferCount = 1;
            g.pCommandBuffers = &graphics_cmd[s];
            REQUIRE(dev.fn.QueueSubmit(dev.queue, 1, &g, fence[s]) == VK_SUCCESS);
            if (frame > 12 && mgr.queue().empty() && refits > 2 && compactions > 0) break;
        }
        dev.fn.DeviceWaitIdle(dev.device);
        CHECK(mgr.queue().empty());
        CHECK(mgr.stats().blas_built == meshes.size());
        CHECK(refits > 2);
        MESSAGE("two queues: " << compactions << " compaction copies on the graphics queue");
        mgr.shutdown();
        for (std::uint32_t s = 0; s < slots; ++s) {
            destroy_semaphore(dev.device, built[s], nullptr);
            dev.fn.DestroyFence(dev.device, fence[s], nullptr);
            dev.fn.FreeCommandBuffers(dev.device, dev.async_pool, 1, &build_cmd[s]);
            dev.fn.FreeCommandBuffers(dev.device, dev.pool, 1, &graphics_cmd[s]);
        }
    }
    for (auto& b : buffers) rtas_support::destroy(dev, b);
    rtas_support::destroy(dev);
}
} // namespace

TEST_CASE("async builds on a second queue family, exclusive ownership: release and acquire per BLAS (device run)") {
    if (!require_second_compute_family("two-family async builds, exclusive_transfer")) return;
    two_queue_streaming(rtas::vk::queue_ownership::exclusive_transfer);
}

TEST_CASE("async builds on a second queue family, concurrent AS memory: the semaphore alone (device run)") {
    if (!require_second_compute_family("two-family async builds, concurrent")) return;
    two_queue_streaming(rtas::vk::queue_ownership::concurrent);
}
