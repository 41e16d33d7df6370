// rtas/vulkan/dispatch.hpp: the function table is loaded through vkGetDeviceProcAddr (here volk's; the examples use
// the plain loader's), rejects missing inputs and names the function a driver did not return.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <algorithm>
#include <cstring>
#include <vector>

using namespace rtas_test;

TEST_CASE("load_dispatch rejects missing inputs and names a missing function") {
    auto& c = gpu();
    auto bad = rtas::vk::load_dispatch({.instance = c.instance});
    CHECK_FALSE(bad);
    CHECK(bad.code() == rtas::errc::invalid_argument);

    static PFN_vkGetDeviceProcAddr real_gdpa = vkGetDeviceProcAddr;
    PFN_vkGetDeviceProcAddr hiding = [](VkDevice dev, const char* name) -> PFN_vkVoidFunction {
        if (std::strcmp(name, "vkCmdBuildAccelerationStructuresKHR") == 0) return nullptr;
        return real_gdpa(dev, name);
    };
    auto r = rtas::vk::load_dispatch({.instance = c.instance, .physical_device = c.physical_device, .device = c.device,
                                      .get_instance_proc_addr = vkGetInstanceProcAddr, .get_device_proc_addr = hiding});
    REQUIRE_FALSE(r);
    CHECK(r.code() == rtas::errc::missing_extension);
    CHECK(r.error().message.find("vkCmdBuildAccelerationStructuresKHR") != std::string::npos);
    CHECK(static_cast<bool>(c.d.CmdBuildAccelerationStructuresKHR));
}

// The table holds exactly what rtas calls: nothing that submits, waits or idles (rtas only records commands).
template <class D>
concept has_submit_or_wait = requires(D d) { d.QueueSubmit; } || requires(D d) { d.WaitForFences; } ||
                             requires(D d) { d.QueueWaitIdle; } || requires(D d) { d.DeviceWaitIdle; };
static_assert(!has_submit_or_wait<rtas::vk::dispatch>, "rtas::vk::dispatch must not offer submit or wait entries");

TEST_CASE("optional entries: SetDebugUtilsObjectNameEXT is loaded with VK_EXT_debug_utils, and its absence is no error") {
    auto& c = gpu();
    CHECK(static_cast<bool>(c.d.SetDebugUtilsObjectNameEXT)); // the fixture enables VK_EXT_debug_utils on the instance
    static PFN_vkGetDeviceProcAddr real_gdpa = vkGetDeviceProcAddr;
    PFN_vkGetDeviceProcAddr hiding = [](VkDevice dev, const char* name) -> PFN_vkVoidFunction {
        if (std::strcmp(name, "vkSetDebugUtilsObjectNameEXT") == 0) return nullptr;
        return real_gdpa(dev, name);
    };
    auto r = rtas::vk::load_dispatch({.instance = c.instance, .physical_device = c.physical_device, .device = c.device,
                                      .get_instance_proc_addr = vkGetInstanceProcAddr, .get_device_proc_addr = hiding});
    REQUIRE(r);
    CHECK_FALSE(static_cast<bool>(r->SetDebugUtilsObjectNameEXT));
    CHECK(static_cast<bool>(r->CmdBuildAccelerationStructuresKHR));
}
