// rtas/vulkan/features.hpp: what the seed enabled, as a library: extensions, the pNext chain, and a report that
// names what is missing (proved with a dispatch table that hides an extension or a feature of the real device).
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <algorithm>
#include <cstring>
#include <vector>

using namespace rtas_test;

TEST_CASE("the device has the ray-tracing features rtas asked for") {
    auto& c = gpu();
    CHECK(c.features.supported);
    CHECK(c.features.missing_extensions.empty());
    CHECK(c.features.missing_features.empty());
    bool as = false, rq = false, rtp = false, dho = false;
    for (const char* e : c.features.extensions) {
        as |= std::strcmp(e, VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME) == 0;
        rq |= std::strcmp(e, VK_KHR_RAY_QUERY_EXTENSION_NAME) == 0;
        rtp |= std::strcmp(e, VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME) == 0;
        dho |= std::strcmp(e, VK_KHR_DEFERRED_HOST_OPERATIONS_EXTENSION_NAME) == 0;
    }
    CHECK(as);
    // Ray query where the device has it (lavapipe), the pipeline where it has that (lavapipe, the NVIDIA H100/H200,
    // which has no VK_KHR_ray_query): the extensions enabled are what the fixture asked for and got.
    CHECK(rq == c.ray_query);
    CHECK(rtp == c.ray_tracing_pipeline);
    CHECK((rq || rtp));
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
const char* hidden_extension2 = "";

VKAPI_ATTR VkResult VKAPI_CALL enumerate_hiding(VkPhysicalDevice pd, const char* layer, uint32_t* count,
                                                VkExtensionProperties* props) {
    uint32_t n = 0;
    real_enumerate(pd, layer, &n, nullptr);
    std::vector<VkExtensionProperties> all(n);
    real_enumerate(pd, layer, &n, all.data());
    std::vector<VkExtensionProperties> kept;
    for (auto& e : all)
        if (std::strcmp(e.extensionName, hidden_extension) != 0 && std::strcmp(e.extensionName, hidden_extension2) != 0)
            kept.push_back(e);
    if (props == nullptr) { *count = static_cast<uint32_t>(kept.size()); return VK_SUCCESS; }
    const uint32_t m = std::min<uint32_t>(*count, static_cast<uint32_t>(kept.size()));
    std::memcpy(props, kept.data(), m * sizeof(VkExtensionProperties));
    *count = m;
    return m < kept.size() ? VK_INCOMPLETE : VK_SUCCESS;
}

// Records the sTypes chained into vkGetPhysicalDeviceProperties2 (a struct of a hidden extension must not be).
PFN_vkGetPhysicalDeviceProperties2 real_properties2 = nullptr;
std::vector<VkStructureType> properties_chain;
VKAPI_ATTR void VKAPI_CALL properties_recording(VkPhysicalDevice pd, VkPhysicalDeviceProperties2* p) {
    for (auto* s = static_cast<const VkBaseOutStructure*>(p->pNext); s; s = s->pNext) properties_chain.push_back(s->sType);
    real_properties2(pd, p);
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
    SUBCASE("without VK_KHR_acceleration_structure its properties struct is never chained") {
        hidden_extension = VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME;
        d.EnumerateDeviceExtensionProperties = enumerate_hiding;
        real_properties2 = d.GetPhysicalDeviceProperties2;
        d.GetPhysicalDeviceProperties2 = properties_recording;
        properties_chain.clear();
        auto rep = rtas::vk::query_features(d, c.physical_device);
        REQUIRE(rep);
        CHECK_FALSE(rep->supported);
        CHECK(std::find(properties_chain.begin(), properties_chain.end(),
                        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR) == properties_chain.end());
        CHECK(rep->as_properties.maxGeometryCount == 0);
        CHECK(rep->api_version != 0);
        // With the extension present it is chained and filled.
        d.EnumerateDeviceExtensionProperties = real_enumerate;
        properties_chain.clear();
        auto full = rtas::vk::query_features(d, c.physical_device);
        REQUIRE(full);
        CHECK(std::find(properties_chain.begin(), properties_chain.end(),
                        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR) != properties_chain.end());
        CHECK(full->as_properties.maxGeometryCount > 0);
    }
    SUBCASE("missing bufferDeviceAddress") {
        d.GetPhysicalDeviceFeatures2 = features_without_bda;
        // Asks for what the device has (the default request names ray query, which the NVIDIA H100/H200 lacks):
        // bufferDeviceAddress is then the one thing missing.
        auto rep = rtas::vk::query_features(d, c.physical_device,
                                            {.ray_query = c.ray_query, .ray_tracing_pipeline = c.ray_tracing_pipeline});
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

TEST_CASE("feature_chain::head() without link() still chains every struct (the engine skipped the optional link)") {
    auto chain = rtas::vk::make_feature_chain({.ray_query = true, .ray_tracing_pipeline = false});
    std::vector<VkStructureType> types;
    for (auto* s = static_cast<VkBaseOutStructure*>(chain.head()); s != nullptr; s = s->pNext) types.push_back(s->sType);
    REQUIRE(types.size() == 3); // was 1: the acceleration-structure struct alone, ray query and 1.2 features left off
    CHECK(types[1] == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR);
    CHECK(types[2] == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES);
    // Until link(), every head() links anew: a switch turned off after a query, or a copy, gets its own chain.
    chain.include_ray_query = false;
    auto* first = static_cast<VkBaseOutStructure*>(chain.head());
    REQUIRE(first->pNext != nullptr);
    CHECK(first->pNext->sType == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES);
    rtas::vk::feature_chain copy = chain;
    CHECK(static_cast<VkBaseOutStructure*>(copy.head())->pNext == reinterpret_cast<VkBaseOutStructure*>(&copy.vulkan12));
    // An explicit link() afterwards still appends the engine's chain.
    int tail_marker = 0;
    chain.link(&tail_marker);
    CHECK(chain.vulkan12.pNext == static_cast<void*>(&tail_marker));
}

TEST_CASE("with neither ray query nor the RT pipeline asked for, query_features picks one (VUID-03617)") {
    auto& c = gpu();
    rtas::vk::dispatch d = c.d;
    real_enumerate = d.EnumerateDeviceExtensionProperties;
    auto has = [](const rtas::vk::feature_report& r, const char* ext) {
        return std::any_of(r.extensions.begin(), r.extensions.end(), [&](const char* e) { return std::strcmp(e, ext) == 0; });
    };
    SUBCASE("the pipeline when the device has it") {
        auto rep = rtas::vk::query_features(d, c.physical_device, {.ray_query = false});
        REQUIRE(rep);
        CHECK(rep->supported);
        CHECK(rep->ray_tracing_pipeline);
        CHECK_FALSE(rep->ray_query);
        CHECK(has(*rep, VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME));
        auto chain = rtas::vk::make_feature_chain(*rep);
        CHECK(chain.include_ray_tracing_pipeline);
        CHECK(chain.ray_tracing_pipeline.rayTracingPipeline == VK_TRUE);
        CHECK_FALSE(chain.include_ray_query);
    }
    SUBCASE("ray query when the pipeline is missing") {
        // Skipped by name where the device has no ray query (the NVIDIA H100/H200). Not by an early return: doctest
        // would then never reach the next subcase and not run it.
        if (require_ray_query("test_features: ray query when the pipeline is missing")) {
            hidden_extension = VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME;
            hidden_extension2 = "";
            d.EnumerateDeviceExtensionProperties = enumerate_hiding;
            auto rep = rtas::vk::query_features(d, c.physical_device, {.ray_query = false});
            REQUIRE(rep);
            CHECK(rep->supported);
            CHECK(rep->ray_query);
            CHECK(has(*rep, VK_KHR_RAY_QUERY_EXTENSION_NAME));
            CHECK(rtas::vk::make_feature_chain(*rep).ray_query.rayQuery == VK_TRUE);
        }
    }
    SUBCASE("reported missing when the device has neither") {
        hidden_extension = VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME;
        hidden_extension2 = VK_KHR_RAY_QUERY_EXTENSION_NAME;
        d.EnumerateDeviceExtensionProperties = enumerate_hiding;
        auto rep = rtas::vk::query_features(d, c.physical_device, {.ray_query = false});
        REQUIRE(rep);
        CHECK_FALSE(rep->supported);
        CHECK(rep->message().find("VUID-03617") != std::string::npos);
    }
    hidden_extension2 = "";
}
