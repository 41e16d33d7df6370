// The device path on lavapipe, under validation with synchronization validation (the fixture): the engine's own
// compute pass (test_device_instances.comp, through shaders/rtas/instances.glsl) resolves BLAS handles through the
// manager's device BLAS table into the instances the TLAS is built from, in the README's frame loop with 2 and 3
// frames in flight and real fences.
//   - The TLAS traces as the CPU reference of the placements whose BLAS is ready, and hit for hit (t within 1e-5)
//     as the draw-list path's TLAS of the same scene.
//   - Handles made stale by removal, LRU eviction and compaction (a new address) in frame N never yield a live
//     instance in frame N or later: the records the shader wrote are read back, and every reference is the hole BLAS
//     or a BLAS the cache called ready in that frame, still alive (not destroyed) when that frame has completed.
//   - The not-ready / stale / failed counters and the deduplicated request list, read frames later without waiting,
//     say exactly what the frame's placements were; requested meshes are raised to visible priority and built.
//   - Bad input gets clear errors.
//   - Every fallible call failing in turn (Vulkan and allocator level) leaks nothing and never yields a record that
//     names a freed or unready BLAS; the scene recovers and traces right once the faults stop.
#include <doctest/doctest.h>

#include "support/fault_sweep.hpp"
#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp"
#include "support/test_geometry.hpp"
#include "support/tlas_test_util.hpp"

#include "gpu_test_device_instances_shaders.hpp"

#include <rtas/vulkan/manager.hpp>
#include <rtas/vulkan/stats_string.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <map>
#include <memory>
#include <set>
#include <span>
#include <string>
#include <tuple>
#include <vector>

using namespace rtas_test;

namespace {

using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;

// One placement as the test shader reads it (std430: uvec2, uint, uint, 3 x vec4).
struct gpu_placement {
    std::uint32_t index = 0, generation = 0, custom_index = 0, mask = 0xFF;
    float rows[12] = {};
};
static_assert(sizeof(gpu_placement) == 64);

struct push_block {
    rtas::vk::device_frame_view view;
    VkDeviceAddress placements = 0, instances = 0, mirror = 0;
    std::uint32_t count = 0, bound = 0;
};
static_assert(sizeof(push_block) == 72);

// The engine's culling pass: per frame slot a host-visible placement buffer and a host-visible mirror of the records.
class writer {
public:
    writer(std::uint32_t slots, std::uint32_t max_records) : max_(max_records) {
        auto& c = gpu();
        VkPushConstantRange range{VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof(push_block)};
        VkPipelineLayoutCreateInfo lci{VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO};
        lci.pushConstantRangeCount = 1;
        lci.pPushConstantRanges = &range;
        REQUIRE(vkCreatePipelineLayout(c.device, &lci, nullptr, &layout_) == VK_SUCCESS);
        VkShaderModuleCreateInfo smci{VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO};
        smci.codeSize = sizeof(test_device_instances_comp);
        smci.pCode = test_device_instances_comp;
        VkShaderModule module = VK_NULL_HANDLE;
        REQUIRE(vkCreateShaderModule(c.device, &smci, nullptr, &module) == VK_SUCCESS);
        VkComputePipelineCreateInfo cpci{VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO};
        cpci.stage = {VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, nullptr, 0, VK_SHADER_STAGE_COMPUTE_BIT, module,
                      "main", nullptr};
        cpci.layout = layout_;
        REQUIRE(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cpci, nullptr, &pipeline_) == VK_SUCCESS);
        vkDestroyShaderModule(c.device, module, nullptr);
        const VkBufferUsageFlags usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT |
                                         VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
                                         VK_BUFFER_USAGE_TRANSFER_SRC_BIT; // the mirror may be copied from
        for (std::uint32_t s = 0; s < slots; ++s) {
            placements_.push_back(make_buffer(sizeof(gpu_placement) * max_records, usage));
            mirrors_.push_back(make_buffer(64 * max_records, usage));
        }
    }
    ~writer() {
        auto& c = gpu();
        for (auto& b : placements_) destroy(b);
        for (auto& b : mirrors_) destroy(b);
        vkDestroyPipeline(c.device, pipeline_, nullptr);
        vkDestroyPipelineLayout(c.device, layout_, nullptr);
    }
    writer(const writer&) = delete;
    writer& operator=(const writer&) = delete;

    // Writes `bound` records at `instances` (0: slot's mirror is also the build input) from the placements, then
    // makes the mirror readable by the host once the frame completed.
    void record(VkCommandBuffer cmd, std::uint32_t slot, const rtas::vk::device_frame_view& view, VkDeviceAddress instances,
                std::span<const gpu_placement> ps, std::uint32_t bound) {
        REQUIRE(bound <= max_);
        REQUIRE(ps.size() <= bound);
        std::memcpy(placements_[slot].mapped, ps.data(), ps.size_bytes());
        push_block pc{view, placements_[slot].address, instances != 0 ? instances : mirrors_[slot].address,
                      mirrors_[slot].address, static_cast<std::uint32_t>(ps.size()), bound};
        vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline_);
        vkCmdPushConstants(cmd, layout_, VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof pc, &pc);
        vkCmdDispatch(cmd, (bound + 63) / 64, 1, 1);
        VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0, nullptr,
                             0, nullptr);
    }
    std::vector<VkAccelerationStructureInstanceKHR> mirror(std::uint32_t slot, std::uint32_t bound) const {
        std::vector<VkAccelerationStructureInstanceKHR> out(bound);
        std::memcpy(out.data(), mirrors_[slot].mapped, 64 * std::size_t(bound));
        return out;
    }
    VkDeviceAddress mirror_address(std::uint32_t slot) const { return mirrors_[slot].address; }
    VkBuffer mirror_buffer(std::uint32_t slot) const { return mirrors_[slot].handle; }

private:
    std::uint32_t max_;
    VkPipelineLayout layout_ = VK_NULL_HANDLE;
    VkPipeline pipeline_ = VK_NULL_HANDLE;
    std::vector<buffer> placements_, mirrors_;
};

gpu_placement to_gpu(const scn::object& o, rtas::blas_handle h) {
    gpu_placement p;
    p.index = h.index;
    p.generation = h.generation;
    p.custom_index = o.id;
    const rtas::transform3x4 t = o.transform();
    for (int i = 0; i < 12; ++i) p.rows[i] = t.m[i / 4][i % 4];
    return p;
}

