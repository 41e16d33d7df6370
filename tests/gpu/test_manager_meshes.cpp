// rtas::vk::manager and the life of a mesh: a mesh identified by shared_ptr that dies is never built and its entry
// is collected through the deferred-delete ring; request() rejects with the device's limits what the builder would
// reject; every error names the mesh; failed meshes can be listed with their errors.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp"

#include <rtas/vulkan/manager.hpp>

#include <memory>
#include <ranges>
#include <string>
#include <vector>

using namespace rtas_test;

namespace {
struct blob { // no id: identified by its shared_ptr
    std::vector<rtas::surface_desc> surfaces;
};
struct tile { // keyed
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};

// A draw list filtered on the fly: a forward range without a size (std::views::filter).
struct tile_object {
    const tile* mesh = nullptr;
    float transform[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    bool visible = true;
};
struct filtered_scene {
    std::vector<tile_object> all;
};
} // namespace
template <>
struct rtas::draw_traits<filtered_scene> {
    static auto objects(const filtered_scene& s) {
        return s.all | std::views::filter([](const tile_object& o) { return o.visible; });
    }
    static const tile& mesh(const tile_object& o) { return *o.mesh; }
    static const float (&transform(const tile_object& o))[12] { return o.transform; }
};
namespace {

bool contains(const std::string& s, const std::string& what) { return s.find(what) != std::string::npos; }

// One frame at a time: begin_frame(frame, frame - 1) after the previous frame's wait.
struct frames {
    rtas::vk::manager& m;
    std::uint64_t frame = 0;
    VkCommandBuffer begin() {
        ++frame;
        REQUIRE(m.begin_frame(frame, frame - 1).has_value());
        return begin_commands();
    }
};

// The counting table whose acceleration-structure creation fails, while create_as_fails(), with an error no retry
// cures.
rtas::vk::dispatch failing_create_dispatch() {
    return with_failing_create_as(counting_dispatch(), VK_ERROR_INVALID_OPAQUE_CAPTURE_ADDRESS_KHR);
}
} // namespace

TEST_CASE("a shared_ptr mesh that dies while queued is never built; a built one is collected through the ring") {
    auto& c = counts();
    const rtas::vk::dispatch& d = counting_dispatch();
    auto mgr = rtas::vk::manager::create(d);
    REQUIRE(mgr);
    std::vector<surface_data> grid{quad_grid(-1, -1, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    frames f{*mgr};

    // Dies while queued: the build must not be recorded from its captured (possibly freed) addresses.
    auto doomed = std::make_shared<blob>(blob{up.surfaces});
    VkCommandBuffer cmd = f.begin();
    REQUIRE(mgr->request(doomed));
    doomed.reset();
    const int builds = c.cmd_build;
    auto rep = mgr->pump(cmd);
    CHECK(rep.built == 0);
    CHECK(c.cmd_build == builds);
    submit_and_wait(cmd);
    cmd = f.begin(); // collected here
    CHECK(mgr->cache().empty());
    CHECK(mgr->stats().blas_removed == 1);
    submit_and_wait(cmd);

    // Dies once built: under keep_all its BLAS would live forever; it goes to the ring, destroyed after completion.
    auto built = std::make_shared<blob>(blob{up.surfaces});
    cmd = f.begin();
    REQUIRE(mgr->request(built));
    CHECK(mgr->pump(cmd).built == 1);
    submit_and_wait(cmd);
    cmd = f.begin();
    CHECK(mgr->request(built)->ready());
    submit_and_wait(cmd);
    built.reset();
    const std::uint64_t destroyed = mgr->stats().objects_destroyed;
    cmd = f.begin(); // collected: retired at this frame
    CHECK(mgr->cache().empty());
    CHECK(mgr->deletes().size() >= 1);
    submit_and_wait(cmd);
    cmd = f.begin(); // this frame's completed value covers the retirement: destroyed now
    CHECK(mgr->stats().objects_destroyed > destroyed);
    submit_and_wait(cmd);
    mgr->shutdown();
    destroy(up);
}

TEST_CASE("request() rejects with the device's limits what the builder would, naming the mesh") {
    const rtas::vk::dispatch d = with_as_properties(counting_dispatch(), [](VkPhysicalDeviceAccelerationStructurePropertiesKHR& p) {
        p.maxPrimitiveCount = 4;
    });
    auto mgr = rtas::vk::manager::create(d);
    REQUIRE(mgr);
    std::vector<surface_data> grid{quad_grid(-1, -1, 1, 1, 0, 2, rtas::index_type::u32)}; // 8 triangles
    auto up = upload_mesh(grid);
    frames f{*mgr};
    VkCommandBuffer cmd = f.begin();
    tile big{.id = 800, .surfaces = up.surfaces};
    auto r = mgr->request(big);
    CHECK(r.code() == rtas::errc::capacity_exceeded);
    CHECK(contains(r.error().message, "mesh 800"));
    CHECK(contains(r.error().message, "maxPrimitiveCount 4"));
    tile odd{.id = 801, .surfaces = up.surfaces};
    odd.surfaces[0].vertex_stride = 6;
    odd.surfaces[0].triangle_count = 2;
    auto r2 = mgr->request(odd);
    CHECK(r2.code() == rtas::errc::invalid_argument);
    CHECK(contains(r2.error().message, "mesh 801, surface 0: vertex_stride 6"));
    CHECK(mgr->cache().empty());
    CHECK(mgr->queue().empty());
    submit_and_wait(cmd);
    mgr->shutdown();
    destroy(up);
}

TEST_CASE("failed meshes are listed with an error that names the mesh") {
    const rtas::vk::dispatch d = failing_create_dispatch();
    rtas::vk::manager_create_info info;
    info.queue.max_attempts = 1;
    auto mgr = rtas::vk::manager::create(d, info);
    REQUIRE(mgr);
    std::vector<surface_data> grid{quad_grid(-1, -1, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    frames f{*mgr};
    tile t{.id = 802, .surfaces = up.surfaces};
    VkCommandBuffer cmd = f.begin();
    REQUIRE(mgr->request(t));
    CHECK(mgr->failed_meshes().empty());
    create_as_fails() = true;
    auto rep = mgr->pump(cmd);
    create_as_fails() = false;
    submit_and_wait(cmd);
    REQUIRE(rep.first_error);
    CHECK(contains(rep.first_error->message, "mesh 802: "));
    const auto failed = mgr->failed_meshes();
    REQUIRE(failed.size() == 1);
    CHECK(failed[0].key == 802);
    CHECK(failed[0].failure.code == rtas::errc::vulkan_error);
    CHECK(failed[0].failure.vk_result == VK_ERROR_INVALID_OPAQUE_CAPTURE_ADDRESS_KHR);
    CHECK(contains(failed[0].failure.message, "mesh 802: "));
    CHECK(mgr->remove_key(802));
    CHECK(mgr->failed_meshes().empty());
    mgr->shutdown();
    destroy(up);
}

TEST_CASE("build_tlas takes an unsized (filtered) draw list: counted first, then packed") {
    const rtas::vk::dispatch& d = counting_dispatch();
    auto mgr = rtas::vk::manager::create(d);
    REQUIRE(mgr);
    std::vector<surface_data> grid{quad_grid(-1, -1, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    tile t{.id = 900, .surfaces = up.surfaces};
    filtered_scene sc;
    for (int i = 0; i < 5; ++i) {
        sc.all.push_back({&t});
        sc.all.back().transform[3] = float(i) * 3.0f;
        sc.all.back().visible = i % 2 == 0;
    }
    static_assert(!std::ranges::sized_range<decltype(rtas::draw_traits<filtered_scene>::objects(sc))>);
    CHECK(rtas::draw_access<filtered_scene>::object_count(sc) == 3);
    frames f{*mgr};
    VkCommandBuffer cmd = f.begin();
    REQUIRE(mgr->request(t));
    CHECK(mgr->pump(cmd).built == 1);
    auto rep = mgr->build_tlas(cmd, sc);
    REQUIRE(rep);
    CHECK(rep->pack.written == 3);
    submit_and_wait(cmd);
    mgr->shutdown();
    destroy(up);
}

TEST_CASE("a compaction failure names the mesh") {
    const rtas::vk::dispatch d = failing_create_dispatch();
    rtas::vk::manager_create_info info;
    info.blas.min_compaction_saving = 0; // lavapipe saves nothing: copy anyway
    auto mgr = rtas::vk::manager::create(d, info);
    REQUIRE(mgr);
    std::vector<surface_data> grid{quad_grid(-1, -1, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    tile t{.id = 803, .surfaces = up.surfaces};
    frames f{*mgr};
    VkCommandBuffer cmd = f.begin();
    REQUIRE(mgr->request(t));
    CHECK(mgr->pump(cmd).built == 1);
    submit_and_wait(cmd);
    cmd = f.begin(); // the build's frame has completed: its compacted size can be read
    create_as_fails() = true;
    auto rep = mgr->pump(cmd);
    create_as_fails() = false;
    submit_and_wait(cmd);
    CHECK(rep.compaction.failed == 1);
    REQUIRE(rep.first_error);
    CHECK(contains(rep.first_error->message, "mesh 803: "));
    CHECK(mgr->request(t)->ready()); // the original stays
    mgr->shutdown();
    destroy(up);
}
