// rtas::vk::manager end to end on lavapipe, with an engine shaped like the seed's (MeshAsset with GeoSurfaces, one
// RenderObject per surface, DrawContext::OpaqueSurfaces, glm transforms): meshes stream in under a per-frame
// budget while two frames are in flight, the TLAS comes from the draw context, and ray queries match the CPU.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp" // counting_dispatch, counts
#include "support/tlas_test_util.hpp" // simple_allocator (fault injection)
#include "support/scenario.hpp"       // scn::frame_loop

#include <rtas/glm.hpp>
#include <rtas/vulkan/manager.hpp>
#include <rtas/vulkan/stats_string.hpp>

#include <glm/gtc/matrix_transform.hpp>

#include <cmath>
#include <cstring>
#include <cctype>
#include <limits>
#include <map>
#include <string>
#include <memory>
#include <type_traits>
#include <vector>

using namespace rtas_test;

// ---- the engine's own types ---------------------------------------------------------------------------------
namespace engine {
struct GeoSurface {
    std::uint32_t startIndex = 0;
    std::uint32_t count = 0; // indices
    bool alphaTested = false;
};
struct MeshAsset {
    std::uint64_t id = 0;
    std::vector<GeoSurface> surfaces;
    buffer* vertexBuffer = nullptr; // 64-byte vertices, position at offset 0 (the seed's layout)
    buffer* indexBuffer = nullptr;  // u32
    std::uint32_t vertexCount = 0;
    bool deformable = false;
};
struct RenderObject {
    std::uint32_t indexCount = 0;
    std::uint32_t firstIndex = 0;
    MeshAsset* sourceMesh = nullptr;
    glm::mat4 transform{1.0f};
    std::uint32_t objectId = 0;
};
struct DrawContext {
    std::vector<RenderObject> OpaqueSurfaces;
};
} // namespace engine

template <>
struct rtas::mesh_traits<engine::MeshAsset> {
    static std::uint64_t key(const engine::MeshAsset& m) { return m.id; }
    static std::size_t surface_count(const engine::MeshAsset& m) { return m.surfaces.size(); }
    static rtas::surface_desc surface(const engine::MeshAsset& m, std::size_t i) {
        const auto& s = m.surfaces[i];
        rtas::surface_desc d;
        d.vertex_address = m.vertexBuffer ? m.vertexBuffer->address : 0;
        d.vertex_stride = 64;
        d.max_vertex = m.vertexCount - 1;
        d.index_address = m.indexBuffer->address + std::uint64_t(s.startIndex) * 4;
        d.index = rtas::index_type::u32;
        d.triangle_count = s.count / 3;
        d.opaque = !s.alphaTested;
        return d;
    }
    static std::size_t buffer_count(const engine::MeshAsset&) { return 2; }
    static std::uint64_t buffer(const engine::MeshAsset& m, std::size_t i) {
        const rtas_test::buffer* b = i == 0 ? m.vertexBuffer : m.indexBuffer;
        return b ? reinterpret_cast<std::uint64_t>(b->handle) : 0;
    }
    static bool deformable(const engine::MeshAsset& m) { return m.deformable; }
};

template <>
struct rtas::draw_traits<engine::DrawContext> {
    static const std::vector<engine::RenderObject>& objects(const engine::DrawContext& dc) { return dc.OpaqueSurfaces; }
    static const engine::MeshAsset& mesh(const engine::RenderObject& o) { return *o.sourceMesh; }
    static const glm::mat4& transform(const engine::RenderObject& o) { return o.transform; }
    static std::uint32_t custom_index(const engine::RenderObject& o) { return o.objectId; }
};

namespace {

// ---- two frames in flight, test-side (the engine's job; rtas never submits or waits): the shared frame loop --
struct frame_loop : rtas_test::scn::frame_loop {
    static constexpr std::uint32_t in_flight = 2;
    frame_loop() : rtas_test::scn::frame_loop(in_flight) {}
};

// ---- a scene of seed-shaped meshes: three quads (surfaces) side by side per mesh ------------------------------
constexpr std::uint32_t surfaces_per_mesh = 3;

struct scene {
    std::vector<buffer> vertex_buffers, index_buffers;
    std::vector<std::unique_ptr<engine::MeshAsset>> meshes;
    std::vector<glm::mat4> placements;
    engine::DrawContext dc;

    // Vertices of mesh m's surface s, quad q corner k, in mesh space.
    static glm::vec3 corner(std::uint32_t s, std::uint32_t k, float z = 0.0f) {
        const float x0 = float(s) * 1.0f - 1.4f, y0 = -0.4f;
        const float xs[4] = {0, 0.8f, 0.8f, 0}, ys[4] = {0, 0, 0.8f, 0.8f};
        return {x0 + xs[k], y0 + ys[k], z};
    }

    // n meshes; meshes 2 and 3 share one vertex buffer and one index buffer (the removal-by-buffer case).
    explicit scene(std::uint32_t n, bool deformable_first = false) {
        for (std::uint32_t m = 0; m < n; ++m) {
            auto mesh = std::make_unique<engine::MeshAsset>();
            mesh->id = 1000 + m;
            mesh->deformable = deformable_first && m == 0;
            const bool shares = m == 3;
            if (!shares) {
                std::vector<std::uint8_t> vbytes(64 * 4 * surfaces_per_mesh * 2, 0xCD); // stride 64, two copies
                std::vector<std::uint32_t> idx;
                for (std::uint32_t s = 0; s < surfaces_per_mesh; ++s) {
                    for (std::uint32_t k = 0; k < 4; ++k) {
                        const glm::vec3 p = corner(s, k);
                        std::memcpy(&vbytes[(s * 4 + k) * 64], &p, sizeof(p));
                    }
                    for (std::uint32_t i : {0u, 1u, 2u, 0u, 2u, 3u}) idx.push_back(s * 4 + i);
                }
                vertex_buffers.push_back(make_buffer(vbytes.size(), geometry_usage));
                index_buffers.push_back(make_buffer(idx.size() * 4, geometry_usage));
                std::memcpy(vertex_buffers.back().mapped, vbytes.data(), vbytes.size());
                std::memcpy(index_buffers.back().mapped, idx.data(), idx.size() * 4);
            }
            meshes.push_back(std::move(mesh));
        }
        // Pointers into vertex_buffers are stable once all are made.
        std::size_t b = 0;
        for (std::uint32_t m = 0; m < n; ++m) {
            auto& mesh = *meshes[m];
            const std::size_t use = m == 3 ? b - 1 : b++;
            mesh.vertexBuffer = &vertex_buffers[use];
            mesh.indexBuffer = &index_buffers[use];
            mesh.vertexCount = 4 * surfaces_per_mesh;
            for (std::uint32_t s = 0; s < surfaces_per_mesh; ++s) mesh.surfaces.push_back({s * 6, 6, false});
            const float x = float(m % 4) * 3.5f - 5.25f, y = float(m / 4) * 2.0f - 2.0f;
            placements.push_back(glm::translate(glm::mat4(1.0f), glm::vec3(x, y, -0.05f * float(m))));
        }
        rebuild_draw_context();
    }
    // Moves mesh 0's vertices to height z in place (the GPU must be idle: an engine would double-buffer instead).
    void lift_first(float z) {
        auto& vb = *meshes[0]->vertexBuffer;
        for (std::uint32_t s = 0; s < surfaces_per_mesh; ++s)
            for (std::uint32_t k = 0; k < 4; ++k) {
                const glm::vec3 p = corner(s, k, z);
                std::memcpy(static_cast<char*>(vb.mapped) + (s * 4 + k) * 64, &p, sizeof(p));
            }
    }
    ~scene() {
        for (auto& v : vertex_buffers) destroy(v);
        for (auto& i : index_buffers) destroy(i);
    }

    // One render object per surface, as the seed emits them.
    void rebuild_draw_context(const std::vector<bool>* drawn = nullptr) {
        dc.OpaqueSurfaces.clear();
        for (std::uint32_t m = 0; m < meshes.size(); ++m) {
            if (drawn && !(*drawn)[m]) continue;
            for (std::uint32_t s = 0; s < surfaces_per_mesh; ++s)
                dc.OpaqueSurfaces.push_back({6, s * 6, meshes[m].get(), placements[m], 100 + m});
        }
    }

