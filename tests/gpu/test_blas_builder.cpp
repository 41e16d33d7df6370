// rtas::vk::blas_builder on lavapipe under validation: batched builds traced against the CPU reference (several
// surfaces, u16/u32/non-indexed, non-opaque, 64-byte stride with an offset), scratch layout of a batch, per-input
// validation, non-blocking compaction, refit with periodic rebuild, steady state without allocations.
#include <doctest/doctest.h>

#include <type_traits>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp"

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/blas_builder.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

using namespace rtas_test;
namespace rv = rtas::vk;
using rtas::errc;
using rtas::index_type;

// Move construction moves the state whole; move assignment frees the old scratch through the allocator, which may
// allocate.
static_assert(std::is_nothrow_move_constructible_v<rv::blas_builder>);
static_assert(!std::is_nothrow_move_assignable_v<rv::blas_builder>, "blas_builder's move-assignment may allocate");

namespace {
using ring_t = rtas::basic_deferred_delete<rv::garbage, rv::garbage_deleter<rv::block_allocator>>;

// Allocator, builder and ring in the order that tears them down safely (ring first, allocator last).
struct env {
    rv::block_allocator alloc;
    rv::blas_builder builder;
    ring_t ring;
    std::uint64_t frame = 1;

    explicit env(const rv::dispatch& d = gpu().d, const rv::blas_builder_create_info& bi = {})
        : alloc(make_alloc(d)), builder(make_builder(d, alloc, bi)), ring({}, {&d, &alloc}) {}

    static rv::block_allocator make_alloc(const rv::dispatch& d) {
        auto a = rv::block_allocator::create(d, {});
        REQUIRE(a);
        return std::move(a).value();
    }
    static rv::blas_builder make_builder(const rv::dispatch& d, rv::block_allocator& a, const rv::blas_builder_create_info& bi) {
        auto b = rv::blas_builder::create(d, a, bi);
        REQUIRE(b);
        return std::move(b).value();
    }
    // Submits, waits (test side), and collects the ring up to the frame just finished.
    void finish(VkCommandBuffer cmd) {
        submit_and_wait(cmd);
        ring.collect(frame);
        ++frame;
    }
};

rv::blas_object built(rtas::result<rv::blas_object>& r) {
    REQUIRE_MESSAGE(r.has_value(), (r.has_value() ? std::string() : r.error().message));
    return r.value();
}

std::vector<cpu_triangle> world_of(const std::vector<std::vector<cpu_triangle>>& locals, const std::vector<tlas_instance>& inst) {
    std::vector<cpu_triangle> w;
    for (std::size_t k = 0; k < inst.size(); ++k)
        append_world(w, locals[k], inst[k].transform, std::int32_t(inst[k].custom_index), std::int32_t(k));
    return w;
}

tlas_instance at(VkDeviceAddress blas, float x, float y, float z, std::uint32_t custom) {
    tlas_instance t;
    t.blas = blas;
    t.transform[3] = x;
    t.transform[7] = y;
    t.transform[11] = z;
    t.custom_index = custom;
    return t;
}
} // namespace

