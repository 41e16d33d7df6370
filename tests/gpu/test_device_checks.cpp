// Checks written for what lavapipe cannot judge, run on every device (scripts/device-test runs them on the NVIDIA
// machine): lavapipe executes a submission nearly in order, compacts nothing, updates by rebuilding and aligns
// scratch to 8. Here frames really overlap on the GPU (3 in flight, the host waits only for the frame three back),
// BLAS builds of consecutive frames share one scratch buffer at the device's alignment, the library's own reader
// barrier (reader_stages naming the stage that traces) is the only thing ordering each TLAS build before its rays,
// a TLAS update after motion must trace exactly like a fresh build, and compaction must shrink where the driver
// compacts. Every frame's rays are checked against that frame's CPU reference.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/scenario.hpp" // scn::frame_loop
#include "support/test_geometry.hpp"

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/manager.hpp>

#include <algorithm>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

using namespace rtas_test;
namespace rv = rtas::vk;

namespace {

// ---- an engine's types, member-detected ------------------------------------------------------------------------
struct dev_mesh {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};
struct dev_object {
    dev_mesh* mesh = nullptr;
    rtas::transform3x4 transform = rtas::identity_transform;
    std::uint32_t custom_index = 0;
};
struct dev_draw_context {
    std::vector<dev_object> objects;
};

// Meshes of different shapes and sizes (so a build that read another build's scratch could not trace right), each
// placed several times on a grid; placements move every frame.
struct dev_scene {
    std::vector<std::vector<surface_data>> data;
    std::vector<uploaded_mesh> uploaded;
    std::vector<std::unique_ptr<dev_mesh>> meshes;
    std::vector<std::vector<cpu_triangle>> local;
    dev_draw_context dc;
    std::vector<std::uint32_t> mesh_of; // per object

    dev_scene(std::uint32_t mesh_count, std::uint32_t per_mesh) {
        for (std::uint32_t m = 0; m < mesh_count; ++m) {
            const int n = 2 + int(m % 5); // 8 to 72 triangles
            const auto index = m % 3 == 0 ? rtas::index_type::u16 : rtas::index_type::u32;
            data.push_back({quad_grid(-0.45f, -0.45f, 0.45f, 0.45f, 0.0f, n, index),
                            quad_grid(-0.45f, 0.2f, 0.1f, 0.45f, 0.2f + 0.05f * float(m % 4), 2, rtas::index_type::none)});
            uploaded.push_back(upload_mesh(data.back(), 16 + 4 * (m % 3), 0));
            auto mesh = std::make_unique<dev_mesh>();
            mesh->id = 5000 + m;
            mesh->surfaces = uploaded.back().surfaces;
            meshes.push_back(std::move(mesh));
            local.push_back(reference_triangles(data.back()));
        }
        for (std::uint32_t k = 0; k < mesh_count * per_mesh; ++k) {
            mesh_of.push_back(k % mesh_count);
            dc.objects.push_back({meshes[k % mesh_count].get(), rtas::identity_transform, 700 + k});
        }
        place(0);
    }
    ~dev_scene() {
        for (auto& u : uploaded) destroy(u);
    }

    // Object k on a 12-wide grid, turned about z and moved by a frame-dependent amount; the motion is small enough
    // that no object crosses another, so the rays see each one whole.
    void place(int frame) {
        for (std::size_t k = 0; k < dc.objects.size(); ++k) {
            const float a = 0.15f * std::sin(0.3f * float(frame) + float(k));
            const float x = float(k % 12) * 1.2f - 6.6f + 0.1f * std::cos(0.2f * float(frame + int(k)));
            const float y = float(k / 12) * 1.2f - 1.8f + 0.1f * std::sin(0.25f * float(frame) + float(k));
            const float c = std::cos(a), s = std::sin(a);
            dc.objects[k].transform = {{{c, -s, 0, x}, {s, c, 0, y}, {0, 0, 1, -0.01f * float(k % 7)}}};
        }
    }