    // World-space triangles of the drawn meshes, for the CPU reference.
    std::vector<cpu_triangle> world(const std::vector<bool>& drawn, float z = 0.0f, std::uint32_t moved = UINT32_MAX) const {
        std::vector<cpu_triangle> out;
        for (std::uint32_t m = 0; m < meshes.size(); ++m) {
            if (!drawn[m]) continue;
            const auto t = rtas::to_transform3x4(placements[m]);
            for (std::uint32_t s = 0; s < surfaces_per_mesh; ++s) {
                const std::uint32_t tri[2][3] = {{0, 1, 2}, {0, 2, 3}};
                for (std::uint32_t p = 0; p < 2; ++p) {
                    vec3 v[3];
                    for (int k = 0; k < 3; ++k) {
                        const glm::vec3 c = corner(s, tri[p][k], m == moved ? z : 0.0f);
                        v[k] = transform_point(&t.m[0][0], {c.x, c.y, c.z});
                    }
                    out.push_back({v[0], v[1], v[2], std::int32_t(100 + m), -1, std::int32_t(p), std::int32_t(s), true});
                }
            }
        }
        return out;
    }
};

// One frame's rtas work recorded into cmd, as the README's loop does it: begin_frame, pump (no build error) and
// build_tlas from sc's draw context (it must succeed).
struct recorded_frame {
    rtas::vk::pump_report pumped;
    rtas::vk::tlas_report tlas;
};
recorded_frame record_frame(rtas::vk::manager& m, const frame_loop& loop, VkCommandBuffer cmd, const scene& sc) {
    REQUIRE(m.begin_frame(loop.frame(), loop.completed()));
    auto pumped = m.pump(cmd);
    CHECK_FALSE(pumped.first_error.has_value());
    auto t = m.build_tlas(cmd, sc.dc);
    REQUIRE_MESSAGE(t.has_value(), (t ? "" : t.error().message));
    return {std::move(pumped), *t};
}

// 64 x 24 rays straight down -z from z = 5 over the scene's [-7.5, 7.5] x [-3, 3].
std::vector<ray> ray_grid() { return rtas_test::ray_grid(-7.5f, -3.0f, 7.5f, 3.0f, 64, 24); }

// Compares GPU hits with the CPU reference (instance ids are not compared: the packer orders instances spatially).
int mismatches(const std::vector<hit>& got, const std::vector<ray>& rays, const std::vector<cpu_triangle>& world,
               int* hits_out = nullptr) {
    int bad = 0, hits = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const hit ref = cpu_trace(world, rays[i]);
        const hit& g = got[i];
        const bool same = g.committed == ref.committed &&
                          (!ref.committed || (std::fabs(g.t - ref.t) < 1e-4f && g.custom_index == ref.custom_index &&
                                              g.geometry_index == ref.geometry_index && g.primitive_id == ref.primitive_id));
        if (!same && ++bad <= 3)
            MESSAGE("ray " << i << ": gpu " << g.committed << " t=" << g.t << " ci=" << g.custom_index << " geom="
                           << g.geometry_index << " prim=" << g.primitive_id << " | cpu " << ref.committed << " t="
                           << ref.t << " ci=" << ref.custom_index << " geom=" << ref.geometry_index
                           << " prim=" << ref.primitive_id);
        hits += ref.committed ? 1 : 0;
    }
    if (hits_out) *hits_out = hits;
    return bad;
}

// A manager create-info whose budget is `builds` BLAS builds a frame, nothing else limited.
rtas::vk::manager_create_info builds_per_frame(std::uint32_t builds) {
    rtas::vk::manager_create_info info;
    info.budget = {.max_builds = builds, .max_triangles = 0, .max_bytes = 0};
    return info;
}

rtas::vk::manager make_manager(const rtas::vk::dispatch& d, rtas::vk::manager_create_info info = {}) {
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto m = rtas::vk::manager::create(d, info);
    REQUIRE_MESSAGE(m.has_value(), (m ? "" : m.error().message));
    return std::move(*m);
}

// A frame without rays: begin_frame, pump, build_tlas from the scene's draw context, submit.
template <class Manager>
void untraced_frame(Manager& mgr, const scene& sc, frame_loop& loop) {
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    (void)mgr.pump(cmd);
    REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
    loop.submit();
}

// The frame most tests run, engine side: begin_frame, pump, build_tlas from the scene's draw context, the ray grid
// traced with this frame's tracer (one per frame in flight: a tracer's set is in use while pending), submit.
struct traced_frames {
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    std::vector<ray> rays = ray_grid();

    template <class Manager>
    rtas::vk::tlas_report frame(Manager& mgr, const scene& sc, bool trace = true) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK_FALSE(mgr.pump(cmd).first_error.has_value());
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE_MESSAGE(t.has_value(), (t ? "" : t.error().message));
        if (trace) last_tracer().record(cmd, mgr.tlas(), rays);
        loop.submit();
        return *t;
    }
    tracer& last_tracer() { return tracers[loop.frame() % frame_loop::in_flight]; }
    // Waits for every frame, then compares the last frame's hits with the CPU reference.
    int mismatches_now(const std::vector<cpu_triangle>& world) {
        loop.wait_all();
        return mismatches(last_tracer().results(), rays, world);
    }
};

} // namespace

TEST_CASE("meshes stream in under the per-frame budget; the TLAS from the draw context traces like the CPU") {
    scene sc(8);
    const auto info = builds_per_frame(2); // two meshes a frame
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight]; // one per frame in flight: a tracer's set is in use while pending
    const auto rays = ray_grid();
    std::vector<bool> all(sc.meshes.size(), true);

    for (int f = 0; f < 8; ++f) {
        VkCommandBuffer cmd = loop.begin();
        const auto [pumped, tlas] = record_frame(mgr, loop, cmd, sc);
        // Frame 1 requests everything (all not ready); each later frame builds two more, ready the frame after.
        const std::size_t ready = std::min<std::size_t>(2u * std::size_t(f), sc.meshes.size());
        CHECK(pumped.built == (f == 0 ? 0u : (2u * std::size_t(f) <= sc.meshes.size() ? 2u : 0u)));
        CHECK(tlas.pack.written == ready);                        // one instance per mesh placement (defect 8)
        CHECK(tlas.pack.coalesced == ready * (surfaces_per_mesh - 1));
        CHECK(tlas.pack.skipped_not_ready == (sc.meshes.size() - ready) * surfaces_per_mesh);
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays); // same command buffer: only the manager's barrier orders the build
        loop.submit();
        if (f == 7) {
            loop.wait_all();
            int hits = 0;
            CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all), &hits) == 0);
            CHECK(hits > 300);
        }
    }
    CHECK(mgr.stats().blas_built == sc.meshes.size());
    loop.wait_all();
}