TEST_CASE("a mesh of several surfaces: u16, u32, non-indexed, non-opaque, stride 64 with offset 16") {
    env e;
    // Surface 2 is empty: a geometry without primitives, so geometry index = surface index (0, 1, 3, 4 hit).
    // Its vertex fields are left 0, as an engine may: the builder borrows surface 0's (validation would say
    // otherwise: VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03804).
    std::vector<surface_data> s;
    s.push_back(quad_grid(-1.0f, -1.0f, 0.0f, 0.0f, 0.0f, 4, index_type::u16));
    s.push_back(quad_grid(0.0f, -1.0f, 1.0f, 0.0f, 0.5f, 3, index_type::u32));
    s.push_back(surface_data{});
    s.push_back(quad_grid(-1.0f, 0.0f, 0.0f, 1.0f, 0.25f, 2, index_type::none));
    s.push_back(quad_grid(0.0f, 0.0f, 1.0f, 1.0f, 0.75f, 3, index_type::u32, /*opaque=*/false));
    auto mesh = upload_mesh(s, 64, 16);
    REQUIRE(mesh.surfaces[2].triangle_count == 0);
    mesh.surfaces[2].vertex_address = 0;
    mesh.surfaces[2].vertex_stride = 0;
    mesh.surfaces[2].vertex_format = VK_FORMAT_UNDEFINED;
    mesh.surfaces[2].index_address = 3; // misaligned: never read
    const auto local = reference_triangles(s);

    VkCommandBuffer cmd = begin_commands();
    const rv::blas_build_input input{mesh.surfaces};
    auto res = e.builder.record_builds(cmd, std::span(&input, 1), e.frame, e.ring);
    REQUIRE(res.size() == 1);
    rv::blas_object obj = built(res[0]);
    CHECK(obj.geometry_count == 5);
    CHECK(obj.primitive_count == 32 + 18 + 8 + 18);
    CHECK(obj.storage.offset % 256 == 0);
    CHECK((obj.flags & VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR) != 0);
    CHECK(obj.compaction_query == -1);
    std::vector<tlas_instance> inst{at(obj.address, 0, 0, 0, 7), at(obj.address, 3.0f, 0, -1.0f, 9)};
    traced_tlas tlas = record_tlas(cmd, inst);
    e.finish(cmd);
    const auto world = world_of({local, local}, inst);

    const auto rays = ray_grid(-1.2317f, -1.1873f, 4.1791f, 1.1931f, 53, 23);
    tracer tr;
    int hits = 0;
    // Default: the non-opaque surface is only a candidate, never committed.
    auto plain = tr.trace(tlas.handle, rays);
    CHECK(compare_hits(plain, rays, world, /*confirm=*/false, &hits) == 0);
    CHECK(hits > 300);
    // Candidates: exactly one per non-opaque triangle crossed (NO_DUPLICATE_ANY_HIT), none elsewhere.
    int candidate_rays = 0, bad_candidates = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        std::uint32_t expected = 0;
        const vec3 o{rays[i].origin[0], rays[i].origin[1], rays[i].origin[2]}, dir{0, 0, -1};
        for (const auto& t : world)
            if (!t.opaque && intersect_triangle(o, dir, t.a, t.b, t.c) >= 0.0f) ++expected;
        if (expected > 0) ++candidate_rays;
        if (plain[i].candidates != expected && ++bad_candidates <= 5)
            FAIL_CHECK("ray " << i << ": " << plain[i].candidates << " candidates, expected " << expected);
    }
    CHECK(bad_candidates == 0);
    CHECK(candidate_rays > 50);
    // Confirmed candidates (an alpha test that passes) commit like opaque triangles, with geometry index 4.
    auto confirmed = tr.trace(tlas.handle, rays, {.confirm_candidates = true});
    CHECK(compare_hits(confirmed, rays, world, true) == 0);
    CHECK(std::count_if(confirmed.begin(), confirmed.end(), [](const hit& h) { return h.geometry_index == 4; }) > 50);
    // gl_RayFlagsOpaqueEXT forces it opaque: committed without any candidate.
    auto forced = tr.trace(tlas.handle, rays, {.ray_flags = 1});
    CHECK(compare_hits(forced, rays, world, true) == 0);
    CHECK(std::all_of(forced.begin(), forced.end(), [](const hit& h) { return h.candidates == 0; }));
    // Every surface with triangles shows up under its own index; the empty one never.
    for (int g : {0, 1, 3, 4})
        CHECK(std::any_of(forced.begin(), forced.end(), [g](const hit& h) { return h.geometry_index == g; }));
    CHECK(std::none_of(forced.begin(), forced.end(), [](const hit& h) { return h.geometry_index == 2; }));

    e.builder.retire(obj, e.frame, e.ring);
    e.ring.flush();
    destroy(tlas);
    destroy(mesh);
}

