#ifndef RTAS_VULKAN_DEVICE_LIMITS_HPP
#define RTAS_VULKAN_DEVICE_LIMITS_HPP

// The device properties rtas reads, through the dispatch table's GetPhysicalDeviceProperties2, the one place it is
// called:
//   query_device_limits                      VkPhysicalDeviceLimits (the allocator's nonCoherentAtomSize)
//   query_acceleration_structure_properties  VkPhysicalDeviceAccelerationStructurePropertiesKHR (a device with
//                                            VK_KHR_acceleration_structure)
//   query_surface_limits                     the limits for rtas::surface_validator (rtas/surface_validator.hpp):
//                                            the builder validates with them and the manager hands the same to the
//                                            cache, so one rule set decides at request time what the builder accepts

#include <cstddef>

#include <vulkan/vulkan_core.h>

#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

namespace detail {
// vkGetPhysicalDeviceProperties2 with `chain` (null, or one structure whose pNext is null) in its pNext. False, and
// nothing written, when the table lacks the function or the physical device.
inline bool physical_device_properties(const dispatch& d, VkPhysicalDeviceProperties2& props, void* chain) {
    if (d.GetPhysicalDeviceProperties2 == nullptr || d.physical_device == VK_NULL_HANDLE) return false;
    props = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
    props.pNext = chain;
    d.GetPhysicalDeviceProperties2(d.physical_device, &props);
    return true;
}
} // namespace detail

// The core limits; zeroed (unknown) when the table lacks the function or the physical device.
inline VkPhysicalDeviceLimits query_device_limits(const dispatch& d) {
    VkPhysicalDeviceProperties2 props{};
    return detail::physical_device_properties(d, props, nullptr) ? props.properties.limits : VkPhysicalDeviceLimits{};
}

// VkPhysicalDeviceAccelerationStructurePropertiesKHR (pNext null); zeroed (limits unknown) when the table lacks the
// function or the physical device.
inline VkPhysicalDeviceAccelerationStructurePropertiesKHR query_acceleration_structure_properties(const dispatch& d) {
    auto as_props = make_info<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR);
    VkPhysicalDeviceProperties2 props{};
    (void)detail::physical_device_properties(d, props, &as_props);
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
