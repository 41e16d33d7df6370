#ifndef RTAS_VULKAN_DEBUG_NAMES_HPP
#define RTAS_VULKAN_DEBUG_NAMES_HPP

// Internal: names rtas's Vulkan objects for debuggers and validation messages (VK_EXT_debug_utils), through the
// optional dispatch entry SetDebugUtilsObjectNameEXT. When that entry is null (the extension is not enabled on the
// instance) nothing is called. Naming never fails an rtas call: the VkResult is ignored, as a name is only a
// diagnostic. Names longer than 127 bytes are cut (no allocation); the string need not be null-terminated.

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string_view>
#include <type_traits>

#include <vulkan/vulkan_core.h>

#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk::detail {

inline void set_object_name(const dispatch& d, VkObjectType type, std::uint64_t handle, std::string_view name) noexcept {
    if (d.SetDebugUtilsObjectNameEXT == nullptr || d.device == VK_NULL_HANDLE || handle == 0) return;
    char text[128];
    const std::size_t n = std::min(name.size(), sizeof(text) - 1);
    if (n != 0) std::memcpy(text, name.data(), n);
    text[n] = '\0';
    auto ni = make_info<VkDebugUtilsObjectNameInfoEXT>(VK_STRUCTURE_TYPE_DEBUG_UTILS_OBJECT_NAME_INFO_EXT);
    ni.objectType = type;
    ni.objectHandle = handle;
    ni.pObjectName = text;
    (void)d.SetDebugUtilsObjectNameEXT(d.device, &ni);
}

// A Vulkan handle as the uint64 objectHandle (non-dispatchable handles are pointers or uint64 by target).
template <class Handle>
std::uint64_t object_handle(Handle h) noexcept {
    if constexpr (std::is_pointer_v<Handle>) return static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(h));
    else return static_cast<std::uint64_t>(h);
}

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_DEBUG_NAMES_HPP