TEST_CASE("a batch is one build call between two barriers, with disjoint aligned scratch ranges") {
    auto& c = counts();
    env e(counting_dispatch());
    const VkDeviceSize align = e.builder.scratch_alignment();
    MESSAGE("minAccelerationStructureScratchOffsetAlignment = " << align);
    CHECK(align >= 1);

    std::vector<std::vector<surface_data>> meshes;
    std::vector<uploaded_mesh> up;
    for (int n = 1; n <= 6; ++n) {
        meshes.push_back({quad_grid(0.0f, 0.0f, 1.0f, 1.0f, 0.1f * float(n), n * 3, n % 2 ? index_type::u32 : index_type::u16)});
        up.push_back(upload_mesh(meshes.back()));
    }
    std::vector<rv::blas_build_input> inputs;
    for (auto& m : up) inputs.push_back({m.surfaces});

    VkCommandBuffer cmd = begin_commands();
    const call_counts before = c;
    auto res = e.builder.record_builds(cmd, inputs, e.frame, e.ring);
    CHECK(c.cmd_build - before.cmd_build == 1);
    CHECK(c.cmd_build_infos - before.cmd_build_infos == 6);
    CHECK(c.cmd_barrier - before.cmd_barrier == 2);

    std::vector<rv::blas_object> objs;
    for (auto& r : res) objs.push_back(built(r));
    // What the build call really received (captured by the counting table, sizes asked of the driver): each build's
    // scratch is aligned, inside the builder's scratch buffer, and overlaps no other build's. The validation layers
    // do not track AS scratch, so this is the only proof.
    REQUIRE(c.last_build_scratch.size() == 6);
    for (std::size_t i = 0; i < 6; ++i) {
        const auto& u = c.last_build_scratch[i];
        CHECK(u.size > 0);
        CHECK(u.address % align == 0);
        CHECK(u.address >= e.builder.scratch().address);
        CHECK(u.address + u.size <= e.builder.scratch().address + e.builder.scratch().size);
        for (std::size_t j = 0; j < i; ++j) {
            const auto& v = c.last_build_scratch[j];
            CHECK_MESSAGE((u.address + u.size <= v.address || v.address + v.size <= u.address),
                          "builds " << j << " and " << i << " share scratch");
        }
    }
    auto ranges = e.builder.last_scratch_ranges();
    REQUIRE(ranges.size() == 6);
    const rv::allocation& scratch = e.builder.scratch();
    for (std::size_t i = 0; i < ranges.size(); ++i) {
        CHECK(ranges[i].offset % align == 0);
        CHECK(ranges[i].address % align == 0);
        CHECK(ranges[i].address == scratch.address + ranges[i].offset);
        CHECK(ranges[i].size >= objs[i].build_scratch_size);
        CHECK(ranges[i].offset + ranges[i].size <= scratch.size);
        for (std::size_t j = 0; j < ranges.size(); ++j)
            if (i != j)
                CHECK((ranges[i].offset + ranges[i].size <= ranges[j].offset || ranges[j].offset + ranges[j].size <= ranges[i].offset));
    }
    std::vector<tlas_instance> inst;
    std::vector<std::vector<cpu_triangle>> locals;
    for (std::size_t k = 0; k < objs.size(); ++k) {
        inst.push_back(at(objs[k].address, 1.5f * float(k), 0, 0, std::uint32_t(k)));
        locals.push_back(reference_triangles(meshes[k]));
    }
    traced_tlas tlas = record_tlas(cmd, inst);
    e.finish(cmd);
    const auto rays = ray_grid(-0.2113f, -0.1871f, 8.7093f, 1.1783f, 89, 13);
    tracer tr;
    int hits = 0;
    CHECK(compare_hits(tr.trace(tlas.handle, rays), rays, world_of(locals, inst), true, &hits) == 0);
    CHECK(hits > 500);

    // A batch that needs more scratch grows it (the old one goes to the ring); a batch that fits allocates nothing.
    const auto grown_before = e.builder.stats().scratch_growths;
    auto big_mesh = std::vector<surface_data>{quad_grid(0, 0, 1, 1, 0, 40, index_type::u32)};
    auto big = upload_mesh(big_mesh);
    std::vector<rv::blas_build_input> big_inputs(12, rv::blas_build_input{big.surfaces});
    cmd = begin_commands();
    auto res2 = e.builder.record_builds(cmd, big_inputs, e.frame, e.ring);
    REQUIRE(res2[0]);
    MESSAGE("scratch of a 3200-triangle BLAS: build " << res2[0]->build_scratch_size << " bytes, update "
                                                      << res2[0]->update_scratch_size << " bytes");
    CHECK(e.builder.stats().scratch_growths == grown_before + 1);
    CHECK(e.ring.size() == 1); // the old scratch
    e.finish(cmd);
    CHECK(e.ring.empty());
    const call_counts steady = c;
    cmd = begin_commands();
    auto res3 = e.builder.record_builds(cmd, inputs, e.frame, e.ring);
    e.finish(cmd);
    CHECK(c.allocate_memory == steady.allocate_memory); // AS storage and scratch come from existing blocks
    CHECK(c.create_buffer == steady.create_buffer);
    CHECK(c.create_query_pool == steady.create_query_pool);
    CHECK(c.create_acceleration_structure - steady.create_acceleration_structure == 6); // the new BLAS themselves

    for (auto& o : objs) e.builder.retire(o, e.frame, e.ring);
    for (auto* rs : {&res2, &res3})
        for (auto& r : *rs) {
            REQUIRE(r);
            e.builder.retire(*r, e.frame, e.ring);
        }
    e.ring.flush();
    destroy(tlas);
    destroy(big);
    for (auto& m : up) destroy(m);
}