// What one frame's placements must produce, as the cache said when its table was recorded.
struct frame_expect {
    std::vector<scn::object> ready;                 // placements whose BLAS was ready: the TLAS's live instances
    std::vector<std::uint64_t> address;             // per placement: its BLAS address, 0 when not ready
    std::map<std::uint64_t, VkAccelerationStructureKHR> live; // every ready BLAS of the cache: address -> structure
    std::uint32_t not_ready = 0, stale = 0, failed = 0;
    std::set<std::pair<std::uint32_t, std::uint32_t>> requested; // (index, generation) of pending handles
    std::uint32_t count = 0, bound = 0;
    VkDeviceAddress hole = 0;
};

template <class Manager>
frame_expect expect_of(const Manager& m, std::span<const scn::object> objects, std::span<const rtas::blas_handle> hs,
                       std::uint32_t bound) {
    frame_expect e;
    e.count = static_cast<std::uint32_t>(objects.size());
    e.bound = bound;
    e.hole = m.device_instances()->hole_address();
    m.cache().for_each([&](rtas::blas_handle, const auto& en) {
        if (rtas::is_ready(en.state)) e.live[en.device_address] = en.payload->handle;
    });
    for (std::size_t i = 0; i < objects.size(); ++i) {
        const auto* en = m.cache().get(hs[i]);
        if (en == nullptr) {
            ++e.stale;
            e.address.push_back(0);
        } else if (rtas::is_ready(en->state)) {
            e.ready.push_back(objects[i]);
            e.address.push_back(en->device_address);
        } else if (en->state == rtas::blas_state::failed) {
            ++e.failed;
            e.address.push_back(0);
        } else {
            ++e.not_ready;
            e.requested.insert({hs[i].index, hs[i].generation});
            e.address.push_back(0);
        }
    }
    return e;
}

bool is_unhittable(const VkAccelerationStructureInstanceKHR& r, VkDeviceAddress hole) {
    bool zero = true;
    for (int i = 0; i < 12; ++i) zero = zero && r.transform.matrix[i / 4][i % 4] == 0.0f;
    return zero && r.mask == 0 && r.accelerationStructureReference == hole;
}

// The records of a completed frame against what its table said. Returns the number of bad records: FAIL_CHECKs
// the first ones, or, with `first`, keeps the first one's description there when it is empty (the fault sweep,
// whose runs must not fail for an injected error). Every live reference must name a BLAS that was ready in that
// frame and is still alive now (the frame completed, the next begin_frame has not run yet): a BLAS freed in frame N
// is destroyed only after frame N completes.
int check_records(std::span<const VkAccelerationStructureInstanceKHR> recs, const frame_expect& e, std::uint64_t frame,
                  std::string* first = nullptr) {
    int bad = 0;
    auto fail = [&](std::size_t i, const char* why) {
        const std::string what = "frame " + std::to_string(frame) + " record " + std::to_string(i) + ": " + why;
        if (first != nullptr) {
            if (bad++ == 0 && first->empty()) *first = what;
        } else if (++bad <= 3) {
            FAIL_CHECK(what);
        }
    };
    for (std::size_t i = 0; i < recs.size(); ++i) {
        const auto& r = recs[i];
        const std::uint64_t want = i < e.count ? e.address[i] : 0;
        if (want == 0) {
            if (!is_unhittable(r, e.hole)) fail(i, "a handle that was not ready (or the tail) is not the unhittable instance");
            continue;
        }
        if (r.accelerationStructureReference != want) fail(i, "the reference is not the BLAS the cache called ready");
        if (r.mask != 0xFF) fail(i, "a ready instance lost its mask");
        const auto it = e.live.find(r.accelerationStructureReference);
        if (it == e.live.end()) fail(i, "references a BLAS that was not ready in its frame");
        else if (!live_structure(it->second)) fail(i, "references a BLAS destroyed before its frame completed");
    }
    return bad;
}

// Whether `fb` says exactly what `e` expected.
void check_feedback(const rtas::vk::device_feedback& fb, const frame_expect& e) {
    CAPTURE(fb.frame);
    CHECK(fb.not_ready == e.not_ready);
    CHECK(fb.stale == e.stale);
    CHECK(fb.failed == e.failed);
    CHECK(fb.request_count == e.requested.size());
    CHECK_FALSE(fb.overflowed);
    std::set<std::pair<std::uint32_t, std::uint32_t>> got;
    for (const rtas::blas_handle h : fb.requested) CHECK(got.insert({h.index, h.generation}).second); // each once
    CHECK(got == e.requested);
}

struct placed {
    scn::object o;
    rtas::blas_handle h;
    scn::mesh* mesh = nullptr; // null: a bogus handle the engine never got from the cache
};

// A frame's scene as the CPU reference reads it (objects, handles) and as the engine's shader reads it.
struct frame_placements {
    std::vector<scn::object> objects;
    std::vector<rtas::blas_handle> hs;
    std::vector<gpu_placement> gp;
    explicit frame_placements(std::span<const placed> scene) {
        for (const placed& pl : scene) {
            objects.push_back(pl.o);
            hs.push_back(pl.h);
            gp.push_back(to_gpu(pl.o, pl.h));
        }
    }
};

