#ifndef RTAS_VULKAN_DISPATCH_HPP
#define RTAS_VULKAN_DISPATCH_HPP

// The only route by which rtas calls Vulkan: a table of function pointers loaded through vkGetInstanceProcAddr /
// vkGetDeviceProcAddr, in the manner of VMA's VmaVulkanFunctions. rtas never calls a global prototype and the
// rtas::rtas target links no loader, so it works with volk (pass volk's vkGetInstanceProcAddr) and with the plain
// loader (pass &vkGetInstanceProcAddr) alike. Tests may overwrite entries to count calls or inject failures.
//
// Include volk.h (or vulkan.h) before any rtas header when you use volk: rtas only includes vulkan_core.h.

#include <cstdint>
#include <string>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"

namespace rtas::vk {

// A zeroed Vulkan struct with its sType set: `auto x = make_info<VkBufferCreateInfo>(VK_STRUCTURE_TYPE_...)`.
// (The `T x{sType}` idiom trips -Wmissing-field-initializers in engines that build with -Wextra.)
template <class T>
constexpr T make_info(VkStructureType type) noexcept {
    T t{};
    t.sType = type;
    return t;
}

// Instance-level functions rtas uses: feature, property and format queries, memory types, memory budgets
// (GetPhysicalDeviceMemoryProperties2 with VK_EXT_memory_budget), queue families' timestamp bits.
#define RTAS_VK_INSTANCE_FUNCTIONS(X)                                                                             \
    X(GetPhysicalDeviceProperties2)                                                                               \
    X(GetPhysicalDeviceFeatures2)                                                                                 \
    X(GetPhysicalDeviceFormatProperties)                                                                          \
    X(GetPhysicalDeviceMemoryProperties)                                                                          \
    X(GetPhysicalDeviceMemoryProperties2)                                                                         \
    X(GetPhysicalDeviceQueueFamilyProperties)                                                                     \
    X(EnumerateDeviceExtensionProperties)

// Device-level functions rtas calls (Vulkan 1.2 core + VK_KHR_acceleration_structure): exactly these, so a driver
// that lacks one fails load_dispatch. Nothing that submits, waits or idles: rtas only records commands.
#define RTAS_VK_DEVICE_FUNCTIONS(X)                                                                               \
    X(CreateBuffer)                                                                                               \
    X(DestroyBuffer)                                                                                              \
    X(GetBufferMemoryRequirements)                                                                                \
    X(AllocateMemory)                                                                                             \
    X(FreeMemory)                                                                                                 \
    X(BindBufferMemory)                                                                                           \
    X(MapMemory)                                                                                                  \
    X(UnmapMemory)                                                                                                \
    X(FlushMappedMemoryRanges)                                                                                    \
    X(GetBufferDeviceAddress)                                                                                     \
    X(CreateQueryPool)                                                                                            \
    X(DestroyQueryPool)                                                                                           \
    X(GetQueryPoolResults)                                                                                        \
    X(CmdResetQueryPool)                                                                                          \
    X(CmdPipelineBarrier)                                                                                         \
    X(CmdWriteTimestamp)                                                                                          \
    X(CmdCopyBuffer)                                                                                              \
    X(CmdFillBuffer)                                                                                              \
    X(UpdateDescriptorSets)                                                                                       \
    X(CreateAccelerationStructureKHR)                                                                             \
    X(DestroyAccelerationStructureKHR)                                                                            \
    X(GetAccelerationStructureBuildSizesKHR)                                                                      \
    X(GetAccelerationStructureDeviceAddressKHR)                                                                   \
    X(CmdBuildAccelerationStructuresKHR)                                                                          \
    X(CmdCopyAccelerationStructureKHR)                                                                            \
    X(CmdWriteAccelerationStructuresPropertiesKHR)

// Loaded when present, null otherwise (load_dispatch never fails for them): callers check before use.
// SetDebugUtilsObjectNameEXT: VK_EXT_debug_utils enabled on the instance; rtas names its objects through
// detail::set_object_name (rtas/vulkan/debug_names.hpp), which does nothing while it is null.
#define RTAS_VK_OPTIONAL_DEVICE_FUNCTIONS(X)                                                                      \
    X(SetDebugUtilsObjectNameEXT)

// The function table. Plain data: copy it freely; it must outlive every rtas object created with it (they keep
// a pointer). Not thread-safe to modify while in use.
struct dispatch {
    VkInstance instance = VK_NULL_HANDLE;
    VkPhysicalDevice physical_device = VK_NULL_HANDLE;
    VkDevice device = VK_NULL_HANDLE;
    const VkAllocationCallbacks* allocation_callbacks = nullptr;

#define RTAS_VK_DECLARE(name) PFN_vk##name name = nullptr;
    RTAS_VK_INSTANCE_FUNCTIONS(RTAS_VK_DECLARE)
    RTAS_VK_DEVICE_FUNCTIONS(RTAS_VK_DECLARE)
    RTAS_VK_OPTIONAL_DEVICE_FUNCTIONS(RTAS_VK_DECLARE)
#undef RTAS_VK_DECLARE
};

// What load_dispatch needs. get_device_proc_addr may be null: it is then fetched through get_instance_proc_addr.
struct dispatch_create_info {
    VkInstance instance = VK_NULL_HANDLE;
    VkPhysicalDevice physical_device = VK_NULL_HANDLE;
    VkDevice device = VK_NULL_HANDLE;
    PFN_vkGetInstanceProcAddr get_instance_proc_addr = nullptr;
    PFN_vkGetDeviceProcAddr get_device_proc_addr = nullptr;
    const VkAllocationCallbacks* allocation_callbacks = nullptr;
};

// Loads every function rtas uses. Fails with errc::missing_extension naming the first function the driver did not
// return (typically: VK_KHR_acceleration_structure was not enabled on the device).
inline result<dispatch> load_dispatch(const dispatch_create_info& info) {
    if (info.instance == VK_NULL_HANDLE || info.physical_device == VK_NULL_HANDLE || info.device == VK_NULL_HANDLE)
        return make_error(errc::invalid_argument, "load_dispatch: instance, physical_device and device are required");
    if (info.get_instance_proc_addr == nullptr)
        return make_error(errc::invalid_argument, "load_dispatch: get_instance_proc_addr is required");

    PFN_vkGetDeviceProcAddr gdpa = info.get_device_proc_addr;
    if (gdpa == nullptr)
        gdpa = reinterpret_cast<PFN_vkGetDeviceProcAddr>(info.get_instance_proc_addr(info.instance, "vkGetDeviceProcAddr"));
    if (gdpa == nullptr) return make_error(errc::vulkan_error, "load_dispatch: vkGetDeviceProcAddr not found");

    dispatch d{};
    d.instance = info.instance;
    d.physical_device = info.physical_device;
    d.device = info.device;
    d.allocation_callbacks = info.allocation_callbacks;
    const char* missing = nullptr;
#define RTAS_VK_LOAD_INSTANCE(name)                                                                               \
    d.name = reinterpret_cast<PFN_vk##name>(info.get_instance_proc_addr(info.instance, "vk" #name));             \
    if (d.name == nullptr && missing == nullptr) missing = "vk" #name;
#define RTAS_VK_LOAD_DEVICE(name)                                                                                 \
    d.name = reinterpret_cast<PFN_vk##name>(gdpa(info.device, "vk" #name));                                       \
    if (d.name == nullptr && missing == nullptr) missing = "vk" #name;
#define RTAS_VK_LOAD_OPTIONAL(name) d.name = reinterpret_cast<PFN_vk##name>(gdpa(info.device, "vk" #name));
    RTAS_VK_INSTANCE_FUNCTIONS(RTAS_VK_LOAD_INSTANCE)
    RTAS_VK_DEVICE_FUNCTIONS(RTAS_VK_LOAD_DEVICE)
    RTAS_VK_OPTIONAL_DEVICE_FUNCTIONS(RTAS_VK_LOAD_OPTIONAL)
#undef RTAS_VK_LOAD_INSTANCE
#undef RTAS_VK_LOAD_DEVICE
#undef RTAS_VK_LOAD_OPTIONAL
    if (missing != nullptr)
        return make_error(errc::missing_extension,
                          std::string("load_dispatch: the driver returned no ") + missing +
                              " (is VK_KHR_acceleration_structure enabled on the device, with Vulkan 1.2?)");
    return d;
}

// The instance-level part alone, for feature queries before a device exists.
inline result<dispatch> load_instance_dispatch(VkInstance instance, VkPhysicalDevice physical_device,
                                               PFN_vkGetInstanceProcAddr get_instance_proc_addr) {
    if (instance == VK_NULL_HANDLE || get_instance_proc_addr == nullptr)
        return make_error(errc::invalid_argument, "load_instance_dispatch: instance and get_instance_proc_addr are required");
    dispatch d{};
    d.instance = instance;
    d.physical_device = physical_device;
    const char* missing = nullptr;
#define RTAS_VK_LOAD_INSTANCE(name)                                                                               \
    d.name = reinterpret_cast<PFN_vk##name>(get_instance_proc_addr(instance, "vk" #name));                       \
    if (d.name == nullptr && missing == nullptr) missing = "vk" #name;
    RTAS_VK_INSTANCE_FUNCTIONS(RTAS_VK_LOAD_INSTANCE)
#undef RTAS_VK_LOAD_INSTANCE
    if (missing != nullptr)
        return make_error(errc::unsupported, std::string("load_instance_dispatch: no ") + missing + " (Vulkan 1.1 or later needed)");
    return d;
}

namespace detail {
// rtas::detail::owned_state's release for a state that owns one query pool (members `d`, the dispatch table, and
// `pool`): destroys the pool (the compaction-size queries', the GPU timer's).
struct release_query_pool {
    template <class State>
    void operator()(State& s) const noexcept {
        if (s.d != nullptr && s.pool != VK_NULL_HANDLE) s.d->DestroyQueryPool(s.d->device, s.pool, s.d->allocation_callbacks);
    }
};
} // namespace detail

} // namespace rtas::vk

#endif // RTAS_VULKAN_DISPATCH_HPP