TEST_CASE("invalid inputs fail alone with errc and a message naming input and surface") {
    auto& c = counts();
    env e(counting_dispatch());
    std::vector<surface_data> good_a{quad_grid(-1, -1, 0, 0, 0, 3, index_type::u32)};
    std::vector<surface_data> good_b{quad_grid(0, 0, 1, 1, 0.5f, 2, index_type::u16)};
    auto a = upload_mesh(good_a), b = upload_mesh(good_b);
    const rtas::surface_desc ok = a.surfaces[0];

    auto bad = [&](auto f) {
        rtas::surface_desc s = ok;
        f(s);
        return std::vector<rtas::surface_desc>{ok, s}; // the bad one is surface 1
    };
    auto null_vertex = bad([](auto& s) { s.vertex_address = 0; });
    auto zero_stride = bad([](auto& s) { s.vertex_stride = 0; });
    auto odd_stride = bad([](auto& s) { s.vertex_stride = 6; });
    auto odd_index = bad([](auto& s) { s.index = index_type::u16; s.index_address += 1; });
    auto null_index = bad([](auto& s) { s.index_address = 0; });
    auto short_soup = bad([](auto& s) { s.index = index_type::none; s.max_vertex = 3 * s.triangle_count - 2; });
    auto bad_format = bad([](auto& s) { s.vertex_format = VK_FORMAT_R8_UNORM; }); // no AS vertex format at all
    auto huge_stride = bad([](auto& s) { s.vertex_stride = 1ull << 33; });
    auto odd_vertex = bad([](auto& s) { s.vertex_address += 2; });
    auto corrupt_index = bad([](auto& s) { s.index = static_cast<index_type>(7); });
    std::vector<rtas::surface_desc> no_triangles{ok, ok};
    no_triangles[0].triangle_count = no_triangles[1].triangle_count = 0;

    std::vector<rv::blas_build_input> inputs{
        {a.surfaces}, {null_vertex}, {b.surfaces}, {zero_stride}, {odd_stride}, {{}},
        {no_triangles}, {odd_index}, {short_soup}, {null_index}, {bad_format}, {huge_stride}, {odd_vertex},
        {corrupt_index},
    };
    struct expect { std::size_t input; const char* what; bool surface; errc code = errc::invalid_argument; };
    const expect expected[] = {{1, "vertex_address", true},  {3, "vertex_stride is 0", true},
                               {4, "vertex_stride 6", true}, {5, "no surfaces", false},
                               {6, "no triangles", false},   {7, "index_address", true},
                               {8, "max_vertex", true, errc::out_of_range},
                               {9, "index_address is 0", true}, {10, "vertex_format", true},
                               {11, "exceeds 2^32-1", true}, {12, "vertex_address", true},
                               {13, "index type 7", true}};

    VkCommandBuffer cmd = begin_commands();
    const call_counts before = c;
    auto res = e.builder.record_builds(cmd, inputs, e.frame, e.ring);
    REQUIRE(res.size() == inputs.size());
    CHECK(c.cmd_build - before.cmd_build == 1);
    CHECK(c.cmd_build_infos - before.cmd_build_infos == 2); // only the valid ones are recorded
    for (const auto& x : expected) {
        CAPTURE(x.input);
        REQUIRE_FALSE(res[x.input].has_value());
        CHECK(res[x.input].code() == x.code);
        const std::string& msg = res[x.input].error().message;
        CAPTURE(msg);
        CHECK(msg.find("blas input " + std::to_string(x.input)) != std::string::npos);
        CHECK(msg.find(x.what) != std::string::npos);
        if (x.surface) CHECK(msg.find("surface 1") != std::string::npos);
    }
    rv::blas_object oa = built(res[0]), ob = built(res[2]);
    std::vector<tlas_instance> inst{at(oa.address, 0, 0, 0, 1), at(ob.address, 0, 0, 0, 2)};
    traced_tlas tlas = record_tlas(cmd, inst);
    e.finish(cmd);
    const auto rays = ray_grid(-1.1173f, -1.0891f, 1.1237f, 1.0917f, 37, 37);
    tracer tr;
    int hits = 0;
    CHECK(compare_hits(tr.trace(tlas.handle, rays), rays,
                       world_of({reference_triangles(good_a), reference_triangles(good_b)}, inst), true, &hits) == 0);
    CHECK(hits > 500);

    // A batch with no valid input records nothing at all.
    cmd = begin_commands();
    const call_counts none = c;
    auto res2 = e.builder.record_builds(cmd, std::span(inputs).subspan(3, 3), e.frame, e.ring);
    CHECK(std::none_of(res2.begin(), res2.end(), [](auto& r) { return r.has_value(); }));
    CHECK(c.cmd_build == none.cmd_build);
    CHECK(c.cmd_barrier == none.cmd_barrier);
    e.finish(cmd);

    e.builder.retire(oa, e.frame, e.ring);
    e.builder.retire(ob, e.frame, e.ring);
    e.ring.flush();
    destroy(tlas);
    destroy(a);
    destroy(b);
}