    // World triangles of the objects whose mesh was ready (instance ids are not compared: the packer orders).
    std::vector<cpu_triangle> world(const std::vector<bool>& ready) const {
        std::vector<cpu_triangle> out;
        for (std::size_t k = 0; k < dc.objects.size(); ++k)
            if (ready[mesh_of[k]])
                append_world(out, local[mesh_of[k]], &dc.objects[k].transform.m[0][0],
                             std::int32_t(dc.objects[k].custom_index), -1);
        return out;
    }
};

std::vector<ray> scene_rays() { return ray_grid(-7.3f, -2.5f, 7.3f, 2.5f, 73, 25); }

// The stage that reads the TLAS: compute (ray query) or the ray-tracing pipeline.
VkPipelineStageFlags trace_stage() {
    return gpu().trace_with_pipeline ? VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR : VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
}

rv::manager make_manager(const rv::dispatch& d, rv::manager_create_info info) {
    info.tlas.reader_stages = trace_stage();
    auto m = rv::manager::create(d, info);
    REQUIRE_MESSAGE(m.has_value(), (m ? "" : m.error().message));
    return std::move(*m);
}

} // namespace

TEST_CASE("3 frames in flight, overlapping on the GPU: streamed BLAS share scratch, moving instances trace right") {
    constexpr std::uint32_t F = 3;
    auto& counted = counts();
    dev_scene sc(14, 4);
    rv::manager_create_info info;
    info.frames_in_flight = F;
    info.budget = {.max_builds = 2, .max_triangles = 0, .max_bytes = 0};
    info.packer.spatial_order = false; // the instance order holds under motion: updates stay legal
    info.blas.min_compaction_saving = 0; // compact wherever the driver saves anything
    auto mgr = make_manager(counting_dispatch(), info);
    const VkDeviceSize scratch_align = gpu().features.as_properties.minAccelerationStructureScratchOffsetAlignment;
    MESSAGE("device '" << gpu().device_name << "': scratch alignment " << scratch_align << ", rays by "
                       << std::string(gpu().trace_with_pipeline ? "ray-tracing pipeline" : "ray query"));

    scn::frame_loop loop(F); // the README's loop: frame f waits only for frame f - F
    std::vector<std::unique_ptr<tracer>> tracers;
    for (std::uint32_t s = 0; s < F; ++s) tracers.push_back(std::make_unique<tracer>(8192));
    std::vector<std::vector<cpu_triangle>> expected(F);
    const auto rays = scene_rays();
    int checked = 0, updates = 0, rebuilds = 0, batches = 0, last_hits = 0, overlapped = 0;
    std::uint64_t compactions = 0, not_ready = 0, saved = 0;

    // Slot s's frame has completed (begin() or wait_all() waited for it): its rays against its own reference.
    auto check_slot = [&](std::uint32_t s) {
        int hits = 0;
        CHECK(compare_hits(tracers[s]->results(), rays, expected[s], true, &hits) == 0);
        last_hits = hits;
        ++checked;
    };

    const int frames = 30;
    for (int f = 1; f <= frames; ++f) {
        CAPTURE(f);
        overlapped += loop.last_frame_running() ? 1 : 0;
        VkCommandBuffer cmd = loop.begin();
        const std::uint32_t s = loop.slot();
        REQUIRE(loop.frame() == std::uint64_t(f));
        if (f > int(F)) check_slot(s); // the frame three back
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()).has_value());
        const auto pumped = mgr.pump(cmd);
        REQUIRE_FALSE(pumped.first_error.has_value());
        compactions += pumped.compaction.recorded;
        not_ready += pumped.compaction.not_ready; // query results read without waiting: not there yet
        saved += pumped.compaction.bytes_saved();
        if (pumped.built > 0) {
            // What this frame's build call received: aligned to the device, disjoint (the validation layers do not
            // track scratch). The previous frame's builds, perhaps still running, used the same buffer: the
            // builder's pre-build barrier orders them.
            ++batches;
            const auto& used = counted.last_build_scratch;
            CHECK(used.size() == pumped.built);
            for (std::size_t i = 0; i < used.size(); ++i) {
                CHECK(used[i].address % scratch_align == 0);
                for (std::size_t j = 0; j < i; ++j)
                    CHECK((used[i].address + used[i].size <= used[j].address ||
                           used[j].address + used[j].size <= used[i].address));
            }
        }
        sc.place(f);
        std::vector<bool> ready(sc.meshes.size());
        for (std::size_t m = 0; m < sc.meshes.size(); ++m) {
            auto l = mgr.request(*sc.meshes[m]);
            REQUIRE(l.has_value());
            ready[m] = l->ready();
        }
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE_MESSAGE(t.has_value(), (t ? "" : t.error().message));
        (t->updated ? updates : rebuilds)++;
        expected[s] = sc.world(ready);
        // Only the manager's reader barrier orders this frame's TLAS build before these rays.
        tracers[s]->record(cmd, mgr.tlas(), rays, {.rt_stage_barrier = false});
        loop.submit();
    }
    loop.wait_all();
    for (std::uint32_t k = 0; k < F; ++k) check_slot(k); // the last F frames

    CHECK(checked == frames);
    CHECK(mgr.stats().blas_built == sc.meshes.size());
    CHECK(batches == 7);            // 14 meshes, two a frame
    CHECK(last_hits > 500);         // the last frames trace every mesh
    CHECK(updates > frames / 2);    // motion with a stable order refits the TLAS
    MESSAGE("frames " << frames << ": " << overlapped << " begun while the previous frame still ran on the GPU; "
                      << updates << " TLAS updates, " << rebuilds << " builds; " << compactions << " compactions saving "
                      << saved << " bytes, " << not_ready << " compaction queries not yet available when asked");
}