TEST_CASE("a manager moved mid-run keeps building and tracing: its parts' pointers survive the move") {
    static_assert(std::is_nothrow_move_constructible_v<rtas::vk::manager>);
    static_assert(std::is_move_assignable_v<rtas::vk::manager>);
    scene sc(8);
    const auto info = builds_per_frame(2); // two meshes a frame: frames 2..5 build
    auto first = make_manager(gpu().d, info);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    const auto rays = ray_grid();
    std::vector<bool> all(sc.meshes.size(), true);
    auto run = [&](rtas::vk::manager& m, bool trace) {
        VkCommandBuffer cmd = loop.begin();
        const rtas::vk::tlas_report t = record_frame(m, loop, cmd, sc).tlas;
        if (trace) tracers[loop.frame() % frame_loop::in_flight].record(cmd, m.tlas(), rays);
        loop.submit();
        return t;
    };
    for (int f = 0; f < 3; ++f) (void)run(first, false); // frames 1..3: builds queued and in flight
    const std::uint64_t built_before = first.stats().blas_built;
    CHECK(built_before == 4);

    // Move-construct mid-run, with frames in flight and builds queued: the queue, cache, ring and builders go along.
    rtas::vk::manager second = std::move(first);
    CHECK(first.is_shut_down());
    CHECK(first.tlas() == VK_NULL_HANDLE);
    CHECK(first.begin_frame(loop.frame() + 1, loop.completed()).code() == rtas::errc::out_of_order);
    // Every call on the moved-from manager answers, none dereferences its (gone) state (the asan preset checks).
    CHECK(first.pump(VK_NULL_HANDLE).first_error->code == rtas::errc::out_of_order);
    CHECK(first.pump_async(VK_NULL_HANDLE, VK_NULL_HANDLE).first_error->code == rtas::errc::out_of_order);
    CHECK(first.failed_meshes().empty());
    CHECK(first.pending().settled());
    CHECK_FALSE(first.problems().any());
    CHECK(first.abandon_frame().code() == rtas::errc::out_of_order);
    CHECK(first.frame() == 0);
    CHECK_FALSE(second.is_shut_down());
    CHECK(second.frame() == loop.frame());
    CHECK(second.stats().blas_built == built_before);
    (void)run(second, false);

    // Move-assign into a manager that never recorded anything (shut down first), and trace what it builds.
    auto third = make_manager(gpu().d, info);
    third = std::move(second);
    CHECK(second.is_shut_down());
    rtas::vk::tlas_report last{};
    for (int f = 0; f < 4; ++f) last = run(third, true);
    CHECK(third.stats().blas_built == sc.meshes.size());
    CHECK(last.pack.written == sc.meshes.size());
    loop.wait_all();
    int hits = 0;
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all), &hits) == 0);
    CHECK(hits > 300);
    // A shut-down source can be shut down again and destroyed; the moved-to one still owns everything.
    first.shutdown();
    CHECK(third.tlas() != VK_NULL_HANDLE);
}

namespace {
// A tiny reader for stats_string's JSON: nested objects of unsigned integers, booleans (true: 1, false: 0) and
// names (strings without escapes), flattened to "section.key". Returns false on anything else, so malformed output fails the test.
struct flat_json {
    const std::string& text;
    std::size_t at = 0;
    std::map<std::string, std::uint64_t> values;
    std::map<std::string, std::string> names;

    void blank() {
        while (at < text.size() && std::isspace(static_cast<unsigned char>(text[at]))) ++at;
    }
    bool eat(char c) {
        blank();
        if (at < text.size() && text[at] == c) {
            ++at;
            return true;
        }
        return false;
    }
    bool key(std::string& out) {
        if (!eat('"')) return false;
        const std::size_t end = text.find('"', at);
        if (end == std::string::npos) return false;
        out = text.substr(at, end - at);
        at = end + 1;
        return eat(':');
    }
    bool object(const std::string& prefix) {
        if (!eat('{')) return false;
        if (eat('}')) return true;
        do {
            std::string k;
            if (!key(k)) return false;
            const std::string name = prefix.empty() ? k : prefix + "." + k;
            blank();
            if (at < text.size() && text[at] == '{') {
                if (!object(name)) return false;
            } else if (text[at] == '"') { // a fixed ASCII name
                const std::size_t end = text.find('"', at + 1);
                if (end == std::string::npos) return false;
                names[name] = text.substr(at + 1, end - at - 1);
                at = end + 1;
            } else if (text.compare(at, 4, "true") == 0) {
                values[name] = 1;
                at += 4;
            } else if (text.compare(at, 5, "false") == 0) {
                values[name] = 0;
                at += 5;
            } else {
                if (at >= text.size() || !std::isdigit(static_cast<unsigned char>(text[at]))) return false;
                std::uint64_t v = 0;
                while (at < text.size() && std::isdigit(static_cast<unsigned char>(text[at]))) v = v * 10 + std::uint64_t(text[at++] - '0');
                values[name] = v;
            }
        } while (eat(','));
        return eat('}');
    }
    bool parse() {
        if (!object("")) return false;
        blank();
        return at == text.size();
    }
};
} // namespace

TEST_CASE("stats_string: the manager's whole state as JSON and text, with the manager's own numbers") {
    scene sc(6);
    const auto info = builds_per_frame(4);
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    for (int f = 0; f < 6; ++f) untraced_frame(mgr, sc, loop);
    CHECK(rtas::vk::stats_string(mgr).find("retained:") == std::string::npos); // no retained path yet
    // Two retained frames: four instances added (a build), then one removed and one moved (an update).
    std::vector<rtas::instance_handle> hs;
    for (int f = 0; f < 2; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        if (f == 0) {
            for (std::size_t i = 0; i < 4; ++i)
                hs.push_back(*mgr.instances().add(*sc.meshes[i], rtas::to_transform3x4(sc.placements[i])));
        } else {
            REQUIRE(mgr.instances().remove(hs[0]));
            REQUIRE(mgr.instances().set_transform(hs[1], rtas::to_transform3x4(glm::translate(sc.placements[1], glm::vec3(0, 0, 0.01f)))));
        }
        (void)mgr.pump(cmd);
        REQUIRE(mgr.build_tlas_retained(cmd).has_value());
        loop.submit();
    }
    const std::string json = rtas::vk::stats_string(mgr, rtas::vk::stats_format::json);
    flat_json j{json};
    REQUIRE_MESSAGE(j.parse(), json);
    const auto& v = j.values;
    auto at = [&](const char* k) -> std::uint64_t {
        const auto it = v.find(k);
        CHECK_MESSAGE(it != v.end(), "missing key " << k);
        return it == v.end() ? ~std::uint64_t{0} : it->second;
    };
    CHECK(at("frame") == mgr.frame());
    CHECK(at("completed_frame") == mgr.completed_frame());
    CHECK(at("shut_down") == 0);
    CHECK(at("manager.frames") == mgr.stats().frames);
    CHECK(at("manager.blas_built") == sc.meshes.size());
    CHECK(at("manager.tlas_builds") + at("manager.tlas_updates") == 8);
    CHECK(at("manager.tlas_updates") == mgr.stats().tlas_updates);
    CHECK(at("cache.entries") == mgr.cache().size());
    CHECK(at("cache.resident_bytes") == mgr.cache().resident_bytes());
    std::uint64_t by_state = 0; // cache.<state> for every state: they add up to the entries
    for (const auto& [k, n] : v)
        if (k.rfind("cache.", 0) == 0 && k != "cache.entries" && k != "cache.resident_bytes") by_state += n;
    CHECK(by_state == sc.meshes.size());
    CHECK(at("cache.queued") == 0);
    CHECK(at("cache.failed") == 0);
    CHECK(at("queue.jobs") == mgr.queue().size());
    CHECK(at("deletes.pending") == mgr.deletes().size());
    CHECK(at("memory.device_memory_allocations") == mgr.memory().stats().device_memory_allocations);
    CHECK(at("memory.bytes_in_use") == mgr.memory().stats().bytes_in_use);
    CHECK(at("memory.bytes_in_use") > 0);
    CHECK(at("blas_builder.builds") == mgr.blas_builder().stats().builds);
    CHECK(at("tlas_builder.builds") == mgr.tlas_builder().stats().builds);
    CHECK(at("tlas_builder.instance_capacity") == mgr.tlas_builder().stats().instance_capacity);

    // The retained path: its TLAS's counters and the set's state, with the last frame's decision.
    const auto* rt = mgr.retained_tlas();
    REQUIRE(rt != nullptr);
    CHECK(at("retained.frames") == 2);
    CHECK(at("retained.builds") == rt->stats().builds);
    CHECK(at("retained.updates") == 1);
    CHECK(at("retained.bytes_uploaded") == rt->stats().bytes_uploaded);
    CHECK(at("retained.instances") == 3);
    CHECK(at("retained.slots") == 4);
    CHECK(at("retained.holes") == 1);
    CHECK(at("retained.dead_holes") == 1);
    CHECK(at("retained.dirty_records") == 0);
    CHECK(j.names["retained.last_decision"] == "update");
    CHECK(j.names["retained.last_reason"] == "changed");
    CHECK(at("retained.last_records") == 2); // the removed instance's hole and the moved one
    CHECK(at("retained.last_bytes") == 128);
    CHECK(at("retained.last_regions") == rt->instances().last_plan().ranges.size());

    const std::string text = rtas::vk::stats_string(mgr);
    CHECK(text.find("  last_decision: update\n") != std::string::npos);
    CHECK(text.find("cache:\n  entries: " + std::to_string(mgr.cache().size()) + "\n") != std::string::npos);
    CHECK(text.find("tlas_builder:\n  builds: " + std::to_string(mgr.tlas_builder().stats().builds) + "\n") !=
          std::string::npos);

    loop.wait_all();
    mgr.shutdown();
    const std::string after = rtas::vk::stats_string(mgr, rtas::vk::stats_format::json);
    flat_json k{after};
    REQUIRE_MESSAGE(k.parse(), after);
    CHECK(k.values.at("shut_down") == 1);
    CHECK(k.values.count("cache.entries") == 1);
    CHECK(k.values.count("tlas_builder.builds") == 0); // destroyed by shutdown
}

