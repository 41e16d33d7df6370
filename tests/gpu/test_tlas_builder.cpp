// rtas::vk::basic_tlas_builder on lavapipe under validation + synchronization validation: builds traced against the
// CPU, legal updates only, geometric growth over 300 frames with two real frames in flight, staged mode, build and
// ray queries in one command buffer relying on the builder's barriers, and a counting dispatch table proving the
// builder never submits or waits and allocates nothing in steady state.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp" // counting_dispatch, counts
#include "support/tlas_test_util.hpp"

#include <cmath>
#include <cstdint>
#include <type_traits>
#include <vector>

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/memory.hpp>
#include <rtas/vulkan/tlas_builder.hpp>

using namespace rtas_test;
using rtas::vk::garbage;
using rtas::vk::garbage_deleter;
using rtas::vk::memory_kind;
using builder_t = rtas::vk::basic_tlas_builder<simple_allocator>;
using retire_ring = rtas::basic_deferred_delete<garbage, garbage_deleter<simple_allocator>>;

namespace {
// What most tests start from, in the order that tears down safely: the fixture's device, an allocator, a retire
// ring over it, the test BLAS.
struct tlas_env {
    gpu_context& c = gpu();
    simple_allocator alloc{&c.d};
    retire_ring retire{{}, garbage_deleter<simple_allocator>{&c.d, &alloc}};
    test_blas blas;
};

// Traces rays through tlas in cmd, submits frame f, waits for it, and answers how many rays hit otherwise than the
// CPU reference of `scene` (0: the TLAS is right).
int traced_mismatches(tracer& tr, frame_ring& frames, std::uint64_t f, VkCommandBuffer cmd, VkAccelerationStructureKHR tlas,
                      const test_blas& blas, const std::vector<scene_instance>& scene, const std::vector<ray>& rays) {
    tr.record(cmd, tlas, rays);
    frames.submit(f);
    frames.wait(f);
    return compare_hits(tr.results(), world_triangles(blas, scene), rays);
}
} // namespace

static_assert(rtas::vk::allocator<simple_allocator>);
// Move construction only moves members; move assignment frees the old resources through the allocator, which may
// allocate (block_allocator's sorted free list): not noexcept, so bad_alloc propagates instead of terminating.
static_assert(std::is_nothrow_move_constructible_v<rtas::vk::tlas_builder>);
static_assert(!std::is_nothrow_move_assignable_v<rtas::vk::tlas_builder>, "tlas_builder's move-assignment may allocate");
static_assert(rtas::vk::garbage_ring<retire_ring>);

