#ifndef RTAS_VULKAN_FEATURES_HPP
#define RTAS_VULKAN_FEATURES_HPP

// Device feature and extension enablement, as a library step of the engine's device creation:
// which extensions to enable, a pNext chain of feature structs to append to VkDeviceCreateInfo, and a report that
// names each missing extension or feature. Vulkan 1.2 is the minimum; nothing here needs 1.3.

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// What the engine wants. Acceleration structures and buffer device address are always required, and so is one of
// rayQuery or rayTracingPipeline: Vulkan allows acceleration-structure commands only with one of them enabled
// (VUID-vkGetAccelerationStructureBuildSizesKHR-rayTracingPipeline-03617). With neither requested (a device that
// only builds, like an NVIDIA H200, which has no ray query), query_features picks the one the device has.
struct feature_request {
    bool ray_query = true;                   // VK_KHR_ray_query + rayQuery (ray-query shadows)
    bool ray_tracing_pipeline = false;       // VK_KHR_ray_tracing_pipeline + rayTracingPipeline
    bool update_after_bind = false;          // descriptorBindingAccelerationStructureUpdateAfterBind
};

// The outcome of query_features. `supported` is true when nothing required is missing. `extensions` lists what to
// put in VkDeviceCreateInfo::ppEnabledExtensionNames (pointers to static strings). Feature names are spelled as
// in the Vulkan spec (struct.member).
struct feature_report {
    // Not an aggregate (so `make_feature_chain({.ray_query = true})` means a feature_request); made by query_features.
    feature_report() = default;

    bool supported = false;
    std::uint32_t api_version = 0;
    std::vector<const char*> extensions;
    std::vector<std::string> missing_extensions;
    std::vector<std::string> missing_features;
    bool ray_query = false;            // rayQuery will be enabled (asked for, or picked when neither was)
    bool ray_tracing_pipeline = false; // rayTracingPipeline will be enabled (likewise)
    // Zeroed when the device lacks VK_KHR_acceleration_structure (the struct is then not queried).
    VkPhysicalDeviceAccelerationStructurePropertiesKHR as_properties = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);

    // One line for people: "missing: VK_KHR_ray_query, VkPhysicalDeviceRayQueryFeaturesKHR.rayQuery".
    std::string message() const {
        if (supported) return "all required ray-tracing extensions and features are present";
        std::string m = "missing:";
        const char* sep = " ";
        for (const auto& e : missing_extensions) { m += sep; m += e; sep = ", "; }
        for (const auto& f : missing_features) { m += sep; m += f; sep = ", "; }
        return m;
    }
};

// Feature structs to enable, chained together. Append with `chain.link(existing_pNext)` and put `chain.head()`
// into VkDeviceCreateInfo::pNext (or into VkPhysicalDeviceFeatures2::pNext); until link() is called, head() links
// the chain itself on every call (with nothing after it), so skipping link() never leaves the structs after the
// first one out of the device's features. If the engine already chains a
// VkPhysicalDeviceVulkan12Features, set `include_vulkan12 = false` before link() and call apply_to() on it instead:
// Vulkan forbids both it and VkPhysicalDeviceBufferDeviceAddressFeatures in one chain. The object must stay alive
// (and not move after link()) until vkCreateDevice returns.
struct feature_chain {
    VkPhysicalDeviceAccelerationStructureFeaturesKHR acceleration_structure = make_info<VkPhysicalDeviceAccelerationStructureFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_FEATURES_KHR);
    VkPhysicalDeviceRayQueryFeaturesKHR ray_query = make_info<VkPhysicalDeviceRayQueryFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR);
    VkPhysicalDeviceRayTracingPipelineFeaturesKHR ray_tracing_pipeline = make_info<VkPhysicalDeviceRayTracingPipelineFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_FEATURES_KHR);
    VkPhysicalDeviceVulkan12Features vulkan12 = make_info<VkPhysicalDeviceVulkan12Features>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES);
    bool include_vulkan12 = true;
    bool include_ray_query = true;
    bool include_ray_tracing_pipeline = false;
    bool linked = false; // set by link(): head() then keeps that chain

    // Links the structs in order, the last one pointing at `next`. Returns head().
    void* link(void* next = nullptr) {
        linked = true;
        return link_to(next);
    }
    // The first struct. Until link() is called it links the chain anew on every call (with nothing after it), so
    // the include_* switches and the object's address at that call are what the chain holds.
    void* head() {
        if (!linked) (void)link_to(nullptr);
        return &acceleration_structure;
    }

    // Sets the Vulkan 1.2 features rtas needs on the engine's own struct.
    void apply_to(VkPhysicalDeviceVulkan12Features& f) const {
        f.bufferDeviceAddress = VK_TRUE;
    }