TEST_CASE("removal by mesh and by buffer waits for every frame in flight, and the TLAS drops the meshes") {
    scene sc(6);
    auto mgr = make_manager(gpu().d);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight]; // one per frame in flight: a tracer's set is in use while pending
    const auto rays = ray_grid();
    std::vector<bool> drawn(sc.meshes.size(), true);
    auto frame = [&](bool trace) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        (void)mgr.pump(cmd);
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        if (trace) tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    };
    for (int f = 0; f < 4; ++f) frame(false); // everything built and compacted-or-not by now
    const auto destroyed_before = mgr.stats().objects_destroyed;

    // Remove mesh 0 while the frame that just referenced it may still run; stop drawing it.
    const std::uint64_t removed_at = loop.frame() + 1;
    drawn[0] = false;
    sc.rebuild_draw_context(&drawn);
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    CHECK(mgr.remove(*sc.meshes[0]));
    CHECK_FALSE(mgr.remove(*sc.meshes[0])); // already gone
    CHECK(mgr.cache().find(sc.meshes[0]->id).valid() == false);
    (void)mgr.pump(cmd);
    REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
    loop.submit();
    // Nothing destroyed until frame `removed_at` completes: two more frames with two in flight.
    frame(false);
    CHECK(loop.completed() < removed_at);
    CHECK(mgr.stats().objects_destroyed == destroyed_before);
    frame(false);
    frame(false);
    CHECK(loop.completed() >= removed_at);
    CHECK(mgr.stats().objects_destroyed > destroyed_before);

    // Meshes 2 and 3 share buffers: removing by that vertex buffer takes both, never touching the mesh objects.
    drawn[2] = drawn[3] = false;
    sc.rebuild_draw_context(&drawn);
    cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    CHECK(mgr.remove_by_buffer(sc.meshes[2]->vertexBuffer->handle) == 2);
    CHECK(mgr.remove_by_buffer(sc.meshes[2]->vertexBuffer->handle) == 0);
    (void)mgr.pump(cmd);
    auto t = mgr.build_tlas(cmd, sc.dc);
    REQUIRE(t.has_value());
    CHECK(t->pack.written == 3);
    tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
    loop.submit();
    loop.wait_all();
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(drawn)) == 0);
}

TEST_CASE("100 frames: the library never submits or waits, and steady-state frames create nothing") {
    scene sc(6);
    // Every call through this table is the library's: the test's own submits and waits go through volk.
    const rtas::vk::dispatch& table = counting_dispatch();
    auto& calls = counts();
    calls.reset();
    rtas::vk::manager_create_info info;
    info.blas.min_compaction_saving = 0; // lavapipe's compaction saves nothing: copy anyway, to exercise it
    auto mgr = make_manager(table, info);
    frame_loop loop;
    auto creations = [&] {
        return calls[vk_fn::AllocateMemory] + calls[vk_fn::CreateBuffer] + calls[vk_fn::CreateAccelerationStructureKHR] +
               calls[vk_fn::CreateQueryPool];
    };
    int at_20 = 0;
    for (int f = 0; f < 100; ++f) {
        if (f == 20) at_20 = creations();
        untraced_frame(mgr, sc, loop);
    }
    loop.wait_all();
    CHECK(creations() == at_20); // frames 20..100: no allocation, no buffer, no AS, no query pool
    CHECK(calls.allocate_memory > 0); // it did allocate while streaming in
    CHECK(mgr.stats().blas_compacted == sc.meshes.size());
    CHECK(mgr.stats().tlas_updates > 50); // a static scene refits the TLAS, with a rebuild every few frames
    MESSAGE("device allocations: " << calls.allocate_memory << ", AS created: " << calls.create_acceleration_structure
                                   << ", TLAS builds " << mgr.stats().tlas_builds << " / updates "
                                   << mgr.stats().tlas_updates);
}

TEST_CASE("compacted BLAS trace correctly after the originals were destroyed") {
    scene sc(4);
    rtas::vk::manager_create_info info;
    info.blas.min_compaction_saving = 0;
    auto mgr = make_manager(gpu().d, info);
    traced_frames tf;
    const std::vector<bool> all(sc.meshes.size(), true);
    for (int f = 0; f < 8; ++f) tf.frame(mgr, sc);
    CHECK(tf.mismatches_now(sc.world(all)) == 0);
    for (auto& m : sc.meshes) {
        const auto* e = mgr.cache().get(mgr.cache().find(m->id));
        REQUIRE(e != nullptr);
        CHECK(e->state == rtas::blas_state::compacted);
    }
    CHECK(mgr.stats().objects_destroyed >= sc.meshes.size()); // the originals
}

TEST_CASE("mark_deformed checks the new surfaces at the call: bad geometry and changed topology are refused") {
    scene sc(1, /*deformable_first=*/true);
    auto mgr = make_manager(gpu().d);
    frame_loop loop;
    for (int f = 0; f < 3; ++f) untraced_frame(mgr, sc, loop); // requested, built, ready
    loop.wait_all();
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    const engine::MeshAsset& good = *sc.meshes[0];
    REQUIRE(rtas::is_ready(mgr.cache().get(mgr.cache().find(good.id))->state));

    engine::MeshAsset no_vertices = good; // vertex address 0: the validator's rule, at the call
    rtas_test::buffer null_buffer{};
    no_vertices.vertexBuffer = &null_buffer;
    auto bad = mgr.mark_deformed(no_vertices);
    CHECK(bad.code() == rtas::errc::invalid_argument);
    CHECK(bad.error().message.find("mesh 1000") != std::string::npos);

    engine::MeshAsset fewer = good; // one surface lost two triangles: a refit cannot follow
    fewer.surfaces[1].count = 0;
    fewer.surfaces.pop_back();
    auto changed = mgr.mark_deformed(fewer);
    CHECK(changed.code() == rtas::errc::update_not_allowed);
    CHECK(changed.error().message.find("topology") != std::string::npos);

    CHECK(mgr.mark_deformed(good).has_value()); // the same topology, new vertices: accepted
    auto p = mgr.pump(cmd);
    CHECK(p.refit == 1); // only the accepted one
    CHECK_FALSE(p.first_error.has_value());
    REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
    loop.submit();
    loop.wait_all();
}

