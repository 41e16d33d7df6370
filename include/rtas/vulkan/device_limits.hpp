#ifndef RTAS_VULKAN_DEVICE_LIMITS_HPP
#define RTAS_VULKAN_DEVICE_LIMITS_HPP

// The device limits the BLAS pieces read, through the dispatch table (instance functions and a device with
// VK_KHR_acceleration_structure):
//   query_acceleration_structure_properties  VkPhysicalDeviceAccelerationStructurePropertiesKHR
//   query_surface_limits                     the limits for rtas::surface_validator (rtas/surface_validator.hpp):
//                                            the builder validates with them and the manager hands the same to the
//                                            cache, so one rule set decides at request time what the builder accepts

#include <cstddef>

#include <vulkan/vulkan_core.h>

#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// vkGetPhysicalDeviceProperties2 with VkPhysicalDeviceAccelerationStructurePropertiesKHR chained; returns the latter
// (pNext null). A table without the function or the physical device gives the struct zeroed (limits unknown).
inline VkPhysicalDeviceAccelerationStructurePropertiesKHR query_acceleration_structure_properties(const dispatch& d) {
    auto as_props = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);
    if (d.GetPhysicalDeviceProperties2 == nullptr || d.physical_device == VK_NULL_HANDLE) return as_props;
    auto props = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
    props.pNext = &as_props;
    d.GetPhysicalDeviceProperties2(d.physical_device, &props);
    as_props.pNext = nullptr;
    return as_props;
}

// The device's limits for rtas::surface_validator: maxGeometryCount and maxPrimitiveCount of
// VkPhysicalDeviceAccelerationStructurePropertiesKHR, the mandatory vertex formats, and every other format of
// rtas::vertex_formats whose vkGetPhysicalDeviceFormatProperties bufferFeatures include
// VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR. Needs the instance functions of `d` and a device
// with VK_KHR_acceleration_structure.
inline surface_limits query_surface_limits(const dispatch& d) {
    const auto as_props = query_acceleration_structure_properties(d);
    surface_limits l;
    l.max_geometry_count = as_props.maxGeometryCount;
    l.max_primitive_count = as_props.maxPrimitiveCount;
    l.vertex_format_mask = mandatory_vertex_formats();
    for (std::size_t i = 0; i < vertex_formats.size(); ++i) {
        if (vertex_formats[i].mandatory) continue;
        VkFormatProperties fp{};
        d.GetPhysicalDeviceFormatProperties(d.physical_device, vertex_formats[i].format, &fp);
        if ((fp.bufferFeatures & VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR) != 0)
            l.vertex_format_mask |= 1u << i;
    }
    return l;
}

} // namespace rtas::vk

#endif // RTAS_VULKAN_DEVICE_LIMITS_HPP