private:
    void* link_to(void* next) {
        void* p = next;
        if (include_vulkan12) { vulkan12.pNext = p; p = &vulkan12; }
        if (include_ray_tracing_pipeline) { ray_tracing_pipeline.pNext = p; p = &ray_tracing_pipeline; }
        if (include_ray_query) { ray_query.pNext = p; p = &ray_query; }
        acceleration_structure.pNext = p;
        return &acceleration_structure;
    }
};

namespace detail {
inline bool has_extension(const std::vector<VkExtensionProperties>& list, const char* name) {
    for (const auto& e : list)
        if (std::strcmp(e.extensionName, name) == 0) return true;
    return false;
}
} // namespace detail

// Queries `physical_device` through the instance-level part of `d` and fills `report`. Needs only the instance
// functions of the table (load_instance_dispatch). Fails only on a Vulkan error; a missing feature is reported in
// feature_report, not as an error.
inline result<feature_report> query_features(const dispatch& d, VkPhysicalDevice physical_device,
                                             const feature_request& request = {}) {
    feature_report report{};
    if (physical_device == VK_NULL_HANDLE)
        return make_error(errc::invalid_argument, "query_features: physical_device is null");

    std::uint32_t count = 0;
    VkResult r = d.EnumerateDeviceExtensionProperties(physical_device, nullptr, &count, nullptr);
    if (r != VK_SUCCESS) return make_vk_error(r, "vkEnumerateDeviceExtensionProperties failed");
    std::vector<VkExtensionProperties> available(count);
    r = d.EnumerateDeviceExtensionProperties(physical_device, nullptr, &count, available.data());
    if (r != VK_SUCCESS && r != VK_INCOMPLETE) return make_vk_error(r, "vkEnumerateDeviceExtensionProperties failed");
    available.resize(count);

    // The acceleration-structure properties struct is chained only when the extension exists: chaining an
    // unsupported extension's struct is invalid usage (VUID-VkPhysicalDeviceProperties2-pNext-pNext), on exactly
    // the devices this report exists to diagnose. Without it, as_properties stays zeroed.
    VkPhysicalDeviceProperties2 props = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
    if (detail::has_extension(available, VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME)) props.pNext = &report.as_properties;
    d.GetPhysicalDeviceProperties2(physical_device, &props);
    report.as_properties.pNext = nullptr;
    report.api_version = props.properties.apiVersion;

    if (VK_API_VERSION_MAJOR(report.api_version) == 1 && VK_API_VERSION_MINOR(report.api_version) < 2)
        report.missing_features.push_back("Vulkan 1.2 (device reports " +
                                          std::to_string(VK_API_VERSION_MAJOR(report.api_version)) + "." +
                                          std::to_string(VK_API_VERSION_MINOR(report.api_version)) + ")");

    auto want = [&](const char* name, bool required) {
        if (detail::has_extension(available, name)) report.extensions.push_back(name);
        else if (required) report.missing_extensions.emplace_back(name);
    };
    want(VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME, true);
    // VK_KHR_acceleration_structure depends on VK_KHR_deferred_host_operations: both are enabled together.
    want(VK_KHR_DEFERRED_HOST_OPERATIONS_EXTENSION_NAME, true);
    if (request.ray_query) want(VK_KHR_RAY_QUERY_EXTENSION_NAME, true);
    if (request.ray_tracing_pipeline) want(VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME, true);

    VkPhysicalDeviceAccelerationStructureFeaturesKHR as = make_info<VkPhysicalDeviceAccelerationStructureFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_FEATURES_KHR);
    VkPhysicalDeviceRayQueryFeaturesKHR rq = make_info<VkPhysicalDeviceRayQueryFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR);
    VkPhysicalDeviceRayTracingPipelineFeaturesKHR rtp = make_info<VkPhysicalDeviceRayTracingPipelineFeaturesKHR>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_FEATURES_KHR);
    VkPhysicalDeviceVulkan12Features v12 = make_info<VkPhysicalDeviceVulkan12Features>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES);
    // Only chain structs of extensions that exist: querying an unsupported extension's struct is invalid usage.
    void* chain = &v12;
    if (detail::has_extension(available, VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME)) { rtp.pNext = chain; chain = &rtp; }
    if (detail::has_extension(available, VK_KHR_RAY_QUERY_EXTENSION_NAME)) { rq.pNext = chain; chain = &rq; }
    if (detail::has_extension(available, VK_KHR_ACCELERATION_STRUCTURE_EXTENSION_NAME)) { as.pNext = chain; chain = &as; }
    VkPhysicalDeviceFeatures2 f2 = make_info<VkPhysicalDeviceFeatures2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2);
    f2.pNext = chain;
    d.GetPhysicalDeviceFeatures2(physical_device, &f2);

    auto need = [&](VkBool32 v, const char* name) { if (!v) report.missing_features.emplace_back(name); };
    need(as.accelerationStructure, "VkPhysicalDeviceAccelerationStructureFeaturesKHR.accelerationStructure");
    need(v12.bufferDeviceAddress, "VkPhysicalDeviceVulkan12Features.bufferDeviceAddress");
    if (request.ray_query) need(rq.rayQuery, "VkPhysicalDeviceRayQueryFeaturesKHR.rayQuery");
    if (request.ray_tracing_pipeline)
        need(rtp.rayTracingPipeline, "VkPhysicalDeviceRayTracingPipelineFeaturesKHR.rayTracingPipeline");
    report.ray_query = request.ray_query && rq.rayQuery;
    report.ray_tracing_pipeline = request.ray_tracing_pipeline && rtp.rayTracingPipeline;
    if (!request.ray_query && !request.ray_tracing_pipeline) {
        // Neither asked for: acceleration structures still need one of them enabled (VUID-03617).
        if (rtp.rayTracingPipeline) {
            report.ray_tracing_pipeline = true;
            report.extensions.push_back(VK_KHR_RAY_TRACING_PIPELINE_EXTENSION_NAME);
        } else if (rq.rayQuery) {
            report.ray_query = true;
            report.extensions.push_back(VK_KHR_RAY_QUERY_EXTENSION_NAME);
        } else {
            report.missing_features.emplace_back(
                "VkPhysicalDeviceRayQueryFeaturesKHR.rayQuery or VkPhysicalDeviceRayTracingPipelineFeaturesKHR."
                "rayTracingPipeline (acceleration-structure commands need one, VUID-03617)");
        }
    }
    if (request.update_after_bind)
        need(as.descriptorBindingAccelerationStructureUpdateAfterBind,
             "VkPhysicalDeviceAccelerationStructureFeaturesKHR.descriptorBindingAccelerationStructureUpdateAfterBind");

    report.supported = report.missing_extensions.empty() && report.missing_features.empty();
    return report;
}