TEST_CASE("a TLAS updated after motion traces exactly like one built from scratch") {
    dev_scene sc(6, 6);
    rv::manager_create_info info;
    info.compaction = false; // the BLAS stay where they are: every frame after the first may update
    info.packer.spatial_order = false;
    auto mgr = make_manager(gpu().d, info);
    tracer updated_tr(8192), rebuilt_tr(8192);
    const auto rays = scene_rays();
    int updates = 0;
    for (int f = 1; f <= 12; ++f) {
        CAPTURE(f);
        VkCommandBuffer cmd = begin_commands();
        REQUIRE(mgr.begin_frame(std::uint64_t(f), std::uint64_t(f - 1)).has_value()); // the test waits each frame
        (void)mgr.pump(cmd);
        // Large turns: an update keeps the tree's topology, so only its bounds can follow; it must still be exact.
        sc.place(7 * f);
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        updated_tr.record(cmd, mgr.tlas(), rays, {.rt_stage_barrier = false});
        submit_and_wait(cmd);
        if (f < 3) continue; // frame 1 requests, frame 2 builds the BLAS, frame 3 instances them
        CHECK(t->pack.written == sc.dc.objects.size());
        updates += t->updated ? 1 : 0;

        // The same instances, built from scratch by hand.
        std::vector<tlas_instance> inst;
        for (const auto& o : sc.dc.objects) {
            auto l = mgr.request(*o.mesh);
            REQUIRE(l.has_value());
            REQUIRE(l->ready());
            tlas_instance ti;
            ti.blas = l->device_address;
            std::memcpy(ti.transform, &o.transform.m[0][0], sizeof(ti.transform));
            ti.custom_index = o.custom_index;
            inst.push_back(ti);
        }
        VkCommandBuffer c2 = begin_commands();
        traced_tlas fresh = record_tlas(c2, inst);
        submit_and_wait(c2);
        const auto a = updated_tr.results();
        const auto b = rebuilt_tr.trace(fresh.handle, rays);
        const std::vector<bool> all(sc.meshes.size(), true);
        int hits = 0;
        CHECK(compare_hits(a, rays, sc.world(all), true, &hits) == 0);
        CHECK(compare_hits(b, rays, sc.world(all), true) == 0);
        CHECK(hits > 400);
        int differ = 0;
        for (std::size_t i = 0; i < rays.size(); ++i)
            if (a[i].committed != b[i].committed || a[i].primitive_id != b[i].primitive_id ||
                a[i].custom_index != b[i].custom_index || a[i].geometry_index != b[i].geometry_index ||
                std::fabs(a[i].t - b[i].t) > 1e-5f)
                ++differ;
        CHECK(differ == 0);
        destroy(fresh);
    }
    CHECK(updates >= 9); // frames 4..12 refit the TLAS of frame 3
}

