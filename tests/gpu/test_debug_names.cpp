// rtas/vulkan/debug_names.hpp: with VK_EXT_debug_utils, rtas names its objects through the dispatch table (under
// validation: any message fails the test): the TLAS builder its per-frame TLAS and instance ring buffers, the BLAS
// builder each BLAS (and its compacted copy) by the build input's name, the manager each BLAS by mesh_traits::name
// or mesh key, block_allocator its blocks. With the entry null, nothing is called and everything works the same.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/named_meshes.hpp"
#include "support/test_geometry.hpp"
#include "support/tlas_test_util.hpp"

#include <cstdint>
#include <string>
#include <vector>

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/debug_names.hpp>
#include <rtas/vulkan/manager.hpp>
#include <rtas/vulkan/tlas_builder.hpp>

using namespace rtas_test;
using builder_t = rtas::vk::basic_tlas_builder<simple_allocator>;

namespace {
struct named {
    VkObjectType type;
    std::uint64_t handle;
    std::string name;
};
std::vector<named> g_names;
int g_calls = 0;
PFN_vkSetDebugUtilsObjectNameEXT g_real_name = nullptr;

VKAPI_ATTR VkResult VKAPI_CALL record_name(VkDevice device, const VkDebugUtilsObjectNameInfoEXT* info) {
    ++g_calls;
    g_names.push_back({info->objectType, info->objectHandle, info->pObjectName});
    return g_real_name(device, info); // the validation layer checks the call
}
VKAPI_ATTR VkResult VKAPI_CALL must_not_be_called(VkDevice, const VkDebugUtilsObjectNameInfoEXT*) {
    ++g_calls;
    return VK_SUCCESS;
}
bool has_name(VkObjectType type, std::uint64_t handle, const std::string& name) {
    for (const auto& n : g_names)
        if (n.type == type && n.handle == handle && n.name == name) return true;
    return false;
}
int names_of_type(VkObjectType type) {
    int k = 0;
    for (const auto& n : g_names) k += n.type == type;
    return k;
}
// The last name given to (type, handle), or "" when it has none.
std::string name_of(VkObjectType type, std::uint64_t handle) {
    std::string last;
    for (const auto& n : g_names)
        if (n.type == type && n.handle == handle) last = n.name;
    return last;
}
// A copy of the fixture's table whose SetDebugUtilsObjectNameEXT records every name (and forwards it).
rtas::vk::dispatch recording_dispatch() {
    REQUIRE(static_cast<bool>(gpu().d.SetDebugUtilsObjectNameEXT));
    rtas::vk::dispatch d = gpu().d;
    g_real_name = gpu().d.SetDebugUtilsObjectNameEXT;
    d.SetDebugUtilsObjectNameEXT = &record_name;
    g_names.clear();
    g_calls = 0;
    return d;
}

using ring_t = rtas::basic_deferred_delete<rtas::vk::garbage, rtas::vk::garbage_deleter<rtas::vk::block_allocator>>;
} // namespace

TEST_CASE("the TLAS slots and the instance ring are named when debug utils is on") {
    auto& c = gpu();
    REQUIRE(static_cast<bool>(c.d.SetDebugUtilsObjectNameEXT));
    rtas::vk::dispatch d = c.d;
    g_real_name = c.d.SetDebugUtilsObjectNameEXT;
    d.SetDebugUtilsObjectNameEXT = &record_name;
    g_names.clear();
    g_calls = 0;
    simple_allocator alloc(&d);
    auto made = builder_t::create(d, alloc,
                                  {.frames_in_flight = 3,
                                   .options = {.initial_instance_capacity = 4,
                                               .instance_memory = rtas::vk::instance_memory_mode::staged}});
    REQUIRE(made);
    builder_t b = std::move(*made);
    for (std::uint64_t frame = 1; frame <= 3; ++frame)
        CHECK(has_name(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, rtas::vk::detail::object_handle(b.tlas(frame)),
                       "rtas tlas slot " + std::to_string(frame % 3)));
    CHECK(names_of_type(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR) == 3);
    CHECK(names_of_type(VK_OBJECT_TYPE_BUFFER) == 2); // upload ring + staged device buffer
    const int before = g_calls;
    // Growth names the new ring too.
    auto v = b.instances(1, 100);
    REQUIRE(v);
    CHECK(g_calls == before + 2);
    CHECK(g_names.back().name == "rtas tlas instance ring (device)");
}