void run(std::uint32_t in_flight) {
    auto& counts_ = counts();
    const int live_before = counts_.live_objects();
    rtas::vk::manager_create_info info;
    info.frames_in_flight = in_flight;
    info.budget = rtas::build_budget{.max_builds = 1}; // meshes stay pending for a few frames
    info.blas.min_compaction_saving = 0;               // lavapipe's compaction saves nothing: copy anyway (new address)
    info.device_instances.enabled = true;
    info.device_instances.initial_table_capacity = 1;  // the device table grows during the run
    info.device_instances.initial_instance_capacity = 2;
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 1u << 20;
    info.memory.upload_block_size = 1u << 16;
    // Budget of one byte: every BLAS not requested for two frames is evicted once no frame in flight used it.
    auto made = lru_manager::create(counting_dispatch(), info, nullptr, {.byte_budget = 1, .min_idle_frames = 2});
    REQUIRE_MESSAGE(made.has_value(), made.error().message);
    auto& m = *made;
    {
        scn::mesh a(1, 2, 2, 0.2f), b(2, 1, 1, 0.4f), cm(3, 1, 2, 0.6f), d(4, 1, 2, 0.3f);
        std::vector<placed> scene;
        scn::frame_loop loop(in_flight);
        scn::frame_traces traces(in_flight, scn::cell_rays(6, 6), "device frame");
        writer w(in_flight, 64);
        std::vector<frame_expect> slot_expect(in_flight);
        std::vector<bool> slot_pending(in_flight, false);
        std::map<std::uint64_t, frame_expect> feedback_expect; // by frame, until its feedback is read
        int records_checked = 0, bad_records = 0, feedback_checked = 0;
        bool b_removed = false, c_evicted = false, stale_seen = false, not_ready_seen = false;
        std::set<std::uint64_t> a_addresses;
        std::uint64_t quiet_frames = 0;
        VkAccelerationStructureKHR b_old = VK_NULL_HANDLE; // B's BLAS, removed in frame 8
        std::uint64_t b_removed_frame = 0;
        bool b_lifetime_checked = false;
        const int frames = 40;
        for (int f = 1; f <= frames; ++f) {
            VkCommandBuffer cmd = loop.begin();
            const std::uint64_t frame = loop.frame();
            CAPTURE(f);
            // The frame that used this slot has completed: its trace and records.
            traces.check(loop.slot(), frame - in_flight);
            if (slot_pending[loop.slot()]) {
                const frame_expect& e = slot_expect[loop.slot()];
                bad_records += check_records(w.mirror(loop.slot(), e.bound), e, frame - in_flight);
                ++records_checked;
                slot_pending[loop.slot()] = false;
            }
            // B's BLAS was retired with frame 8: alive until frame 8 has completed, destroyed by the first
            // begin_frame that knows it has (and not before: frame 7's TLAS, still in flight in frame 8, named it).
            const bool b_due = b_old != VK_NULL_HANDLE && loop.completed() >= b_removed_frame && !b_lifetime_checked;
            if (b_old != VK_NULL_HANDLE && !b_lifetime_checked) CHECK(live_structure(b_old));
            REQUIRE(m.begin_frame(frame, loop.completed()).has_value());
            if (b_due) {
                CHECK_FALSE(live_structure(b_old));
                b_lifetime_checked = true;
            }
            // The newest completed frame's feedback, read by begin_frame without waiting.
            const auto& fb = m.device_feedback();
            if (fb.frame != 0 && feedback_expect.count(fb.frame)) {
                check_feedback(fb, feedback_expect[fb.frame]);
                ++feedback_checked;
                feedback_expect.erase(feedback_expect.begin(), feedback_expect.upper_bound(fb.frame));
            }

            // The engine's changes, by frame.
            auto place = [&](scn::mesh* mesh, int cx, int cy, std::uint32_t id) {
                placed p{scn::object{mesh, cx, cy, id}, {}, mesh};
                if (mesh != nullptr) p.h = m.request(*mesh, 1)->handle;
                scene.push_back(p);
                return p;
            };
            if (f == 1) {
                const placed pa = place(&a, 0, 0, 1);
                place(&a, 1, 0, 2);
                place(&b, 2, 0, 3);
                place(&cm, 3, 0, 4);
                place(&d, 0, 1, 5);
                // Bogus handles, stale in every frame: an index past the table, a wrong generation.
                scene.push_back({scn::object{&a, 1, 1, 6}, rtas::blas_handle{1u << 20, 0}, nullptr});
                scene.push_back({scn::object{&a, 2, 1, 7}, rtas::blas_handle{pa.h.index, pa.h.generation + 7}, nullptr});
            }
            if (f == 8) { // removed under its placement: the engine's handle is stale from this frame on
                const auto* be = m.cache().get(m.cache().find(b.id));
                REQUIRE((be != nullptr && rtas::is_ready(be->state)));
                b_old = be->payload->handle;
                b_removed_frame = frame;
                CHECK(m.remove(b));
                b_removed = true;
            }
            // Every frame the engine asks for the meshes it draws (C only until frame 12: then LRU evicts it, and
            // the engine's handle goes stale); B again from frame 10, under a new handle.
            for (placed& p : scene) {
                if (p.mesh == nullptr) continue;
                if (p.mesh == &b && f >= 8 && f < 10) continue;
                if (p.mesh == &cm && f > 12) continue;
                p.h = m.request(*p.mesh, 1)->handle;
            }
            if (!c_evicted && f > 12 && !m.cache().find(cm.id).valid()) c_evicted = true;

            const auto p = m.pump(cmd);
            CHECK_MESSAGE(!p.first_error, (p.first_error ? p.first_error->message : ""));
            const auto before = m.device_instances()->stats();
            auto view = m.record_blas_table(cmd);
            REQUIRE_MESSAGE(view.has_value(), view.error().message);
            const auto after = m.device_instances()->stats();
            // O(changed): a frame uploads at most the slots, and a frame in which no entry changed uploads nothing.
            CHECK(after.entries_uploaded - before.entries_uploaded <= std::max<std::uint64_t>(view->table_capacity, 1));
            if (f > 30 && after.entries_uploaded == before.entries_uploaded) {
                CHECK(after.copy_regions == before.copy_regions);
                ++quiet_frames;
            }
            CHECK(view->table_capacity >= m.cache().slot_count());
            CHECK(view->hole == m.device_instances()->hole_address());
            CHECK(view->frame_lo == std::uint32_t(frame));

            const frame_placements fp(scene);
            const std::uint32_t bound = static_cast<std::uint32_t>(fp.gp.size()) + 3; // an inactive tail
            auto out = m.device_instance_buffer(bound);
            REQUIRE_MESSAGE(out.has_value(), out.error().message);
            CHECK(out->address % 16 == 0);
            CHECK(out->buffer != VK_NULL_HANDLE);
            CHECK(out->capacity >= bound);
            CHECK(out->size == VkDeviceSize{out->capacity} * 64);
            frame_expect e = expect_of(m, fp.objects, fp.hs, bound);
            stale_seen = stale_seen || e.stale > 2;
            not_ready_seen = not_ready_seen || e.not_ready > 0;
            if (const auto* en = m.cache().get(m.cache().find(a.id)); en && rtas::is_ready(en->state))
                a_addresses.insert(en->device_address);
            if (f == 8) CHECK(e.stale == 3); // the two bogus handles and B's
            w.record(cmd, loop.slot(), *view, out->address, fp.gp, bound);
            auto t = m.build_tlas_device(cmd, {.count = bound});
            REQUIRE_MESSAGE(t.has_value(), t.error().message);
            CHECK(m.tlas() == t->tlas);
            CHECK_FALSE(t->updated); // rebuild every frame by default

            if (f == 20) { // the engine drops this frame's command buffer
                REQUIRE(m.abandon_frame().has_value());
                loop.drop();
                continue;
            }
            traces.record(cmd, loop.slot(), m.tlas(), scn::world(e.ready));
            feedback_expect[frame] = e;
            slot_expect[loop.slot()] = std::move(e);
            slot_pending[loop.slot()] = true;
            loop.submit();
        }
        loop.wait_all();
        traces.check_all(loop.frame());
        for (std::uint32_t s = 0; s < in_flight; ++s)
            if (slot_pending[s]) {
                bad_records += check_records(w.mirror(s, slot_expect[s].bound), slot_expect[s], loop.frame());
                ++records_checked;
            }

        MESSAGE("device path, " << in_flight << " in flight: traced " << traces.traced() << ", hits " << traces.hits()
                                << ", records checked " << records_checked << ", feedback checked " << feedback_checked
                                << ", compacted " << m.stats().blas_compacted << ", evicted " << m.stats().blas_evicted
                                << ", table uploads " << m.device_instances()->stats().entries_uploaded);
        CHECK(traces.mismatched() == 0);
        CHECK(traces.traced() >= frames - 2);
        CHECK(traces.hits() > 0);
        CHECK(bad_records == 0);
        CHECK(records_checked >= frames - 2);
        CHECK(feedback_checked >= frames - 2 * int(in_flight) - 2);
        CHECK(b_removed);
        CHECK(b_lifetime_checked);
        CHECK(c_evicted);
        CHECK(stale_seen);
        CHECK(not_ready_seen);
        CHECK(m.stats().blas_compacted > 0);
        CHECK(a_addresses.size() >= 2); // compaction moved A: its placements followed the new address
        CHECK(m.stats().blas_evicted >= 1);
        CHECK(quiet_frames > 0);
        CHECK(scn::is_ready_key(m, b.id)); // B came back
        CHECK(scn::ready_without_blas(m) == 0);
        CHECK(m.device_instances()->stats().table_reallocations >= 1);
        CHECK(m.device_instances()->stats().instance_reallocations >= 1);
        const std::string s = rtas::vk::stats_string(m);
        CHECK(s.find("device_instances:") != std::string::npos);
        CHECK(s.find("feedback_reads") != std::string::npos);

        for (scn::mesh* mesh : {&a, &b, &cm, &d}) (void)m.remove(*mesh);
        for (std::uint32_t k = 0; k <= in_flight; ++k) { // let the frames in flight retire it
            (void)loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            loop.submit();
        }
        loop.wait_all();
        m.shutdown();
    }
    CHECK(counts_.live_objects() == live_before);
}

} // namespace