// The feature structs to chain for `request`. Only what was asked is switched on. The result is not yet linked:
// call link(next) once it sits at its final address (linking stores pointers into the object). Asking for neither
// ray_query nor ray_tracing_pipeline enables neither, which leaves acceleration-structure commands invalid: use the
// overload below, which takes what query_features picked.
inline feature_chain make_feature_chain(const feature_request& request = {}) {
    feature_chain c{};
    c.acceleration_structure.accelerationStructure = VK_TRUE;
    c.acceleration_structure.descriptorBindingAccelerationStructureUpdateAfterBind =
        request.update_after_bind ? VK_TRUE : VK_FALSE;
    c.include_ray_query = request.ray_query;
    c.ray_query.rayQuery = request.ray_query ? VK_TRUE : VK_FALSE;
    c.include_ray_tracing_pipeline = request.ray_tracing_pipeline;
    c.ray_tracing_pipeline.rayTracingPipeline = request.ray_tracing_pipeline ? VK_TRUE : VK_FALSE;
    c.vulkan12.bufferDeviceAddress = VK_TRUE;
    return c;
}

// The feature structs for a supported report: ray query and the ray-tracing pipeline as query_features decided
// (asked for, or the one picked when neither was), the rest as requested. Not yet linked (see above).
inline feature_chain make_feature_chain(const feature_report& report, const feature_request& request = {}) {
    feature_request r = request;
    r.ray_query = report.ray_query;
    r.ray_tracing_pipeline = report.ray_tracing_pipeline;
    return make_feature_chain(r);
}

} // namespace rtas::vk

#endif // RTAS_VULKAN_FEATURES_HPP
