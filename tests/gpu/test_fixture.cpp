// The harness itself: the messenger catches a known validation error, and features/dispatch report what they should.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <cstring>

using namespace rtas_test;

TEST_CASE("the debug messenger catches a provoked validation error") {
    auto& c = gpu();
    const int before = validation_message_count();
    expect_validation expect("VUID-VkBufferCreateInfo-size-00912");
    VkBufferCreateInfo bci{VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO};
    bci.size = 0; // invalid: size must be greater than 0
    bci.usage = VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
    VkBuffer b = VK_NULL_HANDLE;
    VkResult r = vkCreateBuffer(c.device, &bci, nullptr, &b);
    if (r == VK_SUCCESS && b != VK_NULL_HANDLE) vkDestroyBuffer(c.device, b, nullptr);
    CHECK(expect.matched() == 1);
    CHECK(validation_message_count() == before); // swallowed by the expectation, not counted as a failure
}

TEST_CASE("the device has the ray-tracing features rtas asked for") {
    auto& c = gpu();
    CHECK(c.features.supported);
    CHECK(c.features.missing_extensions.empty());
    CHECK(c.features.missing_features.empty());
    bool as = false, rq = false, dho = false;
    for (const char* e : c.features.extensions) {
        as |= std::strcmp(e, VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME) == 0;
        rq |= std::strcmp(e, VK_KHR_RAY_QUERY_EXTENSION_NAME) == 0;
        dho |= std::strcmp(e, VK_KHR_DEFERRED_HOST_OPERATIONS_EXTENSION_NAME) == 0;
    }
    CHECK(as);
    CHECK(rq);
    CHECK(dho);
    CHECK(c.features.as_properties.minAccelerationStructureScratchOffsetAlignment > 0);
    MESSAGE("device: " << c.device_name << ", scratch alignment "
                       << c.features.as_properties.minAccelerationStructureScratchOffsetAlignment);
}

namespace {
// A failing table for fault injection: hides one extension and reports a feature as absent.
PFN_vkEnumerateDeviceExtensionProperties real_enumerate = nullptr;
PFN_vkGetPhysicalDeviceFeatures2 real_features2 = nullptr;
const char* hidden_extension = nullptr;

VKAPI_ATTR VkResult VKAPI_CALL enumerate_hiding(VkPhysicalDevice pd, const char* layer, uint32_t* count,
                                                VkExtensionProperties* props) {
    uint32_t n = 0;
    real_enumerate(pd, layer, &n, nullptr);
    std::vector<VkExtensionProperties> all(n);
    real_enumerate(pd, layer, &n, all.data());
    std::vector<VkExtensionProperties> kept;
    for (auto& e : all)
        if (std::strcmp(e.extensionName, hidden_extension) != 0) kept.push_back(e);
    if (props == nullptr) { *count = static_cast<uint32_t>(kept.size()); return VK_SUCCESS; }
    const uint32_t m = std::min<uint32_t>(*count, static_cast<uint32_t>(kept.size()));
    std::memcpy(props, kept.data(), m * sizeof(VkExtensionProperties));
    *count = m;
    return m < kept.size() ? VK_INCOMPLETE : VK_SUCCESS;
}

VKAPI_ATTR void VKAPI_CALL features_without_bda(VkPhysicalDevice pd, VkPhysicalDeviceFeatures2* f) {
    real_features2(pd, f);
    for (auto* s = static_cast<VkBaseOutStructure*>(f->pNext); s; s = s->pNext)
        if (s->sType == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES)
            reinterpret_cast<VkPhysicalDeviceVulkan12Features*>(s)->bufferDeviceAddress = VK_FALSE;
}
} // namespace

TEST_CASE("query_features names each missing extension and feature") {
    auto& c = gpu();
    rtas::vk::dispatch d = c.d;
    real_enumerate = d.EnumerateDeviceExtensionProperties;
    real_features2 = d.GetPhysicalDeviceFeatures2;

    SUBCASE("missing VK_KHR_ray_query") {
        hidden_extension = VK_KHR_RAY_QUERY_EXTENSION_NAME;
        d.EnumerateDeviceExtensionProperties = enumerate_hiding;
        auto rep = rtas::vk::query_features(d, c.physical_device, {.ray_query = true});
        REQUIRE(rep);
        CHECK_FALSE(rep->supported);
        REQUIRE(rep->missing_extensions.size() == 1);
        CHECK(rep->missing_extensions[0] == VK_KHR_RAY_QUERY_EXTENSION_NAME);
        CHECK(rep->missing_features.size() == 1); // rayQuery cannot be queried without the extension
        CHECK(rep->message().find(VK_KHR_RAY_QUERY_EXTENSION_NAME) != std::string::npos);
        // Without ray query asked for, the same device is fine.
        auto rep2 = rtas::vk::query_features(d, c.physical_device, {.ray_query = false});
        REQUIRE(rep2);
        CHECK(rep2->supported);
    }
    SUBCASE("missing VK_KHR_acceleration_structure") {
        hidden_extension = VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME;
        d.EnumerateDeviceExtensionProperties = enumerate_hiding;
        auto rep = rtas::vk::query_features(d, c.physical_device);
        REQUIRE(rep);
        CHECK_FALSE(rep->supported);
        CHECK(rep->message().find("VK_KHR_acceleration_structure") != std::string::npos);
        CHECK(rep->message().find("accelerationStructure") != std::string::npos);
    }
    SUBCASE("missing bufferDeviceAddress") {
        d.GetPhysicalDeviceFeatures2 = features_without_bda;
        auto rep = rtas::vk::query_features(d, c.physical_device);
        REQUIRE(rep);
        CHECK_FALSE(rep->supported);
        CHECK(rep->missing_extensions.empty());
        REQUIRE(rep->missing_features.size() == 1);
        CHECK(rep->missing_features[0] == "VkPhysicalDeviceVulkan12Features.bufferDeviceAddress");
    }
}

TEST_CASE("feature_chain links the structs it was asked for") {
    auto chain = rtas::vk::make_feature_chain({.ray_query = true, .ray_tracing_pipeline = false});
    int tail_marker = 0;
    chain.link(&tail_marker);
    auto* s = static_cast<VkBaseOutStructure*>(chain.head());
    std::vector<VkStructureType> types;
    void* last_next = nullptr;
    while (s) {
        types.push_back(s->sType);
        last_next = s->pNext;
        if (s->pNext == static_cast<void*>(&tail_marker)) break;
        s = s->pNext;
    }
    CHECK(last_next == static_cast<void*>(&tail_marker));
    REQUIRE(types.size() == 3);
    CHECK(types[0] == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_FEATURES_KHR);
    CHECK(types[1] == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR);
    CHECK(types[2] == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES);
    CHECK(chain.acceleration_structure.accelerationStructure == VK_TRUE);
    CHECK(chain.vulkan12.bufferDeviceAddress == VK_TRUE);
    VkPhysicalDeviceVulkan12Features mine{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES};
    chain.apply_to(mine);
    CHECK(mine.bufferDeviceAddress == VK_TRUE);
}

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
