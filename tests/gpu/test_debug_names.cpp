// rtas/vulkan/debug_names.hpp: with VK_EXT_debug_utils, the TLAS builder names its per-frame TLAS and its instance
// ring buffers through the dispatch table (under validation: any message fails the test); with the entry null,
// nothing is called and everything works the same.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/tlas_test_util.hpp"

#include <cstdint>
#include <string>
#include <vector>

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/debug_names.hpp>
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