TEST_CASE("a deformable mesh is refit after its vertices moved") {
    scene sc(3, /*deformable_first=*/true);
    auto mgr = make_manager(gpu().d);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight]; // one per frame in flight: a tracer's set is in use while pending
    const auto rays = ray_grid();
    const std::vector<bool> all(sc.meshes.size(), true);
    auto frame = [&](bool deform) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        if (deform) CHECK(mgr.mark_deformed(*sc.meshes[0]).has_value());
        auto p = mgr.pump(cmd);
        if (deform) CHECK(p.refit == 1);
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    };
    for (int f = 0; f < 3; ++f) frame(false);
    loop.wait_all();
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);

    // Move mesh 0's vertices towards the rays (the GPU is idle).
    const float lift = 1.5f;
    sc.lift_first(lift);
    frame(true);
    loop.wait_all();
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all, lift, 0)) == 0);
    CHECK(mgr.stats().blas_refit == 1);

    // Marked twice in one frame (say, once per skinned instance): refit once, with the newest vertices — one build
    // call may not write one BLAS twice.
    sc.lift_first(2.0f * lift);
    {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK(mgr.mark_deformed(*sc.meshes[0]).has_value());
        CHECK(mgr.mark_deformed(*sc.meshes[0]).has_value());
        auto p = mgr.pump(cmd);
        CHECK(p.refit == 1);
        CHECK_FALSE(p.first_error.has_value());
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all, 2.0f * lift, 0)) == 0);
    CHECK(mgr.stats().blas_refit == 2);

    // A mesh that is not deformable cannot be refit.
    auto r = mgr.mark_deformed(*sc.meshes[1]);
    CHECK(r.code() == rtas::errc::update_not_allowed);

    // remove_key needs no mesh object at all.
    CHECK(mgr.remove_key(sc.meshes[1]->id));
    CHECK_FALSE(mgr.remove_key(sc.meshes[1]->id));
    CHECK_FALSE(mgr.cache().find(sc.meshes[1]->id).valid());
}

TEST_CASE("a mesh with bad geometry gets an error and leaves the cache and the other meshes intact") {
    scene sc(3);
    auto mgr = make_manager(gpu().d);
    frame_loop loop;
    engine::MeshAsset bad = *sc.meshes[0];
    bad.id = 7777;
    bad.vertexBuffer = nullptr; // null vertex address
    sc.dc.OpaqueSurfaces.push_back({6, 0, &bad, glm::mat4(1.0f), 99});
    // A good mesh placed with a NaN transform, and one with a custom index beyond 24 bits: skipped and counted.
    glm::mat4 nan_transform(1.0f);
    nan_transform[3][0] = std::numeric_limits<float>::quiet_NaN();
    sc.dc.OpaqueSurfaces.push_back({6, 0, sc.meshes[1].get(), nan_transform, 98});
    sc.dc.OpaqueSurfaces.push_back({6, 0, sc.meshes[2].get(), glm::mat4(1.0f), 1u << 24});
    tracer tracers[frame_loop::in_flight]; // one per frame in flight: a tracer's set is in use while pending
    const auto rays = ray_grid();
    for (int f = 0; f < 4; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        auto direct = mgr.request(bad);
        CHECK(direct.code() == rtas::errc::invalid_argument);
        CHECK(direct.error().message.find("vertex address") != std::string::npos);
        (void)mgr.pump(cmd);
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        CHECK(t->bad_meshes == 1);
        REQUIRE(t->first_error.has_value());
        CHECK(t->first_error->code == rtas::errc::invalid_argument);
        CHECK(t->pack.rejected == 2u); // checked before the lookup: never requested, never packed
        REQUIRE(t->first_rejection.has_value());
        CHECK(t->first_rejection->code == rtas::errc::non_finite_transform);
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    CHECK_FALSE(mgr.cache().find(7777).valid());
    CHECK(mgr.stats().blas_built == 3);
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(std::vector<bool>(3, true))) == 0);
}

TEST_CASE("LRU under a byte budget evicts idle BLAS through the ring, never one a frame in flight uses") {
    scene sc(6);
    using lru_manager = rtas::vk::basic_manager<rtas::lru_policy>;
    rtas::vk::manager_create_info info;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    info.compaction = false;
    auto created = lru_manager::create(gpu().d, info, nullptr, rtas::lru_policy{.byte_budget = 1, .min_idle_frames = 3});
    REQUIRE(created.has_value());
    auto& mgr = *created;
    traced_frames tf;
    std::vector<bool> drawn(sc.meshes.size(), true);
    auto frame = [&] { return tf.frame(mgr, sc); };
    for (int f = 0; f < 3; ++f) frame();
    // Over budget from the start, but every BLAS is drawn every frame: pinned, nothing evicted.
    CHECK(mgr.stats().blas_evicted == 0);
    CHECK(mgr.stats().blas_built == 6);

    // Stop drawing meshes 0..2: once idle for min_idle_frames (and not used by a frame in flight), they go.
    drawn[0] = drawn[1] = drawn[2] = false;
    sc.rebuild_draw_context(&drawn);
    for (int f = 0; f < 8; ++f) frame();
    CHECK(mgr.stats().blas_evicted == 3);
    for (std::uint32_t m = 0; m < 3; ++m) CHECK_FALSE(mgr.cache().find(sc.meshes[m]->id).valid());
    for (std::uint32_t m = 3; m < 6; ++m) CHECK(mgr.cache().find(sc.meshes[m]->id).valid());
    CHECK(tf.mismatches_now(sc.world(drawn)) == 0);

    // Drawn again: requested again, rebuilt, traced.
    std::fill(drawn.begin(), drawn.end(), true);
    sc.rebuild_draw_context(&drawn);
    auto t = frame();
    CHECK(t.pack.skipped_not_ready == 3 * surfaces_per_mesh);
    frame();
    t = frame();
    CHECK(t.pack.written == 6);
    CHECK(tf.mismatches_now(sc.world(drawn)) == 0);
    CHECK(mgr.stats().blas_built == 9);
}

TEST_CASE("moving objects: the TLAS is updated while the instance order holds, rebuilt when Morton order changes") {
    scene sc(4);
    auto mgr = make_manager(gpu().d);
    traced_frames tf;
    const std::vector<bool> all(sc.meshes.size(), true);
    auto frame = [&] { return tf.frame(mgr, sc); };
    auto check_trace = [&] { CHECK(tf.mismatches_now(sc.world(all)) == 0); };
    for (int f = 0; f < 3; ++f) frame(); // built, then an update of the unchanged scene
    CHECK(frame().updated);

    // Mesh 0 moves a little (still left of the others): same instances in the same slots, so an update.
    sc.placements[0] = glm::translate(sc.placements[0], glm::vec3(0.3f, 0.2f, 0.0f));
    sc.rebuild_draw_context();
    auto moved = frame();
    CHECK(moved.updated);
    check_trace();

    // Mesh 0 jumps to the far right: the Morton order of the instances changes, so a refit would put other
    // objects in its slots: a rebuild instead.
    sc.placements[0] = glm::translate(glm::mat4(1.0f), glm::vec3(7.0f, 2.0f, 0.0f));
    sc.rebuild_draw_context();
    auto jumped = frame();
    CHECK_FALSE(jumped.updated);
    check_trace();
}

// ---- the frame contract, owned by the manager -------------------------------------------------------------------

TEST_CASE("frame contract: more frames in flight than configured is errc::slot_in_use, never an overwritten slot") {
    scene sc(2);
    auto mgr = make_manager(gpu().d); // frames_in_flight 2
    frame_loop loop;
    // The engine runs with a third frame in flight but tells the manager nothing completed: frame 3's TLAS slot
    // would be frame 1's, which may still be building from its instance segment.
    for (int f = 0; f < 3; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), 0));
        CHECK_FALSE(mgr.pump(cmd).first_error.has_value());
        auto t = mgr.build_tlas(cmd, sc.dc);
        if (f < 2) {
            REQUIRE(t.has_value());
        } else {
            REQUIRE_FALSE(t.has_value());
            CHECK(t.code() == rtas::errc::slot_in_use);
            CHECK(t.error().message.find("frames_in_flight = 2") != std::string::npos);
            CHECK(mgr.tlas() == VK_NULL_HANDLE);
        }
        loop.submit();
    }
    // Once frame 1 is known complete, frame 4 reuses its slot.
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), 1));
    (void)mgr.pump(cmd);
    CHECK(mgr.build_tlas(cmd, sc.dc).has_value());
    loop.submit();
    loop.wait_all();
}