namespace {

// The commands the builder records, in order, with the barrier masks (captured through the dispatch table).
struct recorded_command {
    char kind; // 'b' barrier, 'B' build, 'c' copy
    VkPipelineStageFlags src_stages = 0, dst_stages = 0;
    VkAccessFlags src_access = 0, dst_access = 0;
    VkBuildAccelerationStructureModeKHR mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
    bool in_place = false;
};
std::vector<recorded_command> g_log;
PFN_vkCmdPipelineBarrier g_real_barrier = nullptr;
PFN_vkCmdBuildAccelerationStructuresKHR g_real_build = nullptr;
PFN_vkCmdCopyBuffer g_real_copy = nullptr;

VKAPI_ATTR void VKAPI_CALL log_barrier(VkCommandBuffer cmd, VkPipelineStageFlags src, VkPipelineStageFlags dst,
                                       VkDependencyFlags dep, std::uint32_t nm, const VkMemoryBarrier* m, std::uint32_t nb,
                                       const VkBufferMemoryBarrier* b, std::uint32_t ni, const VkImageMemoryBarrier* i) {
    recorded_command r{'b', src, dst};
    for (std::uint32_t k = 0; k < nm; ++k) {
        r.src_access |= m[k].srcAccessMask;
        r.dst_access |= m[k].dstAccessMask;
    }
    g_log.push_back(r);
    g_real_barrier(cmd, src, dst, dep, nm, m, nb, b, ni, i);
}
VKAPI_ATTR void VKAPI_CALL log_build(VkCommandBuffer cmd, std::uint32_t n, const VkAccelerationStructureBuildGeometryInfoKHR* infos,
                                     const VkAccelerationStructureBuildRangeInfoKHR* const* ranges) {
    recorded_command r{'B'};
    r.mode = infos[0].mode;
    r.in_place = infos[0].srcAccelerationStructure == infos[0].dstAccelerationStructure;
    g_log.push_back(r);
    g_real_build(cmd, n, infos, ranges);
}
VKAPI_ATTR void VKAPI_CALL log_copy(VkCommandBuffer cmd, VkBuffer src, VkBuffer dst, std::uint32_t n, const VkBufferCopy* regions) {
    g_log.push_back({'c'});
    g_real_copy(cmd, src, dst, n, regions);
}
rtas::vk::dispatch logging_dispatch(const rtas::vk::dispatch& in) {
    rtas::vk::dispatch out = in;
    g_real_barrier = in.CmdPipelineBarrier;
    g_real_build = in.CmdBuildAccelerationStructuresKHR;
    g_real_copy = in.CmdCopyBuffer;
    out.CmdPipelineBarrier = log_barrier;
    out.CmdBuildAccelerationStructuresKHR = log_build;
    out.CmdCopyBuffer = log_copy;
    return out;
}

// What the barrier tests share: the logging table over the fixture's, an allocator whose garbage goes through a
// retire ring, a BLAS to instance; the build stage and the reader stages the builders are given (compute only here).
struct logged_setup {
    gpu_context& c = gpu();
    const rtas::vk::dispatch ld = logging_dispatch(c.d);
    simple_allocator alloc{&c.d};
    retire_ring retire{{}, garbage_deleter<simple_allocator>{&c.d, &alloc}};
    test_blas blas;
};
constexpr VkPipelineStageFlags build_stage = VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR;
constexpr VkPipelineStageFlags readers = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
bool has(VkFlags set, VkFlags bits) { return (set & bits) == bits; }

// Counts only the builder's own calls (the test's submits and waits go through volk, not the table).
struct in_builder {
    in_builder() { counts().counting = true; }
    ~in_builder() { counts().counting = false; }
};

// One frame: write the scene into the builder's view and record the build.
rtas::vk::tlas_frame build_frame(builder_t& b, retire_ring& retire, VkCommandBuffer cmd, std::uint64_t frame,
                                 const test_blas& blas, const std::vector<scene_instance>& scene) {
    const auto n = static_cast<std::uint32_t>(scene.size());
    auto view = b.instances(frame, n);
    REQUIRE(view);
    CHECK(view->capacity >= n);
    CHECK(view->address % rtas::instance_buffer_alignment == 0);
    write_scene(blas, scene, view->records());
    auto r = b.record(cmd, frame, n, blas_key(scene, blas), retire);
    REQUIRE_MESSAGE(r, (r ? "" : r.error().message));
    CHECK(r->count == n);
    CHECK(r->tlas != VK_NULL_HANDLE);
    CHECK(r->address != 0);
    return *r;
}

std::vector<scene_instance> grid(std::uint32_t n) {
    std::vector<scene_instance> s;
    for (std::uint32_t i = 0; i < n; ++i) s.push_back(grid_instance(i, 5));
    return s;
}

} // namespace