TEST_CASE("compaction: query read without waiting, copy, original destroyed, compacted BLAS traces") {
    env e(gpu().d, {.max_compactions_per_frame = 2, .min_compaction_saving = 0});
    std::vector<std::vector<surface_data>> meshes;
    std::vector<uploaded_mesh> up;
    for (int k = 0; k < 3; ++k) {
        meshes.push_back({quad_grid(0, 0, 1, 1, 0.2f * float(k), 10 + 4 * k, index_type::u32),
                          quad_grid(0, 1, 1, 2, 0.1f, 3, index_type::none, k != 1)});
        up.push_back(upload_mesh(meshes.back(), 32, 8));
    }
    std::vector<rv::blas_build_input> inputs;
    for (auto& m : up) inputs.push_back({.surfaces = m.surfaces, .allow_compaction = true});

    VkCommandBuffer cmd = begin_commands();
    auto res = e.builder.record_builds(cmd, inputs, e.frame, e.ring);
    std::vector<rv::blas_object> objs;
    for (auto& r : res) objs.push_back(built(r));
    for (auto& o : objs) CHECK(o.compaction_query >= 0);
    CHECK(e.builder.stats().compaction_queries_in_use == 3);
    std::vector<rv::blas_object*> ptrs;
    for (auto& o : objs) ptrs.push_back(&o);
    // The build frame has not completed: nothing is read, nothing waits.
    auto early = e.builder.record_compactions(cmd, ptrs, e.frame, e.frame - 1, e.ring);
    CHECK(early.recorded == 0);
    CHECK(early.not_ready == 3);
    e.finish(cmd);

    std::vector<rv::blas_object> originals = objs;
    VkDeviceSize before = 0, after = 0;
    int frames = 0;
    while (std::any_of(objs.begin(), objs.end(), [](auto& o) { return o.compaction_query >= 0; })) {
        REQUIRE(++frames <= 3);
        cmd = begin_commands();
        auto rep = e.builder.record_compactions(cmd, ptrs, e.frame, e.frame - 1, e.ring);
        CHECK(rep.failed == 0);
        CHECK(rep.recorded <= 2); // the per-frame cap
        if (frames == 1) CHECK(rep.deferred == 1);
        before += rep.bytes_before;
        after += rep.bytes_after;
        CHECK(e.ring.size() == rep.recorded); // originals wait in the ring for this frame
        e.finish(cmd);
        CHECK(e.ring.empty()); // ... and are destroyed once it completed
    }
    CHECK(frames == 2);
    CHECK(e.builder.stats().compaction_queries_in_use == 0);
    for (std::size_t k = 0; k < objs.size(); ++k) {
        CHECK(objs[k].compacted);
        CHECK(objs[k].handle != originals[k].handle);
        CHECK(objs[k].size <= originals[k].size);
        CHECK(objs[k].storage.offset % 256 == 0);
    }
    MESSAGE("compaction on " << gpu().device_name << ": " << before << " -> " << after << " bytes ("
                             << (before ? 100.0 * double(after) / double(before) : 0.0) << "%)");
    CHECK(after <= before);
    CHECK(e.builder.stats().compaction_bytes_saved == before - after);

    std::vector<tlas_instance> inst;
    std::vector<std::vector<cpu_triangle>> locals;
    for (std::size_t k = 0; k < objs.size(); ++k) {
        inst.push_back(at(objs[k].address, 1.5f * float(k), 0, 0, std::uint32_t(k + 1)));
        locals.push_back(reference_triangles(meshes[k]));
    }
    cmd = begin_commands();
    traced_tlas tlas = record_tlas(cmd, inst);
    e.finish(cmd);
    const auto rays = ray_grid(-0.1173f, -0.1291f, 4.1237f, 2.0917f, 61, 29);
    tracer tr;
    int hits = 0;
    CHECK(compare_hits(tr.trace(tlas.handle, rays, {.ray_flags = 1}), rays, world_of(locals, inst), true, &hits) == 0);
    CHECK(hits > 700);

    // With the default threshold a compaction that saves less than 256 bytes is skipped (lavapipe saves nothing).
    {
        env d;
        VkCommandBuffer c2 = begin_commands();
        const rv::blas_build_input in{.surfaces = up[0].surfaces, .allow_compaction = true};
        auto r = d.builder.record_builds(c2, std::span(&in, 1), d.frame, d.ring);
        rv::blas_object o = built(r[0]);
        d.finish(c2);
        c2 = begin_commands();
        rv::blas_object* p = &o;
        auto rep = d.builder.record_compactions(c2, std::span(&p, 1), d.frame, d.frame - 1, d.ring);
        d.finish(c2);
        // Either outcome is legal for a driver; each must mean what it says. (Lavapipe compacts to the same size:
        // skipped, and the original kept.)
        CHECK(rep.recorded + rep.skipped == 1);
        CHECK(o.compaction_query == -1);
        if (rep.skipped) CHECK_FALSE(o.compacted);
        if (rep.recorded) {
            CHECK(o.compacted);
            CHECK(rep.bytes_saved() >= rv::blas_builder_create_info{}.min_compaction_saving);
        }
        MESSAGE("default threshold: " << std::string(rep.skipped ? "skipped (saving below 256 bytes)" : "compacted"));
        d.builder.retire(o, d.frame, d.ring);
    }

    for (auto& o : objs) e.builder.retire(o, e.frame, e.ring);
    e.ring.flush();
    destroy(tlas);
    for (auto& m : up) destroy(m);
}

