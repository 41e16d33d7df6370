#ifndef RTAS_VULKAN_ACCELERATION_STRUCTURE_HPP
#define RTAS_VULKAN_ACCELERATION_STRUCTURE_HPP

// Internal: the one place rtas creates an acceleration structure. Allocates `size` bytes of
// memory_kind::acceleration_structure storage at acceleration_structure_alignment (VUID-VkAccelerationStructureCreateInfoKHR-offset-03734:
// offset a multiple of 256), creates the structure on it, names it `debug_name` when that is not empty (through
// the optional SetDebugUtilsObjectNameEXT, rtas/vulkan/debug_names.hpp) and reads its device address. On failure
// nothing is left allocated or created, and the error names `what`.

#include <string>
#include <string_view>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/allocator.hpp"
#include "rtas/vulkan/debug_names.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk::detail {

struct created_structure {
    VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
    allocation storage{};
    VkDeviceSize size = 0; // the size passed to vkCreateAccelerationStructureKHR
};

// Into `out`, written only on success (for a caller that keeps its results where they lie).
template <allocator A>
result<void> create_structure(const dispatch& d, A& alloc, VkDeviceSize size, VkAccelerationStructureTypeKHR type,
                              std::string_view what, std::string_view debug_name, created_structure& out) {
    auto mem = alloc.allocate({size, acceleration_structure_alignment, memory_kind::acceleration_structure});
    if (!mem) {
        rtas::error e = std::move(mem).error();
        e.message = std::string(what) + ": storage of " + std::to_string(size) + " bytes: " + e.message;
        return e;
    }
    auto ci = make_info<VkAccelerationStructureCreateInfoKHR>(VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_CREATE_INFO_KHR);
    ci.buffer = mem->buffer;
    ci.offset = mem->offset;
    ci.size = size;
    ci.type = type;
    VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
    if (VkResult r = d.CreateAccelerationStructureKHR(d.device, &ci, d.allocation_callbacks, &handle); r != VK_SUCCESS) {
        alloc.free(*mem);
        return make_vk_error(r, std::string(what) + ": vkCreateAccelerationStructureKHR failed");
    }
    if (!debug_name.empty()) set_object_name(d, VK_OBJECT_TYPE_ACCELERATION_STRUCTURE_KHR, object_handle(handle), debug_name);
    auto ai = make_info<VkAccelerationStructureDeviceAddressInfoKHR>(
        VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_DEVICE_ADDRESS_INFO_KHR);
    ai.accelerationStructure = handle;
    out.handle = handle;
    out.address = d.GetAccelerationStructureDeviceAddressKHR(d.device, &ai);
    out.storage = *mem;
    out.size = size;
    return {};
}

template <allocator A>
result<created_structure> create_structure(const dispatch& d, A& alloc, VkDeviceSize size,
                                           VkAccelerationStructureTypeKHR type, std::string_view what,
                                           std::string_view debug_name = {}) {
    created_structure out{};
    if (auto c = create_structure(d, alloc, size, type, what, debug_name, out); !c) return std::move(c).error();
    return out;
}

} // namespace rtas::vk::detail

#endif