// Frames of the draw-list path until every mesh of `dl` is built (and compacted) and the manager has settled.
void settle(rtas::vk::manager& m, scn::frame_loop& loop, const scn::draw_list& dl) {
    for (int f = 0; f < 40 && (f < 3 || !m.settled()); ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
        (void)m.pump(cmd);
        REQUIRE(m.build_tlas(cmd, dl).has_value());
        loop.submit();
    }
    loop.wait_all();
    REQUIRE(m.settled());
}

TEST_CASE("device path: two frames in flight") { run(2); }
TEST_CASE("device path: three frames in flight") { run(3); }

TEST_CASE("device path: the device-written TLAS traces hit for hit as the draw-list path's (t within 1e-5)") {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.device_instances.enabled = true;
    auto made = rtas::vk::manager::create(gpu().d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    {
        scn::mesh a(11, 2, 3, 0.25f), b(12, 1, 2, 0.5f), c(13, 3, 1, 0.75f);
        scn::draw_list dl;
        std::uint32_t id = 1;
        for (int y = 0; y < 4; ++y)
            for (int x = 0; x < 4; ++x) dl.objects.push_back(scn::object{(x + y) % 3 == 0 ? &a : (x + y) % 3 == 1 ? &b : &c, x, y, id++});
        scn::frame_loop loop(2);
        writer w(2, 64);
        const auto rays = scn::cell_rays(4, 4);
        tracer device_trace(static_cast<std::uint32_t>(rays.size())), list_trace(static_cast<std::uint32_t>(rays.size()));
        settle(m, loop, dl); // every mesh built (and compacted) through the draw-list path
        // One frame of each path, same scene; the device path from the engine's own instance buffer (the mirror).
        {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            (void)m.pump(cmd);
            auto view = m.record_blas_table(cmd);
            REQUIRE(view.has_value());
            std::vector<gpu_placement> gp;
            for (const auto& o : dl.objects) gp.push_back(to_gpu(o, m.request(*o.m)->handle));
            const auto n = static_cast<std::uint32_t>(gp.size());
            w.record(cmd, loop.slot(), *view, 0, gp, n);
            auto t = m.build_tlas_device(cmd, {.address = w.mirror_address(loop.slot()), .count = n});
            REQUIRE_MESSAGE(t.has_value(), t.error().message);
            device_trace.record(cmd, m.tlas(), rays);
            loop.submit();
        }
        {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            (void)m.pump(cmd);
            REQUIRE(m.build_tlas(cmd, dl).has_value());
            list_trace.record(cmd, m.tlas(), rays);
            loop.submit();
        }
        loop.wait_all();
        const auto dh = device_trace.results(), lh = list_trace.results();
        const auto ref = scn::world(dl.objects);
        CHECK(scn::mismatches(dh, rays, ref, "device path") == 0);
        CHECK(scn::mismatches(lh, rays, ref, "draw-list path") == 0);
        int hits = 0, differ = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            hits += dh[i].committed != 0;
            const bool same = dh[i].committed == lh[i].committed &&
                              (dh[i].committed == 0 ||
                               (std::fabs(dh[i].t - lh[i].t) <= 1e-5f && dh[i].custom_index == lh[i].custom_index &&
                                dh[i].primitive_id == lh[i].primitive_id && dh[i].geometry_index == lh[i].geometry_index));
            if (!same && ++differ <= 3) FAIL_CHECK("ray " << i << ": device t=" << dh[i].t << " list t=" << lh[i].t);
        }
        CHECK(differ == 0);
        CHECK(hits > int(rays.size()) / 2);
        m.shutdown();
    }
}