TEST_CASE("compaction shrinks where the driver compacts, and the compacted BLAS trace like the originals") {
    using ring_t = rtas::basic_deferred_delete<rv::garbage, rv::garbage_deleter<rv::block_allocator>>;
    auto alloc = rv::block_allocator::create(gpu().d, {});
    REQUIRE(alloc);
    auto builder = rv::blas_builder::create(gpu().d, *alloc, {.max_compactions_per_frame = 64, .min_compaction_saving = 0});
    REQUIRE(builder);
    ring_t ring({}, {&gpu().d, &*alloc});
    std::uint64_t frame = 1;

    std::vector<std::vector<surface_data>> meshes;
    std::vector<uploaded_mesh> up;
    for (int k = 0; k < 8; ++k) {
        meshes.push_back({quad_grid(-0.5f, -0.5f, 0.5f, 0.5f, 0.02f * float(k), 8 + 6 * k, rtas::index_type::u32),
                          quad_grid(-0.5f, 0.3f, 0.0f, 0.5f, 0.3f, 3, rtas::index_type::u16)});
        up.push_back(upload_mesh(meshes.back()));
    }
    std::vector<rv::blas_build_input> inputs;
    for (auto& m : up) inputs.push_back({.surfaces = m.surfaces, .allow_compaction = true});
    VkCommandBuffer cmd = begin_commands();
    auto res = builder->record_builds(cmd, inputs, frame, ring);
    std::vector<rv::blas_object> objs;
    for (auto& r : res) {
        REQUIRE_MESSAGE(r.has_value(), (r ? "" : r.error().message));
        objs.push_back(*r);
    }
    submit_and_wait(cmd);
    ring.collect(frame++);

    auto instances = [&](const std::vector<rv::blas_object>& o) {
        std::vector<tlas_instance> inst;
        for (std::size_t k = 0; k < o.size(); ++k) {
            tlas_instance ti;
            ti.blas = o[k].address;
            ti.transform[3] = 1.2f * float(k) - 4.2f;
            ti.custom_index = std::uint32_t(k + 1);
            inst.push_back(ti);
        }
        return inst;
    };
    std::vector<cpu_triangle> world;
    const auto inst0 = instances(objs);
    for (std::size_t k = 0; k < objs.size(); ++k)
        append_world(world, reference_triangles(meshes[k]), inst0[k].transform, std::int32_t(k + 1), std::int32_t(k));
    const auto rays = ray_grid(-4.8f, -0.6f, 4.8f, 0.6f, 96, 24);
    tracer tr(8192);
    cmd = begin_commands();
    traced_tlas before_tlas = record_tlas(cmd, inst0);
    submit_and_wait(cmd);
    const auto before_hits = tr.trace(before_tlas.handle, rays);
    destroy(before_tlas);

    // The query results are read without waiting, only for frames known complete: here every frame is.
    std::vector<rv::blas_object*> ptrs;
    for (auto& o : objs) ptrs.push_back(&o);
    VkDeviceSize bytes_before = 0, bytes_after = 0;
    int frames = 0;
    while (std::any_of(objs.begin(), objs.end(), [](const rv::blas_object& o) { return o.compaction_query >= 0; })) {
        REQUIRE(++frames <= 4);
        cmd = begin_commands();
        auto rep = builder->record_compactions(cmd, ptrs, frame, frame - 1, ring);
        CHECK(rep.failed == 0);
        bytes_before += rep.bytes_before;
        bytes_after += rep.bytes_after;
        submit_and_wait(cmd);
        ring.collect(frame++);
    }
    MESSAGE("compaction on '" << gpu().device_name << "': " << bytes_before << " -> " << bytes_after << " bytes");
    CHECK(bytes_after <= bytes_before);
    if (gpu().driver_id == VK_DRIVER_ID_NVIDIA_PROPRIETARY) {
        // Measured there: about 18% saved. Lavapipe compacts to the same size.
        CHECK(bytes_after < bytes_before);
        for (const auto& o : objs) CHECK(o.compacted);
    }

    cmd = begin_commands();
    traced_tlas after_tlas = record_tlas(cmd, instances(objs));
    submit_and_wait(cmd);
    const auto after_hits = tr.trace(after_tlas.handle, rays);
    int hits = 0;
    CHECK(compare_hits(before_hits, rays, world, true, &hits) == 0);
    CHECK(compare_hits(after_hits, rays, world, true) == 0);
    CHECK(hits > 1000);
    destroy(after_tlas);

    for (auto& o : objs) builder->retire(o, frame, ring);
    ring.flush();
    for (auto& m : up) destroy(m);
}