TEST_CASE("TLAS over hand-built BLAS traces like the CPU; updates only when legal") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    auto made = builder_t::create(c.d, alloc, {.frames_in_flight = 2, .options = {.initial_instance_capacity = 16, .rebuild_every = 4}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    tracer tr;
    frame_ring frames(2);

    std::vector<scene_instance> scene = grid(12);
    std::uint64_t frame = 0;
    // Records frame `frame` and a trace of the same scene into ONE command buffer, submits, waits, compares.
    auto step = [&](const std::vector<scene_instance>& s) {
        VkCommandBuffer cmd = frames.begin(frame);
        retire.collect(frames.completed_plus_one() == 0 ? 0 : frames.completed_plus_one() - 1);
        auto r = build_frame(b, retire, cmd, frame, blas, s);
        auto rays = scene_rays(s, grid(14));
        tr.record(cmd, r.tlas, rays);
        frames.submit(frame);
        frames.wait(frame);
        int n_hit = 0;
        CHECK(compare_hits(tr.results(), world_triangles(blas, s), rays, &n_hit) == 0);
        CHECK(n_hit >= static_cast<int>(s.size()));
        ++frame;
        return r;
    };

    CHECK_FALSE(step(scene).updated); // first frame: a build

    for (auto& s : scene) { s.x += 0.3f; s.y -= 0.2f; s.z += 0.5f; } // moved: same count, same BLAS
    auto r1 = step(scene);
    CHECK(r1.updated);
    for (auto& s : scene) { s.x -= 0.6f; }
    CHECK(step(scene).updated);

    scene.push_back(grid_instance(12, 5)); // changed count: rebuild
    CHECK_FALSE(step(scene).updated);
    CHECK(step(scene).updated);

    scene[3].use_tri = !scene[3].use_tri; // changed BLAS set: rebuild
    CHECK_FALSE(step(scene).updated);
    CHECK(step(scene).updated);

    b.request_rebuild();
    CHECK_FALSE(step(scene).updated);

    // rebuild_every = 4: at most 4 consecutive updates, then a build.
    std::vector<bool> pattern;
    for (int i = 0; i < 6; ++i) {
        scene[0].z += 0.1f;
        pattern.push_back(step(scene).updated);
    }
    CHECK(pattern == std::vector<bool>{true, true, true, true, false, true});

    scene.pop_back(); // fewer instances: rebuild, capacity kept
    CHECK_FALSE(step(scene).updated);
    CHECK(b.instance_capacity() == 16);
    CHECK(b.stats().instance_reallocations == 0);
    CHECK(b.stats().updates + b.stats().builds == frame);
    MESSAGE("builds " << b.stats().builds << ", updates " << b.stats().updates);
}

TEST_CASE("a changed instance count rebuilds even when the caller's order_key stays the same") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    auto made = builder_t::create(c.d, alloc, {.options = {.initial_instance_capacity = 8}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    tracer tr;
    frame_ring frames(2);
    // All quads, one constant key: only the count tells the frames apart.
    std::vector<scene_instance> scene;
    for (std::uint32_t i = 0; i < 5; ++i) scene.push_back(grid_instance(i, 5, false));
    const std::uint64_t key = 42;
    const int counts[] = {5, 5, 6, 6, 4, 4, 4};
    const bool expect_update[] = {false, true, false, true, false, true, true};
    for (std::uint64_t f = 0; f < 7; ++f) {
        while (scene.size() < std::size_t(counts[f])) scene.push_back(grid_instance(std::uint32_t(scene.size()), 5, false));
        while (scene.size() > std::size_t(counts[f])) scene.pop_back();
        for (auto& s : scene) s.z = 0.1f * float(f);
        VkCommandBuffer cmd = frames.begin(f);
        auto view = b.instances(f, std::uint32_t(scene.size()));
        REQUIRE(view);
        write_scene(blas, scene, view->records());
        auto r = b.record(cmd, f, std::uint32_t(scene.size()), key, retire);
        REQUIRE(r);
        CHECK(r->updated == expect_update[f]);
        CHECK(traced_mismatches(tr, frames, f, cmd, r->tlas, blas, scene, scene_rays(scene, grid(8))) == 0);
    }
}

TEST_CASE("allow_update = false always rebuilds") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    auto made = builder_t::create(c.d, alloc, {.options = {.allow_update = false}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    frame_ring frames(2);
    auto scene = grid(4);
    for (std::uint64_t f = 0; f < 4; ++f) {
        VkCommandBuffer cmd = frames.begin(f);
        CHECK_FALSE(build_frame(b, retire, cmd, f, blas, scene).updated);
        frames.submit(f);
    }
    frames.wait_all();
}

TEST_CASE("300 frames, +1 instance per frame, 2 frames in flight: geometric growth and correct traces") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    const std::uint32_t initial = 2, final_count = 300;
    auto made = builder_t::create(c.d, alloc, {.frames_in_flight = 2, .options = {.initial_instance_capacity = initial}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    const int upload_after_create = alloc.count(memory_kind::upload);
    CHECK(upload_after_create == 1);
    tracer tr;
    frame_ring frames(2);

    const std::vector<std::uint64_t> checkpoints = {0, 1, 2, 7, 64, 150, 299};
    std::size_t next_check = 0;
    std::vector<scene_instance> scene;
    int traced = 0;
    for (std::uint64_t f = 0; f < final_count; ++f) {
        scene.push_back(grid_instance(static_cast<std::uint32_t>(f)));
        VkCommandBuffer cmd = frames.begin(f); // waits for frame f - 2 (real fence)
        if (frames.completed_plus_one() > 0) retire.collect(frames.completed_plus_one() - 1);
        auto r = build_frame(b, retire, cmd, f, blas, scene);
        CHECK_FALSE(r.updated); // the count changes every frame: never an update
        const bool check = next_check < checkpoints.size() && checkpoints[next_check] == f;
        std::vector<ray> rays;
        if (check) {
            rays = scene_rays(scene);
            tr.record(cmd, r.tlas, rays);
        }
        frames.submit(f);
        if (check) {
            ++next_check;
            frames.wait(f);
            CHECK(compare_hits(tr.results(), world_triangles(blas, scene), rays) == 0);
            ++traced;
        }
    }
    frames.wait_all();
    CHECK(traced == static_cast<int>(checkpoints.size()));

    // The documented bound: ceil(log2(final / initial)) ring growths, each one allocation of upload memory.
    const auto expected = static_cast<std::uint32_t>(std::ceil(std::log2(double(final_count) / initial)));
    const auto& st = b.stats();
    CHECK(st.instance_reallocations == expected);
    // The acceptance bound: reallocations <= log2 of the final count (8 <= 8.2 here; the seed: ~300).
    CHECK(double(st.instance_reallocations) <= std::log2(double(final_count)));
    CHECK(alloc.count(memory_kind::upload) == upload_after_create + static_cast<int>(expected));
    CHECK(b.instance_capacity() == 512);
    MESSAGE("300 frames: instance reallocations " << st.instance_reallocations << " (bound " << expected
                                                  << "), storage reallocations " << st.storage_reallocations
                                                  << " (2 TLAS), scratch reallocations " << st.scratch_reallocations
                                                  << ", AS allocations " << alloc.count(memory_kind::acceleration_structure)
                                                  << ", scratch allocations " << alloc.count(memory_kind::scratch)
                                                  << ", retire ring pending " << retire.size());
    CHECK(st.storage_reallocations <= 2 * (expected + 1));
    CHECK(st.scratch_reallocations <= expected + 1);
}

TEST_CASE("staged instance memory traces the same as host-visible") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    auto hv = builder_t::create(c.d, alloc, {.options = {.initial_instance_capacity = 4}});
    auto sg = builder_t::create(c.d, alloc, {.options = {.initial_instance_capacity = 4,
                                             .instance_memory = rtas::vk::instance_memory_mode::staged}});
    REQUIRE(hv);
    REQUIRE(sg);
    CHECK(alloc.count(memory_kind::device_instances) == 1);
    builder_t a = std::move(*hv), s = std::move(*sg);
    tracer ta, ts(1u << 12);
    frame_ring frames(2);
    std::vector<scene_instance> scene = grid(3);
    for (std::uint64_t f = 0; f < 8; ++f) {
        if (f % 2 == 0) scene.push_back(grid_instance(static_cast<std::uint32_t>(scene.size()), 5)); // grows past 4
        else for (auto& i : scene) i.z += 0.2f;                                                       // then updates
        VkCommandBuffer cmd = frames.begin(f);
        if (frames.completed_plus_one() > 0) retire.collect(frames.completed_plus_one() - 1);
        auto ra = build_frame(a, retire, cmd, f, blas, scene);
        auto rs = build_frame(s, retire, cmd, f, blas, scene);
        CHECK(ra.updated == rs.updated);
        CHECK(rs.updated == (f % 2 == 1));
        auto rays = scene_rays(scene, grid(10));
        ta.record(cmd, ra.tlas, rays);
        ts.record(cmd, rs.tlas, rays);
        frames.submit(f);
        frames.wait(f);
        const auto ha = ta.results(), hs = ts.results();
        const auto world = world_triangles(blas, scene);
        CHECK(compare_hits(ha, world, rays) == 0);
        CHECK(compare_hits(hs, world, rays) == 0);
        int differ = 0;
        for (std::size_t i = 0; i < ha.size(); ++i)
            differ += (ha[i].committed != hs[i].committed || ha[i].t != hs[i].t || ha[i].instance_id != hs[i].instance_id);
        CHECK(differ == 0);
    }
    CHECK(s.stats().instance_reallocations == 1);
    CHECK(alloc.count(memory_kind::device_instances) == 2);
}

TEST_CASE("BLAS build, TLAS build and ray queries in ONE command buffer, ordered only by the builder's barriers") {
    auto& c = gpu();
    simple_allocator alloc(&c.d);
    retire_ring retire({}, garbage_deleter<simple_allocator>{&c.d, &alloc});
    auto made = builder_t::create(c.d, alloc, {});
    REQUIRE(made);
    builder_t b = std::move(*made);
    tracer tr;
    // The BLAS are built in the same command buffer, right before the TLAS: the builder's pre-build barrier
    // (AS build write -> AS build read) orders them; its post-build barrier orders the ray queries.
    const std::vector<float> qv = {-0.5f, -0.5f, 0, 0.5f, -0.5f, 0, -0.5f, 0.5f, 0, 0.5f, 0.5f, 0};
    const std::vector<std::uint32_t> qi = {0, 1, 3, 0, 3, 2};
    VkCommandBuffer cmd = begin_commands();
    hand_as quad = hand_triangle_blas(cmd, qv, qi);
    std::vector<scene_instance> scene = grid(10);
    auto view = b.instances(0, 10);
    REQUIRE(view);
    std::vector<cpu_triangle> world;
    for (std::uint32_t i = 0; i < 10; ++i) {
        auto& inst = view->records()[i];
        inst = {};
        const float m[12] = {1, 0, 0, scene[i].x, 0, 1, 0, scene[i].y, 0, 0, 1, scene[i].z};
        std::memcpy(&inst.transform, m, sizeof(m));
        inst.instanceCustomIndex = (100 + i) & 0xFFFFFFu;
        inst.mask = 0xFF;
        inst.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
        inst.accelerationStructureReference = quad.address;
        for (std::uint32_t p = 0; p < 2; ++p) {
            auto v = [&](std::uint32_t k) {
                const auto idx = qi[p * 3 + k];
                return transform_point(m, {qv[idx * 3], qv[idx * 3 + 1], qv[idx * 3 + 2]});
            };
            world.push_back({v(0), v(1), v(2), std::int32_t(100 + i), std::int32_t(i), std::int32_t(p), 0, true});
        }
    }
    auto r = b.record(cmd, 0, 10, quad.address, retire);
    REQUIRE(r);
    auto rays = scene_rays(scene, grid(12));
    tr.record(cmd, r->tlas, rays); // no pre-barrier of the tracer's own
    submit_and_wait(cmd);
    CHECK(compare_hits(tr.results(), world, rays) == 0);
    destroy(quad);
}

TEST_CASE("counting dispatch: no submit or wait by the builder, no allocation in steady state, no synchronization2") {
    auto& c = gpu();
    const rtas::vk::dispatch cd = counting_dispatch(c.d);
    simple_allocator alloc(&cd); // the allocator goes through the counting table too
    retire_ring retire({}, garbage_deleter<simple_allocator>{&cd, &alloc});
    test_blas blas;
    counts().reset();
    counts().counting = false;
    auto made = [&] {
        in_builder guard;
        return builder_t::create(cd, alloc, {.frames_in_flight = 2, .options = {.initial_instance_capacity = 8}});
    }();
    REQUIRE(made);
    builder_t b = std::move(*made);
    frame_ring frames(2);

    auto allocs = [] {
        return counts()[vk_fn::AllocateMemory] + counts()[vk_fn::CreateBuffer] + counts()[vk_fn::CreateAccelerationStructureKHR] +
               counts()[vk_fn::CreateQueryPool];
    };
    int steady_frames = 0, steady_allocs = 0, growth_allocs = 0;
    std::vector<scene_instance> scene;
    for (std::uint64_t f = 0; f < 100; ++f) {
        if (f < 40) scene.push_back(grid_instance(static_cast<std::uint32_t>(f)));
        else for (auto& s : scene) s.z = 0.01f * float(f % 7); // steady: same count, moving (updates + rebuilds)
        VkCommandBuffer cmd = frames.begin(f);
        if (frames.completed_plus_one() > 0) retire.collect(frames.completed_plus_one() - 1);
        const auto before = b.stats();
        const int a0 = allocs();
        {
            in_builder guard;
            build_frame(b, retire, cmd, f, blas, scene);
        }
        const auto after = b.stats();
        const bool grew = after.instance_reallocations != before.instance_reallocations ||
                          after.storage_reallocations != before.storage_reallocations ||
                          after.scratch_reallocations != before.scratch_reallocations;
        if (grew) growth_allocs += allocs() - a0;
        else {
            ++steady_frames;
            steady_allocs += allocs() - a0;
        }
        frames.submit(f);
    }
    frames.wait_all();
    CHECK(steady_allocs == 0);
    CHECK(steady_frames >= 60);
    CHECK(growth_allocs > 0); // the counters do see the builder's allocations
    CHECK(counts()[vk_fn::CmdBuildAccelerationStructuresKHR] == 100);
    CHECK(counts()[vk_fn::CmdPipelineBarrier] == 200); // host-visible mode: one before, one after each build
    CHECK(b.stats().updates > 0);
    counts().counting = true;
    MESSAGE("100 frames: " << steady_frames << " steady frames with 0 allocations; growth frames made " << growth_allocs
                           << " Vulkan allocations/creations; builds " << b.stats().builds << ", updates "
                           << b.stats().updates << "; GetAccelerationStructureBuildSizesKHR calls "
                           << counts()[vk_fn::GetAccelerationStructureBuildSizesKHR]);
}

TEST_CASE("errors, not crashes: bad create-info, misuse and allocation failure leave the state unchanged") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;

    CHECK(builder_t::create(c.d, alloc, {.frames_in_flight = 0}).code() == rtas::errc::invalid_argument);
    CHECK(builder_t::create(c.d, alloc, {.options = {.initial_instance_capacity = 0}}).code() == rtas::errc::invalid_argument);
    CHECK(builder_t::create(c.d, alloc, {.options = {.growth_factor = 1}}).code() == rtas::errc::invalid_argument);
    CHECK(builder_t::create(c.d, alloc, {.options = {.reader_stages = 0}}).code() == rtas::errc::invalid_argument);
    alloc.fail_next = true;
    CHECK(builder_t::create(c.d, alloc, {}).code() == rtas::errc::out_of_device_memory);
    CHECK(alloc.live == 0);

    auto made = builder_t::create(c.d, alloc, {.options = {.initial_instance_capacity = 4}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    frame_ring frames(2);
    auto scene = grid(4);

    VkCommandBuffer cmd = frames.begin(0);
    // record before instances()
    CHECK(b.record(cmd, 0, 4, 1, retire).code() == rtas::errc::invalid_argument);
    // count above what instances() was asked for
    REQUIRE(b.instances(0, 3));
    CHECK(b.record(cmd, 0, 4, 1, retire).code() == rtas::errc::capacity_exceeded);
    CHECK(b.record(VK_NULL_HANDLE, 0, 3, 1, retire).code() == rtas::errc::invalid_argument);
    CHECK(b.stats().builds == 0);
    build_frame(b, retire, cmd, 0, blas, scene); // still fine afterwards
    // the same frame again, or an older one
    CHECK(b.instances(0, 4).code() == rtas::errc::invalid_argument);
    CHECK(b.record(cmd, 0, 4, 1, retire).code() == rtas::errc::invalid_argument);
    frames.submit(0);

    // Allocation failure while growing the instance ring: capacity and view unchanged, retry works.
    cmd = frames.begin(1);
    alloc.fail_next = true;
    auto v = b.instances(1, 40);
    CHECK(v.code() == rtas::errc::out_of_device_memory);
    CHECK(b.instance_capacity() == 4);
    CHECK(b.stats().instance_reallocations == 0);
    // Allocation failure while growing the TLAS storage in record(): nothing recorded, state unchanged.
    scene = grid(40);
    auto v2 = b.instances(1, 40);
    REQUIRE(v2);
    write_scene(blas, scene, v2->records());
    const VkAccelerationStructureKHR old_tlas = b.tlas(1);
    const auto old_size = b.tlas_created_size(1);
    alloc.fail_next = true;
    CHECK(b.record(cmd, 1, 40, blas_key(scene, blas), retire).code() == rtas::errc::out_of_device_memory);
    CHECK(b.tlas(1) == old_tlas);
    CHECK(b.tlas_created_size(1) == old_size);
    CHECK(b.stats().storage_reallocations == 0);
    CHECK(b.stats().builds == 1);
    auto r = b.record(cmd, 1, 40, blas_key(scene, blas), retire); // retry succeeds
    REQUIRE(r);
    CHECK_FALSE(r->updated);
    CHECK(b.tlas_created_size(1) > old_size);
    CHECK(retire.size() > 0); // grown-out ring (frame 0 built from it) and old storage went to the sink
    frames.submit(1);
    frames.wait_all();
}

TEST_CASE("the barriers around each build: readers and BLAS builds before it, readers after it (both modes)") {
    logged_setup setup;
    auto& [c, ld, alloc, retire, blas] = setup;
    for (auto mode : {rtas::vk::instance_memory_mode::host_visible, rtas::vk::instance_memory_mode::staged}) {
        const bool staged = mode == rtas::vk::instance_memory_mode::staged;
        CAPTURE(staged);
        auto made = builder_t::create(ld, alloc, {.options = {.instance_memory = mode, .reader_stages = readers}});
        REQUIRE(made);
        builder_t b = std::move(*made);
        tracer tr;
        frame_ring frames(2);
        auto scene = grid(6);
        for (std::uint64_t f = 0; f < 3; ++f) {
            for (auto& s : scene) s.z += 0.1f;
            VkCommandBuffer cmd = frames.begin(f);
            g_log.clear();
            auto r = build_frame(b, retire, cmd, f, blas, scene);
            const std::size_t n = g_log.size();
            REQUIRE(n == (staged ? 5u : 3u));
            std::size_t k = 0;
            if (staged) {
                // earlier builds' reads of the device instance buffer -> the copy that overwrites it
                CHECK(g_log[0].kind == 'b');
                CHECK(has(g_log[0].src_stages, build_stage));
                CHECK(has(g_log[0].dst_stages, VK_PIPELINE_STAGE_TRANSFER_BIT));
                CHECK(g_log[1].kind == 'c');
                k = 2;
            }
            const auto& pre = g_log[k];
            CHECK(pre.kind == 'b');
            CHECK(has(pre.src_stages, readers | build_stage)); // WAR vs ray queries, RAW vs BLAS builds / copies
            CHECK(pre.dst_stages == build_stage);
            CHECK(has(pre.src_access, VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR));
            CHECK(has(pre.dst_access, VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR));
            if (staged) {
                CHECK(has(pre.src_stages, VK_PIPELINE_STAGE_TRANSFER_BIT));
                CHECK(has(pre.src_access, VK_ACCESS_TRANSFER_WRITE_BIT));
                CHECK(has(pre.dst_access, VK_ACCESS_SHADER_READ_BIT)); // build input reads
            }
            CHECK(g_log[k + 1].kind == 'B');
            CHECK((g_log[k + 1].mode == VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR) == r.updated);
            CHECK_FALSE(g_log[k + 1].in_place); // one TLAS per frame: the update writes this frame's TLAS
            const auto& post = g_log[k + 2];
            CHECK(post.kind == 'b');
            CHECK(post.src_stages == build_stage);
            CHECK(post.dst_stages == readers);
            CHECK(has(post.src_access, VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR));
            CHECK(has(post.dst_access, VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR));
            CHECK(r.tlas == b.tlas(f));
            CHECK(r.tlas != b.tlas(f + 1)); // frame f+1 builds into the other TLAS
            CHECK(traced_mismatches(tr, frames, f, cmd, r.tlas, blas, scene, scene_rays(scene)) == 0);
        }
    }
}

TEST_CASE("1 and 3 frames in flight, skipped frames: updates stay legal and trace correctly") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    for (std::uint32_t fif : {1u, 3u}) {
        CAPTURE(fif);
        auto made = builder_t::create(c.d, alloc, {.frames_in_flight = fif, .options = {.initial_instance_capacity = 4}});
        REQUIRE(made);
        builder_t b = std::move(*made);
        tracer tr;
        frame_ring frames(fif);
        auto scene = grid(5);
        // frames 0..3, then 6 (skipping 4 and 5: with 3 in flight, 6 reuses frame 3's slot: an in-place update)
        const std::uint64_t order[] = {0, 1, 2, 3, 6, 7, 8};
        int updates = 0;
        for (std::uint64_t f : order) {
            for (auto& s : scene) { s.x += 0.02f; s.y += 0.02f; } // parallel to the quads' diagonal
            if (f == 7) scene.push_back(grid_instance(5, 5)); // a changed count: a full build
            VkCommandBuffer cmd = frames.begin(f);
            if (frames.completed_plus_one() > 0) retire.collect(frames.completed_plus_one() - 1);
            auto r = build_frame(b, retire, cmd, f, blas, scene);
            updates += r.updated ? 1 : 0;
            CHECK(r.updated == (f != 0 && f != 7));
            CHECK(traced_mismatches(tr, frames, f, cmd, r.tlas, blas, scene, scene_rays(scene, grid(7))) == 0);
        }
        CHECK(updates == 5);
    }
}

TEST_CASE("TLAS storage reuse compares the size the build needs with the size the TLAS was created with") {
    // The allocator rounds every allocation up 4x (and reports it). A builder that compared allocation sizes (seed
    // defect 4) would build a larger TLAS into a structure created too small; this one regrows by created size.
    auto& c = gpu();
    const auto& d = c.d;
    simple_allocator alloc(&c.d);
    alloc.inflate = 4;
    retire_ring retire({}, garbage_deleter<simple_allocator>{&c.d, &alloc});
    test_blas blas;
    auto made = builder_t::create(c.d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = 1}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    frame_ring frames(1);
    tracer tr;
    std::vector<scene_instance> scene;
    for (std::uint64_t f = 0; f < 40; ++f) {
        scene.push_back(grid_instance(static_cast<std::uint32_t>(f), 8));
        VkCommandBuffer cmd = frames.begin(f);
        retire.collect(f == 0 ? 0 : f - 1);
        auto r = build_frame(b, retire, cmd, f, blas, scene);
        // what the driver asks for this count
        auto g = rtas::vk::make_info<VkAccelerationStructureGeometryKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR);
        g.geometryType = VK_GEOMETRY_TYPE_INSTANCES_KHR;
        g.geometry.instances.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_INSTANCES_DATA_KHR;
        VkAccelerationStructureBuildGeometryInfoKHR bi{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR};
        bi.type = VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR;
        bi.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR | VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR;
        bi.geometryCount = 1;
        bi.pGeometries = &g;
        VkAccelerationStructureBuildSizesInfoKHR sz{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR};
        const auto n = static_cast<std::uint32_t>(scene.size());
        d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &bi, &n, &sz);
        CHECK(b.tlas_created_size(f) >= sz.accelerationStructureSize);
        CHECK(b.tlas_created_size(f) < 2 * sz.accelerationStructureSize + 4096); // grown x2, not to the allocation
        if (f % 13 == 12) {
            CHECK(traced_mismatches(tr, frames, f, cmd, r.tlas, blas, scene, scene_rays(scene)) == 0);
        } else {
            frames.submit(f);
        }
    }
    CHECK(b.stats().storage_reallocations > 0);
    MESSAGE("inflating allocator, 40 frames: storage reallocations " << b.stats().storage_reallocations);
}

TEST_CASE("with the default rtas::vk::block_allocator (sub-allocated, rounded ranges): growth, updates, both modes") {
    auto& c = gpu();
    auto ba = rtas::vk::block_allocator::create(c.d);
    REQUIRE(ba);
    rtas::vk::block_allocator alloc = std::move(*ba);
    using block_builder = rtas::vk::basic_tlas_builder<rtas::vk::block_allocator>;
    rtas::basic_deferred_delete<garbage, garbage_deleter<rtas::vk::block_allocator>> retire(
        {}, garbage_deleter<rtas::vk::block_allocator>{&c.d, &alloc});
    test_blas blas;
    for (auto mode : {rtas::vk::instance_memory_mode::host_visible, rtas::vk::instance_memory_mode::staged}) {
        CAPTURE(static_cast<int>(mode));
        auto made = block_builder::create(c.d, alloc, {.options = {.initial_instance_capacity = 2, .instance_memory = mode}});
        REQUIRE(made);
        block_builder b = std::move(*made);
        tracer tr;
        frame_ring frames(2);
        std::vector<scene_instance> scene;
        int updates = 0;
        for (std::uint64_t f = 0; f < 120; ++f) {
            if (f % 2 == 0) scene.push_back(grid_instance(static_cast<std::uint32_t>(scene.size())));
            else for (auto& s : scene) s.z += 0.01f;
            VkCommandBuffer cmd = frames.begin(f);
            if (frames.completed_plus_one() > 0) retire.collect(frames.completed_plus_one() - 1);
            const auto n = static_cast<std::uint32_t>(scene.size());
            auto view = b.instances(f, n);
            REQUIRE(view);
            write_scene(blas, scene, view->records());
            auto r = b.record(cmd, f, n, blas_key(scene, blas), retire);
            REQUIRE(r);
            CHECK(r->updated == (f % 2 == 1));
            updates += r->updated ? 1 : 0;
            if (f % 30 == 29) {
                CHECK(traced_mismatches(tr, frames, f, cmd, r->tlas, blas, scene, scene_rays(scene)) == 0);
            } else {
                frames.submit(f);
            }
        }
        frames.wait_all();
        CHECK(updates == 60);
        CHECK(b.stats().instance_reallocations == 5); // capacity 2 -> 64 for 60 instances: ceil(log2(60 / 2))
    }
    retire.flush();
    CHECK(alloc.stats().live_ranges == 0); // everything the builders made came back, through the ring or at destruction
}

TEST_CASE("a slot from the frame contract: no reader stages before the build, so frame N never waits for N-1's shading") {
    logged_setup setup;
    auto& [c, ld, alloc, retire, blas] = setup;
    auto made = builder_t::create(ld, alloc, {.options = {.reader_stages = readers}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    rtas::frame_contract contract(2);
    tracer tr;
    frame_ring frames(2);
    auto scene = grid(6);
    std::vector<VkAccelerationStructureKHR> used;
    // Timeline values stepping by 2 (2, 4, 6, ...): frame % 2 would put every frame in one slot.
    for (std::uint64_t i = 1; i <= 4; ++i) {
        const std::uint64_t frame = 2 * i;
        for (auto& s : scene) s.z += 0.1f;
        VkCommandBuffer cmd = frames.begin(i);
        REQUIRE(contract.begin(frame, i > 2 ? 2 * (i - 2) : 0)); // frames.begin waited for frame i - 2
        retire.collect(contract.completed());
        auto slot = contract.acquire();
        REQUIRE(slot);
        g_log.clear();
        auto view = b.instances(*slot, static_cast<std::uint32_t>(scene.size()));
        REQUIRE(view);
        write_scene(blas, scene, view->records());
        auto r = b.record(cmd, *slot, static_cast<std::uint32_t>(scene.size()), blas_key(scene, blas), retire);
        REQUIRE_MESSAGE(r, (r ? "" : r.error().message));
        REQUIRE(g_log.size() == 3u);
        CHECK(g_log[0].kind == 'b');
        CHECK(g_log[0].src_stages == build_stage); // BLAS builds / previous TLAS build only, no readers
        CHECK(g_log[2].dst_stages == readers);     // this frame's readers still wait for this build
        CHECK(b.tlas(frame) == r->tlas);
        used.push_back(r->tlas);
        CHECK(traced_mismatches(tr, frames, i, cmd, r->tlas, blas, scene, scene_rays(scene)) == 0);
    }
    CHECK(used[0] != used[1]); // two slots in rotation
    CHECK(used[0] == used[2]);
    CHECK(used[1] == used[3]);
    CHECK(alloc.flushes == 4); // the records were flushed before each build (coherent here: a no-op)

    // The unchecked (frame-number) route keeps the readers in the first scope: nothing is known about them.
    frames.wait_all();
    VkCommandBuffer cmd = frames.begin(5);
    g_log.clear();
    (void)build_frame(b, retire, cmd, 11, blas, scene);
    REQUIRE(g_log.size() == 3u);
    CHECK(has(g_log[0].src_stages, readers | build_stage));
    frames.submit(5);
    frames.wait_all();
}

TEST_CASE("abandon(frame): the next record is a full build, never an update from the dropped frame's TLAS") {
    tlas_env env;
    auto& [c, alloc, retire, blas] = env;
    auto made = builder_t::create(c.d, alloc, {});
    REQUIRE(made);
    builder_t b = std::move(*made);
    frame_ring frames(2);
    auto scene = grid(4);
    VkCommandBuffer cmd = frames.begin(0);
    CHECK_FALSE(build_frame(b, retire, cmd, 1, blas, scene).updated);
    frames.submit(0);
    cmd = frames.begin(1);
    CHECK(build_frame(b, retire, cmd, 2, blas, scene).updated);
    REQUIRE(vkEndCommandBuffer(cmd) == VK_SUCCESS); // dropped, never submitted
    b.abandon(2);
    frames.wait_all();
    cmd = frames.begin(0);
    auto r = build_frame(b, retire, cmd, 3, blas, scene);
    CHECK_FALSE(r.updated);
    tracer tr;
    auto rays = scene_rays(scene);
    tr.record(cmd, r.tlas, rays);
    frames.submit(0);
    frames.wait_all();
    CHECK(compare_hits(tr.results(), world_triangles(blas, scene), rays) == 0);
}