TEST_CASE("with SetDebugUtilsObjectNameEXT null nothing is named and nothing else changes") {
    auto& c = gpu();
    rtas::vk::dispatch d = c.d;
    d.SetDebugUtilsObjectNameEXT = nullptr;
    g_calls = 0;
    simple_allocator alloc(&d);
    auto made = builder_t::create(d, alloc, {.frames_in_flight = 2, .options = {.initial_instance_capacity = 4}});
    REQUIRE(made);
    CHECK(made->tlas(1) != VK_NULL_HANDLE);
    // The helper itself, on a table whose entry is null: a call would crash, none is made.
    rtas::vk::detail::set_object_name(d, VK_OBJECT_TYPE_BUFFER, 1, "unused");
    // And with the entry set but no device or a null handle, it does not call either.
    rtas::vk::dispatch other = d;
    other.SetDebugUtilsObjectNameEXT = &must_not_be_called;
    rtas::vk::detail::set_object_name(other, VK_OBJECT_TYPE_BUFFER, 0, "null handle");
    other.device = VK_NULL_HANDLE;
    rtas::vk::detail::set_object_name(other, VK_OBJECT_TYPE_BUFFER, 1, "no device");
    CHECK(g_calls == 0);
}

TEST_CASE("names longer than the helper's buffer are cut, not overrun") {
    auto& c = gpu();
    rtas::vk::dispatch d = c.d;
    g_real_name = c.d.SetDebugUtilsObjectNameEXT;
    d.SetDebugUtilsObjectNameEXT = &record_name;
    g_names.clear();
    simple_allocator alloc(&d);
    auto made = builder_t::create(d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = 1}});
    REQUIRE(made);
    const std::string long_name(300, 'x');
    rtas::vk::detail::set_object_name(d, VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR,
                                      rtas::vk::detail::object_handle(made->tlas(1)), long_name);
    REQUIRE(!g_names.empty());
    CHECK(g_names.back().name == std::string(127, 'x'));
}