// An engine that fills rtas's instance buffer with a transfer into {buffer, offset} (writer_stages with TRANSFER):
// the range must be the one the build reads (a wrong offset traces wrong below), and the barriers stay valid with a
// transfer writer (the validation layer checks each access bit against its stages). That the pre-build barrier
// carries TRANSFER_WRITE is argued from the spec (detail::writer_access): synchronization validation does not track
// the build's read of instances through a device address, and lavapipe runs in order, so no test here can see it.
TEST_CASE("device path: rtas's instance buffer filled by the engine's copy (writer_stages with TRANSFER)") {
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.device_instances.enabled = true;
    info.device_instances.writer_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_TRANSFER_BIT;
    auto made = rtas::vk::manager::create(gpu().d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    {
        scn::mesh a(21, 2, 2, 0.3f), b(22, 1, 3, 0.6f);
        scn::draw_list dl;
        std::uint32_t id = 1;
        for (int y = 0; y < 3; ++y)
            for (int x = 0; x < 3; ++x) dl.objects.push_back(scn::object{(x + y) % 2 == 0 ? &a : &b, x, y, id++});
        scn::frame_loop loop(2);
        writer w(2, 64);
        const auto rays = scn::cell_rays(3, 3);
        tracer device_trace(static_cast<std::uint32_t>(rays.size()));
        settle(m, loop, dl);
        for (int f = 0; f < 3; ++f) { // three device frames: the buffer of each slot, and one slot reused
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(m.begin_frame(loop.frame(), loop.completed()).has_value());
            (void)m.pump(cmd);
            auto view = m.record_blas_table(cmd);
            REQUIRE(view.has_value());
            std::vector<gpu_placement> gp;
            for (const auto& o : dl.objects) gp.push_back(to_gpu(o, m.request(*o.m)->handle));
            const auto n = static_cast<std::uint32_t>(gp.size());
            auto out = m.device_instance_buffer(n);
            REQUIRE_MESSAGE(out.has_value(), out.error().message);
            REQUIRE(out->buffer != VK_NULL_HANDLE);
            REQUIRE(out->capacity >= n);
            // The engine's pass writes its own buffer; its own barrier; its copy into rtas's range.
            w.record(cmd, loop.slot(), *view, w.mirror_address(loop.slot()), gp, n);
            VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
            mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
            mb.dstAccessMask = VK_ACCESS_TRANSFER_READ_BIT;
            vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_TRANSFER_BIT, 0, 1, &mb, 0,
                                 nullptr, 0, nullptr);
            const VkBufferCopy region{0, out->offset, VkDeviceSize{64} * n};
            vkCmdCopyBuffer(cmd, w.mirror_buffer(loop.slot()), out->buffer, 1, &region);
            auto t = m.build_tlas_device(cmd, {.count = n}); // address 0: rtas's buffer
            REQUIRE_MESSAGE(t.has_value(), t.error().message);
            if (f == 2) device_trace.record(cmd, m.tlas(), rays);
            loop.submit();
        }
        loop.wait_all();
        const auto dh = device_trace.results();
        CHECK(scn::mismatches(dh, rays, scn::world(dl.objects), "transfer-filled device path") == 0);
        int hits = 0;
        for (const auto& h : dh) hits += h.committed != 0;
        CHECK(hits > int(rays.size()) / 2);
        m.shutdown();
    }
}

TEST_CASE("device path: failed builds, deduplicated requests raised to visible priority, an overflowing list") {
    simple_allocator alloc(&gpu().d); // outlives the manager
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.budget = rtas::build_budget{.max_builds = 1};
    info.queue.max_attempts = 1;
    info.queue.max_transient_failures = 1; // the injected out-of-memory gives the build up
    info.queue.aging_per_frame = 0;        // strict priority: only the raise can reorder the queue
    info.compaction = false;
    info.device_instances.enabled = true;
    info.device_instances.request_capacity = 2;
    auto made = rtas::vk::basic_manager<rtas::keep_all_policy, simple_allocator>::create(gpu().d, info, &alloc);
    REQUIRE_MESSAGE(made.has_value(), made.error().message);
    auto& m = *made;
    {
        scn::mesh fm(20, 1, 1, 0.5f), tm(21, 1, 1, 0.5f);
        std::vector<std::unique_ptr<scn::mesh>> others;
        for (int i = 0; i < 12; ++i) others.push_back(std::make_unique<scn::mesh>(30 + i, 1, 1, 0.5f));
        scn::frame_loop loop(2);
        writer w(2, 16);
        rtas::blas_handle hf, ht;
        std::vector<rtas::blas_handle> ho;
        std::map<std::uint64_t, frame_expect> expect;
        bool raised_first = false, overflow_checked = false, failed_checked = false;
        for (int f = 1; f <= 12; ++f) {
            VkCommandBuffer cmd = loop.begin();
            const std::uint64_t frame = loop.frame();
            CAPTURE(f);
            REQUIRE(m.begin_frame(frame, loop.completed()).has_value());
            const auto& fb = m.device_feedback();
            if (fb.frame != 0 && expect.count(fb.frame)) {
                const frame_expect& e = expect[fb.frame];
                CHECK(fb.not_ready == e.not_ready);
                CHECK(fb.stale == e.stale);
                CHECK(fb.failed == e.failed);
                CHECK(fb.request_count == e.requested.size());
                if (e.requested.size() > 2) { // past request_capacity: counted, the first two stored
                    CHECK(fb.overflowed);
                    CHECK(fb.requested.size() == 2);
                    for (const rtas::blas_handle h : fb.requested) CHECK(e.requested.count({h.index, h.generation}) == 1);
                    CHECK(fb.requested[0] != fb.requested[1]);
                    overflow_checked = true;
                } else {
                    CHECK_FALSE(fb.overflowed);
                    std::set<std::pair<std::uint32_t, std::uint32_t>> got;
                    for (const rtas::blas_handle h : fb.requested) got.insert({h.index, h.generation});
                    CHECK(got == e.requested);
                }
                failed_checked = failed_checked || (e.failed == 1 && fb.failed == 1);
                expect.erase(fb.frame);
            }
            if (f == 1) {
                hf = m.request(fm, 0)->handle; // first in the queue: built first, and given up on
                for (auto& o : others) ho.push_back(m.request(*o, 0)->handle);
                ht = m.request(tm, 0)->handle; // last in the queue: only the shader's request raises it
                alloc.fail_next = true;
            }
            const auto p = m.pump(cmd);
            if (f == 1) {
                CHECK(p.gave_up == 1);
                CHECK(m.cache().get(hf)->state == rtas::blas_state::failed);
            }
            auto view = m.record_blas_table(cmd);
            REQUIRE(view.has_value());
            // Frames 1-6: the failed mesh, the target twice (one request), a stale handle. Later: three pending
            // meshes into a list of two.
            std::vector<scn::object> objects;
            std::vector<rtas::blas_handle> hs;
            auto put = [&](scn::mesh* mesh, rtas::blas_handle h, int cx) {
                objects.push_back(scn::object{mesh, cx, 0, std::uint32_t(cx + 1)});
                hs.push_back(h);
            };
            if (f <= 6) {
                put(&fm, hf, 0);
                put(&tm, ht, 1);
                put(&tm, ht, 2);
                put(&tm, rtas::blas_handle{ht.index, ht.generation + 1}, 3);
            } else {
                for (int i = 8; i < 11; ++i) put(others[std::size_t(i)].get(), ho[std::size_t(i)], i - 8);
            }
            std::vector<gpu_placement> gp;
            for (std::size_t i = 0; i < objects.size(); ++i) gp.push_back(to_gpu(objects[i], hs[i]));
            const auto bound = static_cast<std::uint32_t>(gp.size());
            auto out = m.device_instance_buffer(bound);
            REQUIRE(out.has_value());
            frame_expect e = expect_of(m, objects, hs, bound);
            if (f == 1) {
                CHECK(e.failed == 1);
                CHECK(e.not_ready == 2);
                CHECK(e.stale == 1);
            }
            w.record(cmd, loop.slot(), *view, out->address, gp, bound);
            REQUIRE(m.build_tlas_device(cmd, {.count = bound}).has_value());
            expect[frame] = std::move(e);
            loop.submit();
            // The target was requested last at priority 0; the shader's request (read at frame 3, two in flight)
            // raised it to visible priority, so it is built while meshes queued before it still wait.
            if (!raised_first && scn::is_ready_key(m, tm.id)) {
                raised_first = true;
                int waiting = 0;
                for (const auto& o : others) waiting += !scn::is_ready_key(m, o->id);
                CHECK(waiting >= 2);
                CHECK(f <= 4);
            }
        }
        loop.wait_all();
        CHECK(raised_first);
        CHECK(failed_checked);
        CHECK(overflow_checked);
        CHECK(m.stats().device_requests_raised >= 1);
        m.shutdown();
    }
}