TEST_CASE("refit: MODE_UPDATE after the vertices moved, a full rebuild every N updates, no allocation") {
    auto& c = counts();
    env e(counting_dispatch(), {.rebuild_after_updates = 3});
    auto deform = [](int k) {
        std::vector<surface_data> s{quad_grid(-1, -1, 1, 1, 0, 8, index_type::u32),
                                    quad_grid(-1, 1, 1, 2, 0.3f, 2, index_type::none, false)};
        for (auto& sd : s)
            for (auto& p : sd.positions) p.z += 0.25f * float(k) + 0.2f * float(k) * std::sin(3.0f * p.x + float(k)) * std::cos(2.0f * p.y);
        return s;
    };
    auto surfaces = deform(0);
    auto mesh = upload_mesh(surfaces, 64, 16);
    const rv::blas_build_input in{.surfaces = mesh.surfaces, .allow_update = true, .prefer_fast_build = true};
    VkCommandBuffer cmd = begin_commands();
    auto res = e.builder.record_builds(cmd, std::span(&in, 1), e.frame, e.ring);
    rv::blas_object obj = built(res[0]);
    CHECK((obj.flags & VK_BUILD_ACCELERATION_STRUCTURE_ALLOW_UPDATE_BIT_KHR) != 0);
    CHECK((obj.flags & VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_BUILD_BIT_KHR) != 0);
    e.finish(cmd);
    const auto handle = obj.handle;
    const auto rays = ray_grid(-1.1173f, -1.1291f, 1.1237f, 2.0917f, 41, 53);
    tracer tr;
    // Odd frames use the returning overload, even ones the appending one into a vector kept across frames, as the
    // pump does: its storage is reused once cleared.
    std::vector<rtas::result<rv::blas_refit_outcome>> kept;
    const void* kept_storage = nullptr;

    for (int k = 1; k <= 4; ++k) {
        CAPTURE(k);
        surfaces = deform(k);
        rewrite_positions(mesh, surfaces);
        cmd = begin_commands();
        const call_counts before = c;
        const rv::blas_refit_input r{&obj, mesh.surfaces};
        std::vector<rtas::result<rv::blas_refit_outcome>> returned;
        if (k % 2 == 1) {
            returned = e.builder.record_refits(cmd, std::span(&r, 1), e.frame, e.ring);
        } else {
            kept.clear();
            e.builder.record_refits(cmd, std::span(&r, 1), e.frame, e.ring, kept);
            if (kept_storage != nullptr) CHECK(static_cast<const void*>(kept.data()) == kept_storage);
            kept_storage = kept.data();
        }
        const auto& out = k % 2 == 1 ? returned : kept;
        REQUIRE(out.size() == 1);
        REQUIRE(out[0]);
        CHECK(*out[0] == (k == 4 ? rv::blas_refit_outcome::rebuilt : rv::blas_refit_outcome::updated));
        CHECK(obj.update_count == (k == 4 ? 0u : std::uint32_t(k)));
        CHECK(obj.handle == handle); // in place
        CHECK(c.cmd_build - before.cmd_build == 1);
        CHECK(c.cmd_barrier - before.cmd_barrier == 2);
        CHECK(c.allocate_memory == before.allocate_memory); // steady state: nothing allocated or created
        CHECK(c.create_buffer == before.create_buffer);
        CHECK(c.create_acceleration_structure == before.create_acceleration_structure);
        CHECK(c.create_query_pool == before.create_query_pool);
        std::vector<tlas_instance> inst{at(obj.address, 0, 0, 0, 5)};
        traced_tlas tlas = record_tlas(cmd, inst);
        e.finish(cmd);
        int hits = 0;
        CHECK(compare_hits(tr.trace(tlas.handle, rays, {.confirm_candidates = true}), rays,
                           world_of({reference_triangles(surfaces)}, inst), true, &hits) == 0);
        CHECK(hits > 1000);
        destroy(tlas);
    }
    const auto st = e.builder.stats();
    CHECK(st.updates == 3);
    CHECK(st.rebuilds == 1);

    // A changed topology, or an object built without allow_update, is refused; the other refit in the batch runs.
    auto other_s = std::vector<surface_data>{quad_grid(-1, -1, 1, 1, 0, 7, index_type::u32)};
    auto other = upload_mesh(other_s);
    cmd = begin_commands();
    const rv::blas_build_input fixed_in{other.surfaces};
    auto fixed_res = e.builder.record_builds(cmd, std::span(&fixed_in, 1), e.frame, e.ring);
    rv::blas_object fixed = built(fixed_res[0]);
    e.finish(cmd);
    cmd = begin_commands();
    const rv::blas_refit_input refits[] = {{&obj, other.surfaces}, {&fixed, other.surfaces}, {&obj, mesh.surfaces},
                                           {nullptr, {}}, {&obj, mesh.surfaces}};
    // Appended after a result the vector already holds, which is left as it was; the indices below are shifted by one.
    std::vector<rtas::result<rv::blas_refit_outcome>> appended;
    appended.emplace_back(rtas::make_error(errc::invalid_argument, "held"));
    e.builder.record_refits(cmd, refits, e.frame, e.ring, appended);
    e.finish(cmd);
    REQUIRE(appended.size() == 6);
    CHECK(appended[0].error().message == "held");
    const std::span out(appended.data() + 1, 5);
    // The same BLAS twice in one build call is invalid usage (VUID-...-dstAccelerationStructure-03698): refused.
    CHECK(out[4].code() == errc::invalid_argument);
    CHECK(out[4].error().message.find("twice") != std::string::npos);
    CHECK(out[0].code() == errc::update_not_allowed);
    CHECK(out[1].code() == errc::update_not_allowed);
    CHECK(out[1].error().message.find("allow_update") != std::string::npos);
    REQUIRE(out[2]);
    CHECK(*out[2] == rv::blas_refit_outcome::updated);
    CHECK(out[3].code() == errc::invalid_argument);

    e.builder.retire(obj, e.frame, e.ring);
    e.builder.retire(fixed, e.frame, e.ring);
    e.ring.flush();
    destroy(mesh);
    destroy(other);
}