TEST_CASE("frame contract: timeline values stepping by 2 rotate over both TLAS slots and trace correctly") {
    scene sc(4);
    auto mgr = make_manager(gpu().d);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    const auto rays = ray_grid();
    const std::vector<bool> all(sc.meshes.size(), true);
    std::vector<VkAccelerationStructureKHR> tlas;
    for (int f = 0; f < 6; ++f) {
        VkCommandBuffer cmd = loop.begin();
        // frame % 2 == 0 for every frame: a slot chosen by frame % frames_in_flight would be the same each time.
        REQUIRE(mgr.begin_frame(2 * loop.frame(), 2 * loop.completed()));
        (void)mgr.pump(cmd);
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        tlas.push_back(mgr.tlas());
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    for (std::size_t i = 1; i < tlas.size(); ++i) CHECK(tlas[i] != tlas[i - 1]);
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);
}

TEST_CASE("frame order: tlas() is none until this frame's build_tlas; pump after build_tlas and a second build_tlas are errors") {
    scene sc(2);
    const rtas::vk::dispatch& table = counting_dispatch();
    auto mgr = make_manager(table);
    frame_loop loop;
    for (int f = 0; f < 2; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK(mgr.tlas() == VK_NULL_HANDLE); // never last frame's
        auto none = mgr.write_descriptor(VkDescriptorSet(VK_NULL_HANDLE), 1);
        CHECK(none.code() == rtas::errc::not_ready); // not a null-handle write (that needs nullDescriptor)
        (void)mgr.pump(cmd);
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        CHECK(mgr.tlas() == t->tlas);

        // pump after build_tlas would record BLAS work after the TLAS build with no barrier to the readers.
        counts().reset();
        auto late = mgr.pump(cmd);
        REQUIRE(late.first_error.has_value());
        CHECK(late.first_error->code == rtas::errc::out_of_order);
        CHECK(late.first_error->message.find("after build_tlas") != std::string::npos);
        CHECK(late.built == 0);
        CHECK(counts().cmd_build == 0);
        CHECK(counts().cmd_barrier == 0);
        // A second build_tlas says what the caller did, not what an internal component saw.
        auto twice = mgr.build_tlas(cmd, sc.dc);
        CHECK(twice.code() == rtas::errc::out_of_order);
        CHECK(twice.error().message.find("called twice") != std::string::npos);
        CHECK(mgr.tlas() == t->tlas);
        loop.submit();
    }
    // Frame numbers: not increasing, completed not below frame, completed going back: errors, no frame current.
    CHECK(mgr.begin_frame(loop.frame(), 0).code() == rtas::errc::out_of_order);
    CHECK(mgr.begin_frame(loop.frame() + 1, loop.frame() + 1).code() == rtas::errc::out_of_order);
    CHECK(mgr.pump(VK_NULL_HANDLE).first_error->code == rtas::errc::out_of_order);
    CHECK(mgr.request(*sc.meshes[0]).code() == rtas::errc::out_of_order);
    loop.wait_all();
}

TEST_CASE("abandon_frame: a dropped command buffer's BLAS builds are undone, rebuilt later, and the TLAS traces") {
    scene sc(4);
    const auto info = builds_per_frame(2);
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    const auto rays = ray_grid();
    const std::vector<bool> all(sc.meshes.size(), true);
    auto state = [&](std::uint32_t m) { return mgr.cache().get(mgr.cache().find(sc.meshes[m]->id))->state; };
    {
        VkCommandBuffer cmd = loop.begin(); // frame 1: everything requested
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        (void)mgr.pump(cmd);
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        loop.submit();
    }
    {
        VkCommandBuffer cmd = loop.begin(); // frame 2: two BLAS built into a command buffer the engine then drops
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK(mgr.pump(cmd).built == 2);
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        const std::uint32_t built_now = rtas::is_ready(state(0)) ? 0u : 2u; // which two the queue took
        CHECK(rtas::is_ready(state(built_now)));
        loop.drop();
        REQUIRE(mgr.abandon_frame());
        CHECK(state(built_now) == rtas::blas_state::queued); // not "built": its build never ran
        CHECK(mgr.tlas() == VK_NULL_HANDLE);
        CHECK(mgr.build_tlas(cmd, sc.dc).code() == rtas::errc::out_of_order); // the frame is over
        CHECK(mgr.abandon_frame().code() == rtas::errc::out_of_order);
    }
    {
        // Frame 3 builds two, then the engine calls begin_frame with the same number by mistake: that fails and
        // ends the frame, and the engine drops the command buffer. abandon_frame still undoes frame 3's builds.
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        std::vector<rtas::blas_state> before;
        for (std::uint32_t m = 0; m < sc.meshes.size(); ++m) before.push_back(state(m));
        CHECK(mgr.pump(cmd).built == 2);
        int built = 0;
        for (std::uint32_t m = 0; m < sc.meshes.size(); ++m) built += before[m] == rtas::blas_state::queued && rtas::is_ready(state(m));
        CHECK(built == 2);
        CHECK(mgr.begin_frame(loop.frame(), loop.completed()).code() == rtas::errc::out_of_order);
        CHECK(mgr.pump(cmd).first_error->code == rtas::errc::out_of_order); // no frame is current
        loop.drop();
        REQUIRE(mgr.abandon_frame());
        for (std::uint32_t m = 0; m < sc.meshes.size(); ++m) CHECK(state(m) == before[m]); // queued again
        CHECK(mgr.abandon_frame().code() == rtas::errc::out_of_order);
    }
    // Later frames build all four again and trace them.
    for (int f = 0; f < 4; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK_FALSE(mgr.pump(cmd).first_error.has_value());
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    for (std::uint32_t m = 0; m < sc.meshes.size(); ++m) CHECK(rtas::is_ready(state(m)));
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);
}

TEST_CASE("abandon_frame after a refit: the deformed mesh is rebuilt from its new vertices") {
    scene sc(3, /*deformable_first=*/true);
    auto mgr = make_manager(gpu().d);
    traced_frames tf;
    const std::vector<bool> all(sc.meshes.size(), true);
    for (int f = 0; f < 3; ++f) tf.frame(mgr, sc);
    tf.loop.wait_all();
    const float lift = 1.5f;
    sc.lift_first(lift);
    {
        VkCommandBuffer cmd = tf.loop.begin();
        REQUIRE(mgr.begin_frame(tf.loop.frame(), tf.loop.completed()));
        REQUIRE(mgr.mark_deformed(*sc.meshes[0]));
        CHECK(mgr.pump(cmd).refit == 1);
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        tf.loop.drop();
        REQUIRE(mgr.abandon_frame());
        CHECK(mgr.cache().get(mgr.cache().find(sc.meshes[0]->id))->state == rtas::blas_state::queued);
    }
    for (int f = 0; f < 3; ++f) tf.frame(mgr, sc);
    CHECK(tf.mismatches_now(sc.world(all, lift, 0)) == 0);
    CHECK(rtas::is_ready(mgr.cache().get(mgr.cache().find(sc.meshes[0]->id))->state));
}

TEST_CASE("a failed build_tlas (instance ring growth out of memory): tlas() answers none, the next frame recovers") {
    using rtas_test::simple_allocator;
    using test_manager = rtas::vk::basic_manager<rtas::keep_all_policy, simple_allocator>;
    scene sc(6);
    simple_allocator alloc(&gpu().d); // outlives the manager
    {
        rtas::vk::manager_create_info info;
        info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
        info.tlas.initial_instance_capacity = 2;
        info.budget = {.max_builds = 2, .max_triangles = 0, .max_bytes = 0};
        auto created = test_manager::create(gpu().d, info, &alloc);
        REQUIRE(created.has_value());
        auto& mgr = *created;
        frame_loop loop;
        tracer tracers[frame_loop::in_flight];
        const auto rays = ray_grid();
        const std::vector<bool> all(sc.meshes.size(), true);
        bool failed_once = false;
        for (int f = 0; f < 6; ++f) {
            VkCommandBuffer cmd = loop.begin();
            REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
            (void)mgr.pump(cmd);
            // Frame 3 has 4 ready meshes for a ring of 2: the growth's allocation fails.
            if (f == 2) alloc.fail_next = true;
            auto t = mgr.build_tlas(cmd, sc.dc);
            if (f == 2) {
                REQUIRE_FALSE(t.has_value());
                CHECK(t.code() == rtas::errc::out_of_device_memory);
                CHECK(mgr.tlas() == VK_NULL_HANDLE); // not frame 2's TLAS, whose BLAS nothing keeps alive now
                CHECK(mgr.write_descriptor(VkDescriptorSet(VK_NULL_HANDLE), 1).code() == rtas::errc::not_ready);
                failed_once = true;
            } else {
                REQUIRE_MESSAGE(t.has_value(), (t ? "" : t.error().message));
                tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
            }
            loop.submit();
        }
        loop.wait_all();
        CHECK(failed_once);
        CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);
        mgr.shutdown();
    }
    CHECK(alloc.live == 0);
}