TEST_CASE("BLAS are named by their build input, and the compacted copy keeps the name; blocks are named by kind") {
    const rtas::vk::dispatch d = recording_dispatch();
    std::vector<surface_data> grid{quad_grid(0, 0, 1, 1, 0, 4, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    {
        auto alloc = rtas::vk::block_allocator::create(d);
        REQUIRE(alloc);
        auto made = rtas::vk::blas_builder::create(d, *alloc, {.min_compaction_saving = 0});
        REQUIRE(made);
        rtas::vk::blas_builder& b = *made;
        ring_t ring({}, {&d, &*alloc});
        const rtas::vk::blas_build_input inputs[] = {
            {.surfaces = up.surfaces, .allow_compaction = true, .name = "rtas blas rock"},
            {.surfaces = up.surfaces}, // no name: left unnamed
        };
        VkCommandBuffer cmd = begin_commands();
        auto res = b.record_builds(cmd, inputs, 1, ring);
        REQUIRE(res.size() == 2);
        REQUIRE(res[0]);
        REQUIRE(res[1]);
        rtas::vk::blas_object rock = std::move(res[0]).value();
        rtas::vk::blas_object other = std::move(res[1]).value();
        CHECK(rock.name == "rtas blas rock");
        CHECK(name_of(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, rtas::vk::detail::object_handle(rock.handle)) == "rtas blas rock");
        CHECK(name_of(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, rtas::vk::detail::object_handle(other.handle)).empty());
        CHECK(names_of_type(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR) == 1);
        // The blocks: the first acceleration-structure block, then the scratch block, buffer and memory alike.
        CHECK(name_of(VK_OBJECT_TYPE_BUFFER, rtas::vk::detail::object_handle(rock.storage.buffer)) ==
              "rtas block acceleration_structure 0");
        CHECK(name_of(VK_OBJECT_TYPE_BUFFER, rtas::vk::detail::object_handle(b.scratch().buffer)) == "rtas block scratch 1");
        CHECK(names_of_type(VK_OBJECT_TYPE_DEVICE_MEMORY) == 2);
        submit_and_wait(cmd);
        ring.collect(1);

        // Compaction (lavapipe saves nothing; min_compaction_saving 0 copies anyway): the copy gets the same name.
        const VkAccelerationStructureKHR original = rock.handle;
        rtas::vk::blas_object* objects[] = {&rock};
        cmd = begin_commands();
        const auto rep = b.record_compactions(cmd, objects, 2, 1, ring);
        REQUIRE(rep.recorded == 1);
        CHECK(rock.handle != original);
        CHECK(rock.compacted);
        CHECK(name_of(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, rtas::vk::detail::object_handle(rock.handle)) == "rtas blas rock");
        submit_and_wait(cmd);
        b.retire(rock, 2, ring);
        b.retire(other, 2, ring);
        ring.flush();
    }
    destroy(up);
    CHECK(validation_message_count() == 0);
}

TEST_CASE("without SetDebugUtilsObjectNameEXT a BLAS keeps no name and nothing is named") {
    rtas::vk::dispatch d = gpu().d;
    d.SetDebugUtilsObjectNameEXT = nullptr;
    std::vector<surface_data> grid{quad_grid(0, 0, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    {
        auto alloc = rtas::vk::block_allocator::create(d);
        REQUIRE(alloc);
        auto made = rtas::vk::blas_builder::create(d, *alloc);
        REQUIRE(made);
        ring_t ring({}, {&d, &*alloc});
        const rtas::vk::blas_build_input in{.surfaces = up.surfaces, .name = "rtas blas rock"};
        VkCommandBuffer cmd = begin_commands();
        auto res = made->record_builds(cmd, std::span(&in, 1), 1, ring);
        REQUIRE(res[0]);
        CHECK(res[0]->name.empty()); // not kept: nothing would name its replacements
        submit_and_wait(cmd);
        made->retire(*res[0], 1, ring);
        ring.flush();
    }
    destroy(up);
}

TEST_CASE("the manager names each BLAS by mesh_traits::name, or by its mesh key") {
    CHECK(rtas::mesh_access<named_tile>::name(named_tile{.name = "rock"}) == "rock");
    CHECK(rtas::mesh_access<plain_tile>::name(plain_tile{}).empty());
    const rtas::vk::dispatch d = recording_dispatch();
    std::vector<surface_data> grid{quad_grid(0, 0, 1, 1, 0, 2, rtas::index_type::u32)};
    auto up = upload_mesh(grid);
    {
        auto made = rtas::vk::manager::create(d);
        REQUIRE(made);
        rtas::vk::manager& mgr = *made;
        const named_tile rock{7, up.surfaces, "rock"};
        const plain_tile tile{8, up.surfaces};
        REQUIRE(mgr.begin_frame(1, 0));
        VkCommandBuffer cmd = begin_commands();
        REQUIRE(mgr.request(rock));
        REQUIRE(mgr.request(tile));
        CHECK(mgr.pump(cmd).built == 2);
        submit_and_wait(cmd);
        auto handle_of = [&](std::uint64_t key) {
            const auto* e = mgr.cache().get(mgr.cache().find(key));
            REQUIRE(e != nullptr);
            REQUIRE(e->payload.has_value());
            return rtas::vk::detail::object_handle(e->payload->handle);
        };
        CHECK(name_of(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, handle_of(7)) == "rtas blas rock");
        CHECK(name_of(VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, handle_of(8)) == "rtas blas mesh 8");
        mgr.shutdown();
    }
    destroy(up);
    CHECK(validation_message_count() == 0);
}