TEST_CASE("refit of a compacted BLAS: rebuilt full-size, never updated; a refit drops a pending compaction") {
    env e(gpu().d, {.max_compactions_per_frame = 4});
    auto surfaces = std::vector<surface_data>{quad_grid(-1, -1, 1, 1, 0, 6, index_type::u32)};
    auto mesh = upload_mesh(surfaces);
    const rv::blas_build_input in{.surfaces = mesh.surfaces, .allow_compaction = true, .allow_update = true};
    VkCommandBuffer cmd = begin_commands();
    auto res = e.builder.record_builds(cmd, std::span(&in, 1), e.frame, e.ring);
    rv::blas_object obj = built(res[0]);
    e.finish(cmd);
    // Compacted for real where the driver saves bytes; lavapipe's compaction saves nothing, so there the object is
    // made to say what a compacted one says: its structure is 4 KiB smaller than a full build needs. (Its structure
    // still holds a whole build, so an update would do no harm on lavapipe: the outcome is what is checked.)
    rv::blas_object* ptr = &obj;
    cmd = begin_commands();
    const auto rep = e.builder.record_compactions(cmd, std::span(&ptr, 1), e.frame, e.frame - 1, e.ring);
    e.finish(cmd);
    REQUIRE(rep.recorded + rep.skipped == 1); // the query is read and released either way
    REQUIRE(obj.compaction_query == -1);
    if (rep.skipped) { // lavapipe: nothing saved
        obj.build_size = obj.size + 4096;
        obj.compacted = true;
    }
    REQUIRE(obj.size < obj.build_size);
    const VkAccelerationStructureKHR compacted = obj.handle;

    const auto rays = ray_grid(-1.1173f, -1.1291f, 1.1237f, 1.0917f, 37, 31);
    tracer tr;
    auto refit_and_trace = [&](float z) {
        for (auto& p : surfaces[0].positions) p.z = z + 0.1f * p.x;
        rewrite_positions(mesh, surfaces);
        cmd = begin_commands();
        const rv::blas_refit_input r{&obj, mesh.surfaces};
        auto out = e.builder.record_refits(cmd, std::span(&r, 1), e.frame, e.ring);
        REQUIRE(out.size() == 1);
        REQUIRE(out[0]);
        std::vector<tlas_instance> inst{at(obj.address, 0, 0, 0, 7)};
        traced_tlas tlas = record_tlas(cmd, inst);
        e.finish(cmd);
        int hits = 0;
        CHECK(compare_hits(tr.trace(tlas.handle, rays), rays, world_of({reference_triangles(surfaces)}, inst), true,
                           &hits) == 0);
        CHECK(hits > 500);
        destroy(tlas);
        return *out[0];
    };
    // An update would write accelerationStructureSize bytes into the smaller compacted structure (03675): the first
    // refit rebuilds into a new full-size structure, and the compacted one is retired.
    CHECK(refit_and_trace(0.5f) == rv::blas_refit_outcome::rebuilt);
    CHECK(obj.handle != compacted);
    CHECK_FALSE(obj.compacted);
    CHECK(obj.size == obj.build_size);
    CHECK(obj.update_count == 0);
    // Full size again: the next refit updates in place.
    const VkAccelerationStructureKHR full = obj.handle;
    CHECK(refit_and_trace(0.75f) == rv::blas_refit_outcome::updated);
    CHECK(obj.handle == full);
    CHECK(obj.update_count == 1);

    // A refit before the compacted size was read: the query measured the old build, so the compaction is dropped
    // and its slot is free again; record_compactions then has nothing to do for the object.
    cmd = begin_commands();
    auto res2 = e.builder.record_builds(cmd, std::span(&in, 1), e.frame, e.ring);
    rv::blas_object fresh = built(res2[0]);
    e.finish(cmd);
    REQUIRE(fresh.compaction_query >= 0);
    const std::uint32_t in_use = e.builder.stats().compaction_queries_in_use;
    cmd = begin_commands();
    const rv::blas_refit_input r2{&fresh, mesh.surfaces};
    auto out2 = e.builder.record_refits(cmd, std::span(&r2, 1), e.frame, e.ring);
    REQUIRE(out2[0]);
    CHECK(*out2[0] == rv::blas_refit_outcome::updated);
    CHECK(fresh.compaction_query == -1);
    CHECK(e.builder.stats().compaction_queries_in_use == in_use - 1);
    rv::blas_object* p2 = &fresh;
    auto rep2 = e.builder.record_compactions(cmd, std::span(&p2, 1), e.frame, e.frame - 1, e.ring);
    CHECK(rep2.recorded + rep2.skipped + rep2.not_ready + rep2.deferred + rep2.failed == 0);
    e.finish(cmd);
    CHECK_FALSE(fresh.compacted);

    e.builder.retire(obj, e.frame, e.ring);
    e.builder.retire(fresh, e.frame, e.ring);
    e.ring.flush();
    destroy(mesh);
}

namespace {
// Fault injection for the device's limits: maxPrimitiveCount lowered, and the AS vertex-buffer bit taken away from
// every format but the mandatory ones (as a device with only the mandatory list would answer).
PFN_vkGetPhysicalDeviceFormatProperties real_format_properties = nullptr;
std::uint32_t lowered_max_primitives = 0;
int format_queries = 0;
VKAPI_ATTR void VKAPI_CALL formats_mandatory_only(VkPhysicalDevice pd, VkFormat f, VkFormatProperties* p) {
    ++format_queries;
    real_format_properties(pd, f, p);
    p->bufferFeatures &= ~VkFormatFeatureFlags(VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR);
}
} // namespace