TEST_CASE("device path: bad input and calls out of order get clear errors") {
    {   // Not enabled: every device call says so.
        auto plain = rtas::vk::manager::create(gpu().d, {});
        REQUIRE(plain.has_value());
        REQUIRE(plain->begin_frame(1, 0).has_value());
        VkCommandBuffer cmd = begin_commands();
        auto r = plain->record_blas_table(cmd);
        CHECK(r.code() == rtas::errc::invalid_argument);
        CHECK(r.error().message.find("device_instances.enabled") != std::string::npos);
        CHECK(plain->device_instance_buffer(4).code() == rtas::errc::invalid_argument);
        CHECK(plain->build_tlas_device(cmd, {.count = 1}).code() == rtas::errc::invalid_argument);
        CHECK(plain->device_instances() == nullptr);
        CHECK(plain->device_feedback().frame == 0);
        submit_and_wait(cmd);
        plain->shutdown();
    }
    {
        rtas::vk::manager_create_info bad;
        bad.device_instances.enabled = true;
        bad.device_instances.request_capacity = 0;
        auto r = rtas::vk::manager::create(gpu().d, bad);
        REQUIRE_FALSE(r.has_value());
        CHECK(r.code() == rtas::errc::invalid_argument);
        CHECK(r.error().message.find("request_capacity") != std::string::npos);
    }
    {   // A writer stage the barriers could give no access to (the host): refused, not silently unsynchronised.
        rtas::vk::manager_create_info bad;
        bad.device_instances.enabled = true;
        bad.device_instances.writer_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_HOST_BIT;
        auto r = rtas::vk::manager::create(gpu().d, bad);
        CHECK(r.code() == rtas::errc::invalid_argument);
        CHECK(r.error().message.find("writer_stages") != std::string::npos);
    }
    rtas::vk::manager_create_info info;
    info.frames_in_flight = 2;
    info.device_instances.enabled = true;
    info.device_instances.initial_instance_capacity = 4;
    auto made = rtas::vk::manager::create(gpu().d, info);
    REQUIRE(made.has_value());
    auto& m = *made;
    scn::mesh a(40, 1, 1, 0.5f);
    const std::uint64_t max_instances = rtas::vk::query_acceleration_structure_properties(gpu().d).maxInstanceCount;
    VkCommandBuffer cmd = begin_commands();
    // Outside a frame.
    CHECK(m.record_blas_table(cmd).code() == rtas::errc::out_of_order);
    REQUIRE(m.begin_frame(1, 0).has_value());
    (void)m.request(a);
    (void)m.pump(cmd);
    // Before the table.
    CHECK(m.device_instance_buffer(4).code() == rtas::errc::out_of_order);
    auto early = m.build_tlas_device(cmd, {.count = 1});
    CHECK(early.code() == rtas::errc::out_of_order);
    CHECK(early.error().message.find("record_blas_table") != std::string::npos);
    CHECK(m.record_blas_table(VK_NULL_HANDLE).code() == rtas::errc::invalid_argument);
    REQUIRE(m.record_blas_table(cmd).has_value());
    CHECK(m.record_blas_table(cmd).code() == rtas::errc::out_of_order); // twice
    CHECK(m.device_instance_buffer(0).code() == rtas::errc::invalid_argument);
    if (max_instances < 0xFFFFFFFFu)
        CHECK(m.device_instance_buffer(std::uint32_t(max_instances + 1)).code() == rtas::errc::capacity_exceeded);
    auto buf = m.device_instance_buffer(4);
    REQUIRE(buf.has_value());
    CHECK(buf->offset % 256 == 0); // bindable as a storage buffer on any device (minStorageBufferOffsetAlignment <= 256)
    {   // Asked again in the frame: the same range; a count it would have to grow for is refused (the pass holds it).
        auto again = m.device_instance_buffer(3);
        REQUIRE(again.has_value());
        CHECK(again->address == buf->address);
        CHECK(again->buffer == buf->buffer);
        auto grow = m.device_instance_buffer(5);
        CHECK(grow.code() == rtas::errc::invalid_argument);
        CHECK(grow.error().message.find("once a frame") != std::string::npos);
        CHECK(m.device_instances()->stats().instance_reallocations == 0);
    }
    auto zero = m.build_tlas_device(cmd, {.count = 0});
    CHECK(zero.code() == rtas::errc::invalid_argument);
    CHECK(zero.error().message.find("count 0") != std::string::npos);
    auto misaligned = m.build_tlas_device(cmd, {.address = buf->address + 8, .count = 1});
    CHECK(misaligned.code() == rtas::errc::invalid_argument);
    CHECK(misaligned.error().message.find("16-byte") != std::string::npos);
    REQUIRE(m.device_instances()->stats().instance_capacity == 4);
    auto over = m.build_tlas_device(cmd, {.count = 5}); // rtas's buffer holds 4
    CHECK(over.code() == rtas::errc::invalid_argument);
    CHECK(over.error().message.find("instance_buffer") != std::string::npos);
    if (max_instances < 0xFFFFFFFFu)
        CHECK(m.build_tlas_device(cmd, {.count = std::uint32_t(max_instances + 1)}).code() ==
              rtas::errc::capacity_exceeded);
    CHECK(m.build_tlas_device(VK_NULL_HANDLE, {.count = 1}).code() == rtas::errc::invalid_argument);
    CHECK(m.tlas() == VK_NULL_HANDLE); // nothing was built by the failed calls
    // The instances must be written before the build: the unhittable records, here from the host side (a fill).
    // rtas's own buffer is device-local: build from an engine buffer instead.
    buffer own = make_buffer(64 * 4, VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
                                         VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT | VK_BUFFER_USAGE_STORAGE_BUFFER_BIT);
    {
        auto* recs = static_cast<VkAccelerationStructureInstanceKHR*>(own.mapped);
        for (int i = 0; i < 4; ++i) {
            recs[i] = VkAccelerationStructureInstanceKHR{};
            recs[i].accelerationStructureReference = m.device_instances()->hole_address();
        }
    }
    auto built = m.build_tlas_device(cmd, {.address = own.address, .count = 4});
    REQUIRE_MESSAGE(built.has_value(), built.error().message);
    CHECK(m.tlas() == built->tlas);
    CHECK(m.build_tlas_device(cmd, {.address = own.address, .count = 4}).code() == rtas::errc::out_of_order); // twice
    CHECK(m.record_blas_table(cmd).code() == rtas::errc::out_of_order); // after the TLAS
    CHECK(m.build_tlas(cmd, scn::draw_list{}).code() == rtas::errc::out_of_order);  // one TLAS path per frame
    CHECK(m.pump(cmd).first_error->code == rtas::errc::out_of_order);              // BLAS after the TLAS
    submit_and_wait(cmd);
    // Frame 2: the table first, the draw-list path after it is fine (one TLAS path per frame).
    VkCommandBuffer cmd2 = begin_commands();
    REQUIRE(m.begin_frame(2, 1).has_value());
    REQUIRE(m.record_blas_table(cmd2).has_value());
    {   // rtas's buffer without this frame's device_instance_buffer: it holds an older frame's records.
        auto stale_buffer = m.build_tlas_device(cmd2, {.count = 4});
        CHECK(stale_buffer.code() == rtas::errc::out_of_order);
        CHECK(stale_buffer.error().message.find("instance_buffer") != std::string::npos);
    }
    REQUIRE(m.build_tlas(cmd2, scn::draw_list{}).has_value());
    CHECK(m.build_tlas_device(cmd2, {.address = own.address, .count = 4}).code() == rtas::errc::out_of_order);
    submit_and_wait(cmd2);
    m.shutdown();
    destroy(own);
    CHECK(m.record_blas_table(cmd2).code() == rtas::errc::out_of_order); // after shutdown
}