// ---- defects ----------------------------------------------------------------------------------------------------

TEST_CASE("a mesh requested ahead gets the on-screen priority once it is drawn (no priority inversion)") {
    scene sc(4);
    auto info = builds_per_frame(1);
    info.visible_priority = 10;
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    auto state = [&](std::uint32_t m) { return mgr.cache().get(mgr.cache().find(sc.meshes[m]->id))->state; };
    engine::DrawContext only_last;
    only_last.OpaqueSurfaces.push_back({6, 0, sc.meshes[3].get(), glm::mat4(1.0f), 7});
    {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        for (auto& m : sc.meshes) REQUIRE(mgr.request(*m)); // streamed ahead, priority 0, in order 0..3
        REQUIRE(mgr.request(*sc.meshes[2], 5));            // an explicit priority raises a queued job too
        REQUIRE(mgr.build_tlas(cmd, only_last).has_value()); // mesh 3 is on screen
        loop.submit();
    }
    auto frame = [&] {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK(mgr.pump(cmd).built == 1);
        REQUIRE(mgr.build_tlas(cmd, only_last).has_value());
        loop.submit();
    };
    frame();
    CHECK(rtas::is_ready(state(3))); // the visible mesh first, not mesh 0
    CHECK(state(0) == rtas::blas_state::queued);
    frame();
    CHECK(rtas::is_ready(state(2))); // then the explicitly raised one
    CHECK(state(0) == rtas::blas_state::queued);
    loop.wait_all();
}

TEST_CASE("the instance ring is sized by the packed count: one render object per surface does not triple it") {
    scene sc(8); // 24 render objects, 8 instances once coalesced
    rtas::vk::manager_create_info info;
    info.tlas.initial_instance_capacity = 8;
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    const auto rays = ray_grid();
    const std::vector<bool> all(sc.meshes.size(), true);
    for (int f = 0; f < 4; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        (void)mgr.pump(cmd);
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    CHECK(mgr.tlas_builder().instance_capacity() == 8);
    CHECK(mgr.tlas_builder().stats().instance_reallocations == 0);
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);

    // Growth still happens when the packed count needs it: 4 more meshes' worth of unique placements.
    for (std::uint32_t m = 0; m < 4; ++m) {
        auto moved = sc.dc.OpaqueSurfaces[m * surfaces_per_mesh];
        moved.transform = glm::translate(moved.transform, glm::vec3(0.0f, 0.0f, -3.0f));
        sc.dc.OpaqueSurfaces.push_back(moved);
    }
    VkCommandBuffer cmd = loop.begin();
    REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
    (void)mgr.pump(cmd);
    auto t = mgr.build_tlas(cmd, sc.dc);
    REQUIRE(t.has_value());
    CHECK(t->pack.written == 12);
    CHECK(t->pack.visited == 28);
    CHECK(mgr.tlas_builder().instance_capacity() >= 12);
    CHECK(mgr.tlas_builder().stats().instance_reallocations == 1);
    loop.submit();
    loop.wait_all();
}

namespace {
// A dispatch table whose memory types claim no HOST_COHERENT (lavapipe has only coherent memory): rtas must flush.
VKAPI_ATTR void VKAPI_CALL non_coherent_memory_properties(VkPhysicalDevice pd, VkPhysicalDeviceMemoryProperties* p) {
    gpu().d.GetPhysicalDeviceMemoryProperties(pd, p);
    for (std::uint32_t i = 0; i < p->memoryTypeCount; ++i)
        p->memoryTypes[i].propertyFlags &= ~VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_COHERENT_BIT);
}
} // namespace

TEST_CASE("non-coherent upload memory: the instances are flushed before every TLAS build") {
    scene sc(4);
    rtas::vk::dispatch table = counting_dispatch();
    table.GetPhysicalDeviceMemoryProperties = &non_coherent_memory_properties;
    auto mgr = make_manager(table);
    frame_loop loop;
    tracer tracers[frame_loop::in_flight];
    const auto rays = ray_grid();
    const std::vector<bool> all(sc.meshes.size(), true);
    counts().reset();
    for (int f = 0; f < 4; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        (void)mgr.pump(cmd);
        const int before = counts()[vk_fn::FlushMappedMemoryRanges];
        auto t = mgr.build_tlas(cmd, sc.dc);
        REQUIRE(t.has_value());
        CHECK(counts()[vk_fn::FlushMappedMemoryRanges] == before + (t->pack.written != 0 ? 1 : 0));
        tracers[loop.frame() % frame_loop::in_flight].record(cmd, mgr.tlas(), rays);
        loop.submit();
    }
    loop.wait_all();
    CHECK(mgr.memory().flush_calls() >= 3);
    CHECK(mismatches(tracers[loop.frame() % frame_loop::in_flight].results(), rays, sc.world(all)) == 0);
}

TEST_CASE("smaller defects: max_attempts 0, use after shutdown, mark_deformed on a failed mesh") {
    {
        rtas::vk::manager_create_info info;
        info.queue.max_attempts = 0;
        auto m = rtas::vk::manager::create(gpu().d, info);
        REQUIRE_FALSE(m.has_value()); // an error, not an assert inside the build queue
        CHECK(m.code() == rtas::errc::invalid_argument);
        CHECK(m.error().message.find("max_attempts") != std::string::npos);
    }
    scene sc(2, /*deformable_first=*/true);
    rtas_test::simple_allocator alloc(&gpu().d); // outlives the manager
    rtas::vk::manager_create_info info;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    info.queue.max_attempts = 1;
    info.queue.max_transient_failures = 1; // out of memory is retried by default: give up on the first one here
    auto created = rtas::vk::basic_manager<rtas::keep_all_policy, rtas_test::simple_allocator>::create(gpu().d, info, &alloc);
    REQUIRE(created.has_value());
    auto& mgr = *created;
    frame_loop loop;
    {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        REQUIRE(mgr.request(*sc.meshes[0]));
        alloc.fail_next = true; // the BLAS storage allocation fails: with one transient failure allowed, given up on
        auto p = mgr.pump(cmd);
        CHECK(p.gave_up == 1);
        REQUIRE(mgr.cache().get(mgr.cache().find(sc.meshes[0]->id))->state == rtas::blas_state::failed);
        auto r = mgr.mark_deformed(*sc.meshes[0]);
        CHECK(r.code() == rtas::errc::invalid_argument); // not a silent success
        CHECK(r.error().message.find("failed") != std::string::npos);
        loop.submit();
    }
    loop.wait_all();
    mgr.shutdown();
    CHECK(mgr.begin_frame(loop.frame() + 1, loop.frame()).code() == rtas::errc::out_of_order);
    CHECK(mgr.request(*sc.meshes[1]).code() == rtas::errc::out_of_order);
    CHECK(mgr.pump(VK_NULL_HANDLE).first_error->code == rtas::errc::out_of_order);
    auto t = mgr.build_tlas(VK_NULL_HANDLE, sc.dc);
    CHECK(t.code() == rtas::errc::out_of_order);
    CHECK(t.error().message.find("shut down") != std::string::npos);
    CHECK(mgr.abandon_frame().code() == rtas::errc::out_of_order);
    CHECK(mgr.mark_deformed(*sc.meshes[0]).code() == rtas::errc::out_of_order);
    CHECK(mgr.tlas() == VK_NULL_HANDLE);
    CHECK(mgr.is_shut_down());
    CHECK_FALSE(mgr.remove(*sc.meshes[0])); // nothing left to remove, nothing dereferenced
}

