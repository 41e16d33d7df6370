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