// ---- the device path under every fallible call failing in turn ---------------------------------------------------
// The scenario of run() (removal, LRU eviction, compaction moving addresses, table and instance-buffer growth, an
// abandoned frame), its faults injected at the Vulkan level (counting_dispatch: device and host out of memory) and
// at the allocator level (faulty_allocator: sub-allocations and flushes that make no fallible Vulkan call), each in
// bursts of 1 and 4 calls from every fallible call in turn while the first frames run. Each run: nothing leaks or
// is destroyed twice, no mesh is ready without a BLAS or failed for good, no record the engine's shader wrote
// names anything but the hole or a BLAS ready in its frame and still alive, no validation message, and once the
// faults are lifted every placement traces like the CPU.
namespace {

using faulty_manager = rtas::vk::basic_manager<rtas::lru_policy, faulty_allocator>;

struct sweep_variant {
    int armed_frames = 12;     // faults may hit frames 1..armed_frames
    std::uint32_t in_flight = 2;
    bool abandon = true;       // frame 6 abandoned (and 1, 9, 10 with late adds)
    bool update = false;       // the device TLAS updated between rebuilds (may_update, rebuild_every 4)
    bool late = false;         // frame 9 places 8 more meshes (table and instance growth inside the armed frames)
};

struct sweep_run {
    bool created = false, final_traced = false;
    int errors = 0, armed = 0, live_after = 0, bad = 0, ready_wo = 0, failed_for_good = 0, validation = 0;
    int bad_records = 0, mismatched = 0;
    std::string first, first_bad_record;
};

sweep_run run_sweep(const sweep_variant& v) {
    auto& c = counts();
    const int live0 = c.live_objects(), bad0 = c.bad_destroys, val0 = validation_message_count();
    sweep_run r;
    auto note = [&](const rtas::error& e) {
        if (r.first.empty()) r.first = e.message;
        ++r.errors;
    };
    rtas::vk::manager_create_info info;
    info.frames_in_flight = v.in_flight;
    info.budget = rtas::build_budget{.max_builds = 2};
    info.blas.min_compaction_saving = 0; // lavapipe saves nothing: copy anyway (new address)
    info.queue.backoff_frames = 1;       // failed builds come back soon enough for the run to settle
    info.queue.max_backoff_frames = 2;
    info.device_instances.enabled = true;
    info.device_instances.initial_table_capacity = 1;
    info.device_instances.initial_instance_capacity = 2;
    info.device_instances.allow_update = v.update;
    info.device_instances.rebuild_every = v.update ? 4 : 0;
    info.memory.acceleration_structure_block_size = 1u << 20;
    info.memory.scratch_block_size = 1u << 16;
    info.memory.upload_block_size = 1u << 16;
    auto made = faulty_manager::create(counting_dispatch(), info, nullptr, {.byte_budget = 1, .min_idle_frames = 2});
    if (!made) {
        note(made.error());
        r.armed = armed_calls_now();
        r.live_after = c.live_objects() - live0;
        r.bad = c.bad_destroys - bad0;
        return r;
    }
    r.created = true;
    auto& m = *made;
    {
        scn::mesh a(1, 2, 2, 0.2f), b(2, 1, 1, 0.4f), cm(3, 1, 2, 0.6f), d(4, 1, 2, 0.3f);
        std::vector<std::unique_ptr<scn::mesh>> extra; // 8 placed late, the rest only requested
        for (std::uint64_t k = 5; k <= 30; ++k) extra.push_back(std::make_unique<scn::mesh>(k, 1, 1, 0.05f * float(k)));
        std::vector<placed> scene;
        scn::frame_loop loop(v.in_flight);
        scn::frame_traces traces(v.in_flight, scn::cell_rays(6, 6), "device sweep frame");
        writer w(v.in_flight, 64);
        std::vector<frame_expect> slot_expect(v.in_flight);
        std::vector<bool> slot_pending(v.in_flight, false);
        for (int f = 1; f <= v.armed_frames + 30 && !r.final_traced; ++f) {
            if (f == v.armed_frames + 1) { // the faults are lifted: the rest must recover
                r.armed = armed_calls_now();
                clear_all_faults();
            }
            VkCommandBuffer cmd = loop.begin();
            const std::uint64_t frame = loop.frame();
            traces.check(loop.slot(), frame - v.in_flight);
            if (slot_pending[loop.slot()]) {
                const frame_expect& e = slot_expect[loop.slot()];
                r.bad_records += check_records(w.mirror(loop.slot(), e.bound), e, frame - v.in_flight, &r.first_bad_record);
                slot_pending[loop.slot()] = false;
            }
            if (auto bf = m.begin_frame(frame, loop.completed()); !bf) {
                note(bf.error());
                loop.drop();
                continue;
            }
            if (f == 1)
                for (auto [mesh, cx, cy, id] : {std::tuple{&a, 0, 0, 1u}, {&a, 1, 0, 2u}, {&b, 2, 0, 3u}, {&cm, 3, 0, 4u}, {&d, 0, 1, 5u}})
                    scene.push_back({scn::object{mesh, cx, cy, id}, {}, mesh});
            if (f == 5) (void)m.remove(b);
            if (v.late && f == 9)
                for (std::size_t k = 0; k < extra.size(); ++k) {
                    if (k < 8) scene.push_back({scn::object{extra[k].get(), int(k % 6), 2 + int(k / 6), 10u + std::uint32_t(k)}, {}, extra[k].get()});
                    else if (auto q = m.request(*extra[k]); !q) note(q.error());
                }
            for (placed& p : scene) {
                if (p.mesh == &b && f >= 5 && f < 8) continue;  // removed; asked for again from frame 8 (a new handle)
                if (p.mesh == &cm && f >= 4 && f < 10) continue; // idle: evicted, asked for again from frame 10
                auto q = m.request(*p.mesh, 1000);
                if (!q) {
                    note(q.error());
                    continue;
                }
                p.h = q->handle;
            }
            const auto p = m.pump(cmd);
            if (p.first_error) note(*p.first_error);
            r.ready_wo += scn::ready_without_blas(m);
            auto view = m.record_blas_table(cmd);
            if (!view) {
                note(view.error());
                loop.submit();
                continue;
            }
            const frame_placements fp(scene);
            // An inactive tail that appears in frame 4: the instance buffer grows inside the armed frames.
            const std::uint32_t bound = static_cast<std::uint32_t>(fp.gp.size()) + (v.update || f > 3 ? 3 : 0);
            auto out = m.device_instance_buffer(bound);
            if (!out) {
                note(out.error());
                loop.submit();
                continue;
            }
            frame_expect e = expect_of(m, fp.objects, fp.hs, bound);
            w.record(cmd, loop.slot(), *view, out->address, fp.gp, bound);
            auto t = m.build_tlas_device(cmd, {.count = bound, .may_update = v.update});
            if (!t) {
                note(t.error());
                loop.submit();
                continue;
            }
            if (v.abandon && (f == 6 || (v.late && (f == 1 || f == 9 || f == 10)))) {
                if (auto ab = m.abandon_frame(); !ab) note(ab.error());
                loop.drop();
                continue;
            }
            bool all_ready = f > v.armed_frames && e.ready.size() == scene.size();
            for (const placed& pl : scene) all_ready = all_ready && scn::is_ready_key(m, pl.o.m->id);
            traces.record(cmd, loop.slot(), m.tlas(), scn::world(e.ready));
            r.final_traced = all_ready;
            slot_expect[loop.slot()] = std::move(e);
            slot_pending[loop.slot()] = true;
            loop.submit();
        }
        loop.wait_all();
        traces.check_all(loop.frame());
        for (std::uint32_t s = 0; s < v.in_flight; ++s)
            if (slot_pending[s])
                r.bad_records += check_records(w.mirror(s, slot_expect[s].bound), slot_expect[s], loop.frame(), &r.first_bad_record);
        r.mismatched = traces.mismatched();
        m.cache().for_each([&](rtas::blas_handle, const auto& en) { r.failed_for_good += en.state == rtas::blas_state::failed; });
        m.shutdown();
    }
    r.live_after = c.live_objects() - live0;
    r.bad = c.bad_destroys - bad0;
    r.validation = validation_message_count() - val0;
    return r;
}

void sweep(const sweep_variant& v) {
    clear_all_faults();
    const sweep_run base = run_sweep(v);
    REQUIRE(base.created);
    CHECK_MESSAGE(base.errors == 0, base.first);
    CHECK(base.final_traced);
    CHECK(base.bad_records == 0);
    for (VkResult code : {VK_ERROR_OUT_OF_DEVICE_MEMORY, VK_ERROR_OUT_OF_HOST_MEMORY, allocator_level}) {
        for (int burst : {1, 4}) {
            const int runs = sweep_each_call(
                {.code = code, .burst = burst}, [&] { return run_sweep(v); }, [](const sweep_run& r) { return r.armed; },
                [&](const sweep_run& r, int n) {
                    CAPTURE(code);
                    CAPTURE(burst);
                    CAPTURE(n);
                    CAPTURE(r.first);
                    CAPTURE(r.first_bad_record);
                    CHECK(r.live_after == 0);
                    CHECK(r.bad == 0);
                    CHECK(r.ready_wo == 0);
                    CHECK(r.failed_for_good == 0);
                    CHECK(r.bad_records == 0);
                    CHECK(r.validation == 0);
                    if (r.created) {
                        CHECK(r.final_traced);
                        CHECK(r.mismatched == 0);
                    }
                });
            CHECK(runs > 10);
        }
    }
}

} // namespace

TEST_CASE("device path: every fallible call failing in turn (Vulkan and allocator level), 2 frames in flight") {
    sweep({.armed_frames = 12, .in_flight = 2});
}

TEST_CASE("device path: every fallible call failing in turn, 3 frames in flight, updates, growth and abandons in the armed frames") {
    sweep({.armed_frames = 14, .in_flight = 3, .abandon = true, .update = true, .late = true});
}

TEST_CASE("device path: every fallible call failing in turn, 1 frame in flight, updates and growth, no abandon") {
    sweep({.armed_frames = 14, .in_flight = 1, .abandon = false, .update = true, .late = true});
}