TEST_CASE("pending()/settled(): false while builds, compactions, refits or their GPU work are to come, true exactly when none is") {
    scene sc(6, /*deformable_first=*/true);
    rtas::vk::manager_create_info info;
    info.budget = {.max_builds = 2, .max_triangles = 0, .max_bytes = 0}; // three frames of builds; compaction on
    auto mgr = make_manager(gpu().d, info);
    frame_loop loop;
    CHECK(mgr.settled()); // nothing asked for yet
    CHECK(mgr.pending().last_write_frame == 0);

    std::uint64_t last_write = 0; // test side: the newest frame whose pump wrote a BLAS, from its reports
    int settled_frames = 0, unsettled_after_settled = 0;
    bool was_settled = false, deformed = false;
    for (int f = 0; f < 24; ++f) {
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        if (was_settled && !deformed) {
            // A refit marked and not yet recorded is pending work, visible before the pump.
            REQUIRE(mgr.mark_deformed(*sc.meshes[0]));
            deformed = true;
            CHECK(mgr.pending().refits == 1);
            CHECK_FALSE(mgr.settled());
        }
        const auto p = mgr.pump(cmd);
        CHECK_FALSE(p.first_error.has_value());
        REQUIRE(mgr.build_tlas(cmd, sc.dc).has_value());
        loop.submit();
        if (p.built + p.refit + p.compaction.recorded != 0) last_write = loop.frame();

        // The answer against the counters it sums, each read from the part that owns it.
        const auto w = mgr.pending();
        std::size_t queued = 0;
        mgr.cache().for_each([&](rtas::blas_handle, const auto& e) { queued += e.state == rtas::blas_state::queued; });
        CHECK(w.builds == queued);
        CHECK(w.builds == mgr.queue().size());
        CHECK(w.compactions == mgr.blas_builder().stats().compaction_queries_in_use);
        CHECK(w.refits == 0); // recorded by this frame's pump
        CHECK(w.last_write_frame == last_write);
        CHECK(w.gpu_pending == (last_write > mgr.completed_frame()));
        const bool expected = queued == 0 && mgr.blas_builder().stats().compaction_queries_in_use == 0 &&
                              last_write <= mgr.completed_frame();
        CHECK(mgr.settled() == expected);
        if (mgr.settled()) {
            ++settled_frames;
            // Settled means built: every mesh is ready and in the TLAS.
            mgr.cache().for_each([&](rtas::blas_handle, const auto& e) { CHECK(rtas::is_ready(e.state)); });
        } else if (was_settled && deformed && f > 0) {
            ++unsettled_after_settled;
        }
        was_settled = was_settled || mgr.settled();
    }
    loop.wait_all();
    CHECK(deformed);                     // it settled once, then the refit unsettled it
    CHECK(unsettled_after_settled >= 1); // the refit's frame until its completion
    CHECK(settled_frames >= 2);          // and it settled again
    CHECK(mgr.settled());
    CHECK(mgr.stats().blas_built == sc.meshes.size());
    CHECK(mgr.stats().blas_refit == 1);
}

TEST_CASE("problems(): one call names each in-band error of the frame, and a clean frame has none") {
    scene sc(2);
    rtas_test::simple_allocator alloc(&gpu().d); // outlives the manager
    rtas::vk::manager_create_info info;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    info.queue.max_attempts = 1;
    info.queue.max_transient_failures = 1; // the injected out-of-memory gives the mesh up at once
    auto created = rtas::vk::basic_manager<rtas::keep_all_policy, rtas_test::simple_allocator>::create(gpu().d, info, &alloc);
    REQUIRE(created.has_value());
    auto& mgr = *created;
    frame_loop loop;
    const engine::DrawContext clean = sc.dc; // meshes 0 and 1

    engine::MeshAsset bad = *sc.meshes[1];
    bad.id = 7777;
    bad.vertexBuffer = nullptr; // invalid geometry: a bad mesh
    glm::mat4 nan_transform(1.0f);
    nan_transform[3][0] = std::numeric_limits<float>::quiet_NaN();
    engine::DrawContext faulty = sc.dc;
    faulty.OpaqueSurfaces.push_back({6, 0, &bad, glm::mat4(1.0f), 99});
    faulty.OpaqueSurfaces.push_back({6, 0, sc.meshes[1].get(), nan_transform, 98}); // rejected

    {   // Frame 1: every source at once.
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK_FALSE(mgr.problems().any());
        CHECK(mgr.problems().message().empty());
        REQUIRE(mgr.request(*sc.meshes[0]));
        alloc.fail_next = true; // mesh 0's build fails and is given up on
        const auto p = mgr.pump(cmd);
        REQUIRE(p.first_error.has_value());
        CHECK(mgr.problems().any());
        CHECK(mgr.problems().failed_builds == 1);
        CHECK(mgr.problems().gave_up == 1);
        CHECK(mgr.problems().pump_error->code == rtas::errc::out_of_device_memory);
        const auto t = mgr.build_tlas(cmd, faulty);
        REQUIRE(t.has_value());
        loop.submit();

        const auto& pr = mgr.problems();
        CHECK(pr.bad_meshes == 1);
        REQUIRE(pr.mesh_error.has_value());
        CHECK(pr.mesh_error->code == rtas::errc::invalid_argument);
        CHECK(pr.rejected == 1);
        REQUIRE(pr.rejection.has_value());
        CHECK(pr.rejection->code == rtas::errc::non_finite_transform);
        CHECK(pr.failed_meshes == surfaces_per_mesh); // mesh 0's objects: its build was given up on
        CHECK(pr.failed_meshes == t->failed_meshes);
        const std::string m = pr.message();
        CHECK(m.find("pump: 1 failed build (1 given up on): mesh 1000") != std::string::npos);
        CHECK(m.find("1 object with a bad mesh: mesh 7777") != std::string::npos);
        CHECK(m.find("1 object rejected") != std::string::npos);
        CHECK(m.find("3 objects of meshes given up on") != std::string::npos);
        // The same summary, built from the reports.
        const rtas::vk::frame_problems from_reports{p, *t};
        CHECK(from_reports.message() == m);
    }
    {   // Frame 2: a new frame starts clean; the draw list alone still has a bad mesh and a rejected object.
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK_FALSE(mgr.problems().any());
        CHECK_FALSE(mgr.pump(cmd).first_error.has_value()); // mesh 1 builds
        CHECK_FALSE(mgr.problems().any());
        REQUIRE(mgr.build_tlas(cmd, faulty).has_value());
        loop.submit();
        CHECK(mgr.problems().any());
        CHECK_FALSE(mgr.problems().pump_error.has_value());
        CHECK(mgr.problems().bad_meshes == 1);
        CHECK(mgr.problems().rejected == 1);
        CHECK(mgr.problems().message().find("pump") == std::string::npos);
    }
    REQUIRE(mgr.remove(*sc.meshes[0])); // the given-up mesh leaves the draw list's way
    engine::DrawContext only_mesh1;
    for (const auto& o : clean.OpaqueSurfaces)
        if (o.sourceMesh == sc.meshes[1].get()) only_mesh1.OpaqueSurfaces.push_back(o);
    {   // Frame 3: nothing wrong; then pump called after build_tlas is the pump's in-band error.
        VkCommandBuffer cmd = loop.begin();
        REQUIRE(mgr.begin_frame(loop.frame(), loop.completed()));
        CHECK_FALSE(mgr.pump(cmd).first_error.has_value());
        REQUIRE(mgr.build_tlas(cmd, only_mesh1).has_value());
        CHECK_FALSE(mgr.problems().any());
        CHECK(mgr.problems().message().empty());
        CHECK(mgr.pump(cmd).first_error->code == rtas::errc::out_of_order);
        loop.submit();
        REQUIRE(mgr.problems().pump_error.has_value());
        CHECK(mgr.problems().failed_builds == 0);
        CHECK(mgr.problems().message().rfind("pump: pump: called after build_tlas", 0) == 0);
    }
    loop.wait_all();
    mgr.shutdown();
    CHECK_FALSE(mgr.problems().any());
    CHECK(mgr.settled());
}