TEST_CASE("surface limits come from the device: maxPrimitiveCount and queried vertex formats") {
    const rtas::vk::dispatch& real = gpu().d;
    // The real device: every known format agrees with vkGetPhysicalDeviceFormatProperties, mandatory ones always on.
    const rtas::surface_limits lim = rv::query_surface_limits(real);
    CHECK(lim.max_primitive_count == gpu().features.as_properties.maxPrimitiveCount);
    CHECK(lim.max_geometry_count == gpu().features.as_properties.maxGeometryCount);
    for (const auto& f : rtas::vertex_formats) {
        VkFormatProperties fp{};
        real.GetPhysicalDeviceFormatProperties(real.physical_device, f.format, &fp);
        const bool bit = (fp.bufferFeatures & VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR) != 0;
        CAPTURE(f.format);
        if (f.mandatory) CHECK(bit); // the spec's mandatory table, checked against a real driver
        CHECK(lim.supports(f.format) == (f.mandatory || bit));
    }
    CHECK_FALSE(lim.supports(VK_FORMAT_R8_UNORM));

    // A device with only the mandatory formats and a small maxPrimitiveCount: the builder rejects what it lacks.
    rtas::vk::dispatch d = with_as_properties(real, [](VkPhysicalDeviceAccelerationStructurePropertiesKHR& p) {
        p.maxPrimitiveCount = lowered_max_primitives;
    });
    real_format_properties = d.GetPhysicalDeviceFormatProperties;
    d.GetPhysicalDeviceFormatProperties = formats_mandatory_only;
    lowered_max_primitives = 10;
    format_queries = 0;
    env e(d);
    CHECK(format_queries == 10); // every non-mandatory format of the table, once, at create()
    CHECK(e.builder.validator().limits().max_primitive_count == 10);
    std::vector<surface_data> grid{quad_grid(-1, -1, 0, 0, 0, 2, index_type::u32)}; // 8 triangles
    auto m = upload_mesh(grid, 16);
    rtas::surface_desc four = m.surfaces[0];
    four.vertex_format = VK_FORMAT_R32G32B32A32_SFLOAT; // not mandatory: needs the device's word
    auto r = e.builder.validate({std::span(&four, 1)}, 0);
    CHECK(r.code() == errc::unsupported);
    CHECK(r.error().message.find("ACCELERATION_STRUCTURE_VERTEX_BUFFER") != std::string::npos);
    const rtas::surface_desc two[] = {m.surfaces[0], m.surfaces[0]}; // 16 triangles over 10
    auto over = e.builder.validate({two}, 0);
    CHECK(over.code() == errc::capacity_exceeded);
    CHECK(over.error().message.find("maxPrimitiveCount 10") != std::string::npos);
    CHECK(e.builder.validate({std::span(two, 1)}, 0)); // 8 triangles fit
    destroy(m);
}

TEST_CASE("a move takes the whole builder: query pool, slots, scratch and counters; the source is left empty") {
    env e(gpu().d, {.compaction_query_capacity = 4, .min_compaction_saving = 0});
    std::vector<surface_data> mesh{quad_grid(0, 0, 1, 1, 0.f, 6, index_type::u32)};
    uploaded_mesh up = upload_mesh(mesh, 32, 8);
    const rv::blas_build_input input{.surfaces = up.surfaces, .allow_compaction = true};

    VkCommandBuffer cmd = begin_commands();
    auto res = e.builder.record_builds(cmd, std::span(&input, 1), e.frame, e.ring);
    rv::blas_object obj = built(res[0]);
    e.finish(cmd);
    const VkQueryPool pool = e.builder.query_pool();
    const VkBuffer scratch = e.builder.scratch().buffer;
    REQUIRE(pool != VK_NULL_HANDLE);
    REQUIRE(scratch != VK_NULL_HANDLE);

    rv::blas_builder moved(std::move(e.builder));
    CHECK(moved.query_pool() == pool);
    CHECK(moved.scratch().buffer == scratch);
    CHECK(moved.stats().builds == 1);
    CHECK(moved.stats().compaction_queries_in_use == 1);
    CHECK(e.builder.query_pool() == VK_NULL_HANDLE); // NOLINT(bugprone-use-after-move): the moved-from state is specified
    CHECK(!e.builder.scratch());
    CHECK(e.builder.stats().builds == 0);
    CHECK(e.builder.stats().compaction_queries_in_use == 0);

    // The moved-to builder goes on with the same slots: the pending query is read and the copy recorded.
    rv::blas_object* ptr = &obj;
    cmd = begin_commands();
    auto rep = moved.record_compactions(cmd, std::span(&ptr, 1), e.frame, e.frame - 1, e.ring);
    CHECK(rep.recorded == 1);
    e.finish(cmd);
    CHECK(moved.stats().compaction_queries_in_use == 0);
    CHECK(moved.stats().compactions == 1);

    // Move assignment back: the target's old (empty) state goes, the whole state comes along.
    e.builder = std::move(moved);
    CHECK(e.builder.query_pool() == pool);
    CHECK(e.builder.stats().compactions == 1);
    CHECK(moved.query_pool() == VK_NULL_HANDLE); // NOLINT(bugprone-use-after-move)
    e.builder.retire(obj, e.frame, e.ring);
    e.ring.flush();
    destroy(up);
}
