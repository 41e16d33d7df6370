#include "rtas_support/vk_support.hpp"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <utility>

namespace rtas_support {
namespace {

using rtas::vk::make_info;

constexpr const char* validation_layer = "VK_LAYER_KHRONOS_validation";

VKAPI_ATTR VkBool32 VKAPI_CALL on_debug_message(VkDebugUtilsMessageSeverityFlagBitsEXT severity,
                                                VkDebugUtilsMessageTypeFlagsEXT,
                                                const VkDebugUtilsMessengerCallbackDataEXT* data, void* user) {
    if (severity < VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT) return VK_FALSE;
    auto* s = static_cast<messenger_state*>(user);
    const char* text = data != nullptr && data->pMessage != nullptr ? data->pMessage : "(no message)";
    ++s->messages;
    if (s->on_message != nullptr) s->on_message(severity, text, s->user);
    else
        std::fprintf(stderr, "VALIDATION %s: %s\n",
                     severity >= VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT ? "ERROR" : "WARNING", text);
    return VK_FALSE;
}

rtas::error vk_failure(VkResult r, const char* what) {
    return rtas::make_vk_error(r, std::string(what) + " failed: VkResult " + std::to_string(static_cast<int>(r)));
}

} // namespace

// ---- instance ----

rtas::result<instance> create_instance(const instance_create_info& info) {
    if (info.get_instance_proc_addr == nullptr)
        return rtas::make_error(rtas::errc::invalid_argument, "create_instance: get_instance_proc_addr is required");
    instance inst;
    inst.get_instance_proc_addr = info.get_instance_proc_addr;
    const auto gipa = info.get_instance_proc_addr;
#define RTAS_SUPPORT_LOAD_GLOBAL(name) inst.fn.name = reinterpret_cast<PFN_vk##name>(gipa(VK_NULL_HANDLE, "vk" #name));
    RTAS_SUPPORT_GLOBAL_FUNCTIONS(RTAS_SUPPORT_LOAD_GLOBAL)
#undef RTAS_SUPPORT_LOAD_GLOBAL
    if (inst.fn.CreateInstance == nullptr || inst.fn.EnumerateInstanceLayerProperties == nullptr)
        return rtas::make_error(rtas::errc::vulkan_error, "create_instance: the loader returned no vkCreateInstance");

    if (info.validation != validation::off) {
        std::uint32_t n = 0;
        inst.fn.EnumerateInstanceLayerProperties(&n, nullptr);
        std::vector<VkLayerProperties> layers(n);
        inst.fn.EnumerateInstanceLayerProperties(&n, layers.data());
        layers.resize(n);
        inst.validation = std::any_of(layers.begin(), layers.end(), [](const VkLayerProperties& l) {
            return std::strcmp(l.layerName, validation_layer) == 0;
        });
        if (!inst.validation && info.validation == validation::required)
            return rtas::make_error(rtas::errc::missing_extension,
                                    "VK_LAYER_KHRONOS_validation is not installed (scripts/install-deps)");
    }
    inst.state->on_message = info.on_message;
    inst.state->user = info.user;

    auto app = make_info<VkApplicationInfo>(VK_STRUCTURE_TYPE_APPLICATION_INFO);
    app.pApplicationName = info.application_name;
    app.apiVersion = info.api_version;
    VkValidationFeatureEnableEXT enables[] = {VK_VALIDATION_FEATURE_ENABLE_SYNCHRONIZATION_VALIDATION_EXT};
    auto vf = make_info<VkValidationFeaturesEXT>(VK_STRUCTURE_TYPE_VALIDATION_FEATURES_EXT);
    vf.enabledValidationFeatureCount = 1;
    vf.pEnabledValidationFeatures = enables;
    auto mci = make_info<VkDebugUtilsMessengerCreateInfoEXT>(VK_STRUCTURE_TYPE_DEBUG_UTILS_MESSENGER_CREATE_INFO_EXT);
    mci.messageSeverity = VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT;
    mci.messageType = VK_DEBUG_UTILS_MESSAGE_TYPE_GENERAL_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_TYPE_VALIDATION_BIT_EXT |
                      VK_DEBUG_UTILS_MESSAGE_TYPE_PERFORMANCE_BIT_EXT;
    mci.pfnUserCallback = on_debug_message;
    mci.pUserData = inst.state.get();
    mci.pNext = &vf;
    const char* ext = VK_EXT_DEBUG_UTILS_EXTENSION_NAME;
    auto ici = make_info<VkInstanceCreateInfo>(VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO);
    ici.pApplicationInfo = &app;
    if (inst.validation) {
        ici.pNext = &mci; // also covers vkCreateInstance / vkDestroyInstance themselves
        ici.enabledLayerCount = 1;
        ici.ppEnabledLayerNames = &validation_layer;
        ici.enabledExtensionCount = 1;
        ici.ppEnabledExtensionNames = &ext;
    }
    if (VkResult r = inst.fn.CreateInstance(&ici, nullptr, &inst.handle); r != VK_SUCCESS)
        return vk_failure(r, "vkCreateInstance");

    const char* missing = nullptr;
#define RTAS_SUPPORT_LOAD_INSTANCE(name)                                                                          \
    inst.fn.name = reinterpret_cast<PFN_vk##name>(gipa(inst.handle, "vk" #name));                                \
    if (inst.fn.name == nullptr && missing == nullptr) missing = "vk" #name;
    RTAS_SUPPORT_INSTANCE_FUNCTIONS(RTAS_SUPPORT_LOAD_INSTANCE)
    if (inst.validation) { RTAS_SUPPORT_DEBUG_FUNCTIONS(RTAS_SUPPORT_LOAD_INSTANCE) }
#undef RTAS_SUPPORT_LOAD_INSTANCE
    auto fail = [&](rtas::error e) {
        destroy(inst);
        return e;
    };
    if (missing != nullptr)
        return fail(rtas::make_error(rtas::errc::vulkan_error, std::string("create_instance: no ") + missing));
    if (inst.validation) {
        mci.pNext = nullptr;
        if (VkResult r = inst.fn.CreateDebugUtilsMessengerEXT(inst.handle, &mci, nullptr, &inst.messenger);
            r != VK_SUCCESS)
            return fail(vk_failure(r, "vkCreateDebugUtilsMessengerEXT"));
    }
    auto idisp = rtas::vk::load_instance_dispatch(inst.handle, VK_NULL_HANDLE, gipa);
    if (!idisp) return fail(std::move(idisp).error());
    inst.idispatch = *idisp;
    return inst;
}

void destroy(instance& inst) noexcept {
    if (inst.handle == VK_NULL_HANDLE) return;
    if (inst.messenger != VK_NULL_HANDLE) inst.fn.DestroyDebugUtilsMessengerEXT(inst.handle, inst.messenger, nullptr);
    inst.messenger = VK_NULL_HANDLE;
    inst.fn.DestroyInstance(inst.handle, nullptr);
    inst.handle = VK_NULL_HANDLE;
}

// ---- physical device ----

rtas::result<std::vector<device_candidate>> list_devices(const instance& inst,
                                                         std::span<const rtas::vk::feature_request> requests) {
    std::uint32_t n = 0;
    if (VkResult r = inst.fn.EnumeratePhysicalDevices(inst.handle, &n, nullptr); r != VK_SUCCESS)
        return vk_failure(r, "vkEnumeratePhysicalDevices");
    std::vector<VkPhysicalDevice> pds(n);
    if (VkResult r = inst.fn.EnumeratePhysicalDevices(inst.handle, &n, pds.data()); r != VK_SUCCESS && r != VK_INCOMPLETE)
        return vk_failure(r, "vkEnumeratePhysicalDevices");
    pds.resize(n);
    std::vector<device_candidate> out;
    for (VkPhysicalDevice pd : pds) {
        device_candidate c;
        c.physical_device = pd;
        inst.fn.GetPhysicalDeviceProperties(pd, &c.properties);
        for (std::size_t i = 0; i < requests.size() && !c.supported; ++i) {
            auto rep = rtas::vk::query_features(inst.idispatch, pd, requests[i]);
            if (!rep) { c.why = rep.error().message; continue; }
            if (!rep->supported) { c.why = rep->message(); continue; }
            c.supported = true;
            c.request = i;
            c.features = std::move(*rep);
            c.why.clear();
        }
        out.push_back(std::move(c));
    }
    return out;
}

rtas::result<std::size_t> pick_device(std::span<const device_candidate> candidates, int index) {
    if (index < 0) {
        if (const char* env = std::getenv("RTAS_DEVICE_INDEX"); env != nullptr && *env != '\0') index = std::atoi(env);
    }
    if (index >= 0) {
        const auto i = static_cast<std::size_t>(index);
        if (i >= candidates.size() || !candidates[i].supported)
            return rtas::make_error(rtas::errc::invalid_argument,
                                    "device index " + std::to_string(index) + " is not a ray-tracing capable device" +
                                        (i < candidates.size() ? " (" + candidates[i].why + ")" : ""));
        return i;
    }
    std::optional<std::size_t> first;
    for (std::size_t i = 0; i < candidates.size(); ++i) {
        if (!candidates[i].supported) continue;
        if (candidates[i].properties.deviceType == VK_PHYSICAL_DEVICE_TYPE_DISCRETE_GPU) return i;
        if (!first) first = i;
    }
    if (first) return *first;
    std::string why = candidates.empty() ? "no Vulkan device" : "";
    for (const auto& c : candidates) {
        if (!why.empty()) why += "; ";
        why += std::string(c.properties.deviceName) + ": " + c.why;
    }
    return rtas::make_error(rtas::errc::unsupported, why);
}

const char* device_type_name(VkPhysicalDeviceType type) noexcept {
    switch (type) {
    case VK_PHYSICAL_DEVICE_TYPE_DISCRETE_GPU: return "discrete";
    case VK_PHYSICAL_DEVICE_TYPE_INTEGRATED_GPU: return "integrated";
    case VK_PHYSICAL_DEVICE_TYPE_VIRTUAL_GPU: return "virtual";
    case VK_PHYSICAL_DEVICE_TYPE_CPU: return "cpu";
    default: return "other";
    }
}

// ---- device ----

rtas::result<device_context> create_device(const instance& inst, const device_candidate& candidate,
                                   const device_create_info& info) {
    if (!candidate.supported)
        return rtas::make_error(rtas::errc::unsupported, std::string(candidate.properties.deviceName) + ": " + candidate.why);
    device_context dev;
    dev.instance = inst.handle;
    dev.physical_device = candidate.physical_device;
    dev.features = candidate.features;
    dev.driver = make_info<VkPhysicalDeviceDriverProperties>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_DRIVER_PROPERTIES);
    auto p2 = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
    p2.pNext = &dev.driver;
    inst.fn.GetPhysicalDeviceProperties2(dev.physical_device, &p2);
    dev.driver.pNext = nullptr;
    dev.properties = p2.properties;
    inst.fn.GetPhysicalDeviceMemoryProperties(dev.physical_device, &dev.memory);

    // Every core feature asked for must be there.
    VkPhysicalDeviceFeatures have{};
    inst.fn.GetPhysicalDeviceFeatures(dev.physical_device, &have);
    constexpr std::size_t feature_count = sizeof(VkPhysicalDeviceFeatures) / sizeof(VkBool32);
    VkBool32 want_bits[feature_count], have_bits[feature_count];
    std::memcpy(want_bits, &info.core_features, sizeof want_bits);
    std::memcpy(have_bits, &have, sizeof have_bits);
    for (std::size_t i = 0; i < feature_count; ++i)
        if (want_bits[i] && !have_bits[i])
            return rtas::make_error(rtas::errc::missing_feature,
                                    "the device lacks VkPhysicalDeviceFeatures member #" + std::to_string(i));

    std::uint32_t qn = 0;
    inst.fn.GetPhysicalDeviceQueueFamilyProperties(dev.physical_device, &qn, nullptr);
    std::vector<VkQueueFamilyProperties> qfs(qn);
    inst.fn.GetPhysicalDeviceQueueFamilyProperties(dev.physical_device, &qn, qfs.data());
    constexpr VkQueueFlags both = VK_QUEUE_GRAPHICS_BIT | VK_QUEUE_COMPUTE_BIT;
    dev.queue_family = UINT32_MAX;
    for (std::uint32_t i = 0; i < qn && dev.queue_family == UINT32_MAX; ++i)
        if ((qfs[i].queueFlags & both) == both) dev.queue_family = i;
    for (std::uint32_t i = 0; i < qn && dev.queue_family == UINT32_MAX; ++i)
        if (qfs[i].queueFlags & VK_QUEUE_COMPUTE_BIT) dev.queue_family = i;
    if (dev.queue_family == UINT32_MAX) return rtas::make_error(rtas::errc::unsupported, "no compute queue");
    dev.queue_family_properties = qfs[dev.queue_family];

    if (info.async_compute_queue) {
        for (std::uint32_t i = 0; i < qn && dev.async_family == UINT32_MAX; ++i)
            if (i != dev.queue_family && (qfs[i].queueFlags & VK_QUEUE_COMPUTE_BIT) && !(qfs[i].queueFlags & VK_QUEUE_GRAPHICS_BIT))
                dev.async_family = i;
        for (std::uint32_t i = 0; i < qn && dev.async_family == UINT32_MAX; ++i)
            if (i != dev.queue_family && (qfs[i].queueFlags & VK_QUEUE_COMPUTE_BIT)) dev.async_family = i;
    }

    float priority = 1.0f;
    VkDeviceQueueCreateInfo qcis[2];
    for (auto& q : qcis) {
        q = make_info<VkDeviceQueueCreateInfo>(VK_STRUCTURE_TYPE_DEVICE_QUEUE_CREATE_INFO);
        q.queueCount = 1;
        q.pQueuePriorities = &priority;
    }
    qcis[0].queueFamilyIndex = dev.queue_family;
    qcis[1].queueFamilyIndex = dev.async_family;
    auto chain = rtas::vk::make_feature_chain(candidate.features, info.request); // what query_features picked
    auto f2 = make_info<VkPhysicalDeviceFeatures2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2);
    f2.features = info.core_features;
    f2.pNext = chain.link(info.extra_features);
    auto dci = make_info<VkDeviceCreateInfo>(VK_STRUCTURE_TYPE_DEVICE_CREATE_INFO);
    dci.pNext = &f2;
    dci.queueCreateInfoCount = dev.async_family == UINT32_MAX ? 1u : 2u;
    dci.pQueueCreateInfos = qcis;
    dci.enabledExtensionCount = static_cast<std::uint32_t>(dev.features.extensions.size());
    dci.ppEnabledExtensionNames = dev.features.extensions.data();
    if (VkResult r = inst.fn.CreateDevice(dev.physical_device, &dci, nullptr, &dev.device); r != VK_SUCCESS)
        return vk_failure(r, "vkCreateDevice");

    const char* missing = nullptr;
#define RTAS_SUPPORT_LOAD_DEVICE(name)                                                                            \
    dev.fn.name = reinterpret_cast<PFN_vk##name>(inst.fn.GetDeviceProcAddr(dev.device, "vk" #name));             \
    if (dev.fn.name == nullptr && missing == nullptr) missing = "vk" #name;
    RTAS_SUPPORT_DEVICE_FUNCTIONS(RTAS_SUPPORT_LOAD_DEVICE)
#undef RTAS_SUPPORT_LOAD_DEVICE
    if (missing != nullptr) {
        auto destroy_device = reinterpret_cast<PFN_vkDestroyDevice>(inst.fn.GetDeviceProcAddr(dev.device, "vkDestroyDevice"));
        if (destroy_device != nullptr) destroy_device(dev.device, nullptr);
        return rtas::make_error(rtas::errc::vulkan_error, std::string("create_device: no ") + missing);
    }
    auto fail = [&](rtas::error e) {
        destroy(dev);
        return e;
    };
    dev.fn.GetDeviceQueue(dev.device, dev.queue_family, 0, &dev.queue);
    auto d = rtas::vk::load_dispatch({.instance = inst.handle, .physical_device = dev.physical_device,
                                      .device = dev.device, .get_instance_proc_addr = inst.get_instance_proc_addr,
                                      .get_device_proc_addr = inst.fn.GetDeviceProcAddr});
    if (!d) return fail(std::move(d).error());
    dev.d = *d;

    auto pci = make_info<VkCommandPoolCreateInfo>(VK_STRUCTURE_TYPE_COMMAND_POOL_CREATE_INFO);
    pci.flags = VK_COMMAND_POOL_CREATE_RESET_COMMAND_BUFFER_BIT;
    pci.queueFamilyIndex = dev.queue_family;
    if (VkResult r = dev.fn.CreateCommandPool(dev.device, &pci, nullptr, &dev.pool); r != VK_SUCCESS)
        return fail(vk_failure(r, "vkCreateCommandPool"));
    if (dev.async_family != UINT32_MAX) {
        dev.fn.GetDeviceQueue(dev.device, dev.async_family, 0, &dev.async_queue);
        pci.queueFamilyIndex = dev.async_family;
        if (VkResult r = dev.fn.CreateCommandPool(dev.device, &pci, nullptr, &dev.async_pool); r != VK_SUCCESS)
            return fail(vk_failure(r, "vkCreateCommandPool (async compute)"));
    }
    auto fci = make_info<VkFenceCreateInfo>(VK_STRUCTURE_TYPE_FENCE_CREATE_INFO);
    if (VkResult r = dev.fn.CreateFence(dev.device, &fci, nullptr, &dev.fence); r != VK_SUCCESS)
        return fail(vk_failure(r, "vkCreateFence"));
    return dev;
}

void destroy(device_context& dev) noexcept {
    if (dev.device == VK_NULL_HANDLE) return;
    dev.fn.DeviceWaitIdle(dev.device);
    if (dev.fence != VK_NULL_HANDLE) dev.fn.DestroyFence(dev.device, dev.fence, nullptr);
    if (dev.pool != VK_NULL_HANDLE) dev.fn.DestroyCommandPool(dev.device, dev.pool, nullptr);
    if (dev.async_pool != VK_NULL_HANDLE) dev.fn.DestroyCommandPool(dev.device, dev.async_pool, nullptr);
    dev.fn.DestroyDevice(dev.device, nullptr);
    dev.async_pool = VK_NULL_HANDLE;
    dev.device = VK_NULL_HANDLE;
    dev.fence = VK_NULL_HANDLE;
    dev.pool = VK_NULL_HANDLE;
}

// ---- commands ----

rtas::result<VkCommandBuffer> allocate_commands(const device_context& dev) {
    auto ai = make_info<VkCommandBufferAllocateInfo>(VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO);
    ai.commandPool = dev.pool;
    ai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
    ai.commandBufferCount = 1;
    VkCommandBuffer cmd = VK_NULL_HANDLE;
    if (VkResult r = dev.fn.AllocateCommandBuffers(dev.device, &ai, &cmd); r != VK_SUCCESS)
        return vk_failure(r, "vkAllocateCommandBuffers");
    return cmd;
}

rtas::result<void> begin_commands(const device_context& dev, VkCommandBuffer cmd) {
    auto bi = make_info<VkCommandBufferBeginInfo>(VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO);
    bi.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
    if (VkResult r = dev.fn.BeginCommandBuffer(cmd, &bi); r != VK_SUCCESS) return vk_failure(r, "vkBeginCommandBuffer");
    return {};
}

rtas::result<void> submit_and_wait(const device_context& dev, VkCommandBuffer cmd) {
    if (VkResult r = dev.fn.EndCommandBuffer(cmd); r != VK_SUCCESS) return vk_failure(r, "vkEndCommandBuffer");
    auto si = make_info<VkSubmitInfo>(VK_STRUCTURE_TYPE_SUBMIT_INFO);
    si.commandBufferCount = 1;
    si.pCommandBuffers = &cmd;
    if (VkResult r = dev.fn.QueueSubmit(dev.queue, 1, &si, dev.fence); r != VK_SUCCESS)
        return vk_failure(r, "vkQueueSubmit");
    if (VkResult r = dev.fn.WaitForFences(dev.device, 1, &dev.fence, VK_TRUE, UINT64_MAX); r != VK_SUCCESS)
        return vk_failure(r, "vkWaitForFences");
    if (VkResult r = dev.fn.ResetFences(dev.device, 1, &dev.fence); r != VK_SUCCESS)
        return vk_failure(r, "vkResetFences");
    return {};
}

// ---- buffers ----

std::optional<std::uint32_t> find_memory_type(const VkPhysicalDeviceMemoryProperties& memory, std::uint32_t bits,
                                              VkMemoryPropertyFlags want) noexcept {
    for (std::uint32_t i = 0; i < memory.memoryTypeCount; ++i)
        if ((bits & (1u << i)) && (memory.memoryTypes[i].propertyFlags & want) == want) return i;
    return std::nullopt;
}

rtas::result<buffer> make_buffer(const rtas::vk::dispatch& d, const VkPhysicalDeviceMemoryProperties& memory,
                                 VkDeviceSize size, VkBufferUsageFlags usage, memory_kind kind) {
    buffer b{};
    b.size = size;
    auto bci = make_info<VkBufferCreateInfo>(VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO);
    bci.size = size;
    bci.usage = usage | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
    if (VkResult r = d.CreateBuffer(d.device, &bci, nullptr, &b.handle); r != VK_SUCCESS)
        return vk_failure(r, "vkCreateBuffer");
    VkMemoryRequirements req{};
    d.GetBufferMemoryRequirements(d.device, b.handle, &req);
    const bool host = kind == memory_kind::host_visible;
    std::optional<std::uint32_t> type =
        host ? find_memory_type(memory, req.memoryTypeBits,
                                VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT)
             : find_memory_type(memory, req.memoryTypeBits, VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT);
    if (!type && !host) type = find_memory_type(memory, req.memoryTypeBits, 0);
    if (!type) {
        destroy(d, b);
        return rtas::make_error(rtas::errc::unsupported, host ? "no HOST_VISIBLE|HOST_COHERENT memory type for the buffer"
                                                              : "no memory type for the buffer");
    }
    auto flags = make_info<VkMemoryAllocateFlagsInfo>(VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO);
    flags.flags = VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT;
    auto mai = make_info<VkMemoryAllocateInfo>(VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO);
    mai.pNext = &flags;
    mai.allocationSize = req.size;
    mai.memoryTypeIndex = *type;
    VkResult r = d.AllocateMemory(d.device, &mai, nullptr, &b.memory);
    if (r == VK_SUCCESS) r = d.BindBufferMemory(d.device, b.handle, b.memory, 0);
    if (r == VK_SUCCESS && host) r = d.MapMemory(d.device, b.memory, 0, VK_WHOLE_SIZE, 0, &b.mapped);
    if (r != VK_SUCCESS) {
        destroy(d, b);
        return vk_failure(r, "vkAllocateMemory / vkBindBufferMemory / vkMapMemory");
    }
    auto ai = make_info<VkBufferDeviceAddressInfo>(VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO);
    ai.buffer = b.handle;
    b.address = d.GetBufferDeviceAddress(d.device, &ai);
    return b;
}

void destroy(const rtas::vk::dispatch& d, buffer& b) noexcept {
    if (b.handle != VK_NULL_HANDLE) d.DestroyBuffer(d.device, b.handle, nullptr);
    if (b.memory != VK_NULL_HANDLE) d.FreeMemory(d.device, b.memory, nullptr);
    b = {};
}

rtas::result<buffer> make_device_buffer(const device_context& dev, VkCommandBuffer cmd, const void* data, VkDeviceSize size,
                                        VkBufferUsageFlags usage, VkPipelineStageFlags dst_stage,
                                        VkAccessFlags dst_access) {
    auto dst = make_buffer(dev, size, usage | VK_BUFFER_USAGE_TRANSFER_DST_BIT, memory_kind::device_local);
    if (!dst) return dst;
    auto staging = make_buffer(dev, size, VK_BUFFER_USAGE_TRANSFER_SRC_BIT, memory_kind::host_visible);
    if (!staging) {
        destroy(dev, *dst);
        return staging;
    }
    std::memcpy(staging->mapped, data, size);
    auto done = begin_commands(dev, cmd);
    if (done) {
        VkBufferCopy region{0, 0, size};
        dev.d.CmdCopyBuffer(cmd, staging->handle, dst->handle, 1, &region);
        memory_barrier(dev, cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT, dst_stage, dst_access);
        done = submit_and_wait(dev, cmd);
    }
    destroy(dev, *staging);
    if (!done) {
        destroy(dev, *dst);
        return std::move(done).error();
    }
    return dst;
}

void memory_barrier(const device_context& dev, VkCommandBuffer cmd, VkPipelineStageFlags src_stage, VkAccessFlags src_access,
                    VkPipelineStageFlags dst_stage, VkAccessFlags dst_access) noexcept {
    auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
    mb.srcAccessMask = src_access;
    mb.dstAccessMask = dst_access;
    dev.d.CmdPipelineBarrier(cmd, src_stage, dst_stage, 0, 1, &mb, 0, nullptr, 0, nullptr);
}

// ---- shader binding table ----

namespace {
VkDeviceSize round_up_to(VkDeviceSize v, VkDeviceSize a) noexcept { return a <= 1 ? v : (v + a - 1) / a * a; }
} // namespace

sbt_layout sbt_layout_for(const VkPhysicalDeviceRayTracingPipelinePropertiesKHR& p, std::uint32_t group_count) noexcept {
    sbt_layout l;
    l.handle_size = p.shaderGroupHandleSize;
    l.stride = round_up_to(l.handle_size, p.shaderGroupHandleAlignment);
    l.base = p.shaderGroupBaseAlignment;
    l.region = round_up_to(l.stride, l.base);
    l.buffer_size = group_count * l.region + l.base;
    return l;
}

sbt_regions write_raygen_miss_hit_sbt(const sbt_layout& layout, std::span<const std::uint8_t> handles, void* mapped,
                                      VkDeviceAddress address) noexcept {
    const VkDeviceAddress start = round_up_to(address, layout.base);
    auto* bytes = static_cast<std::uint8_t*>(mapped) + (start - address);
    for (std::size_t g = 0; g < 3 && (g + 1) * layout.handle_size <= handles.size(); ++g)
        std::memcpy(bytes + g * layout.region, handles.data() + g * layout.handle_size, layout.handle_size);
    sbt_regions r;
    r.raygen = {start, layout.stride, layout.stride};
    r.miss = {start + layout.region, layout.stride, layout.stride};
    r.hit = {start + 2 * layout.region, layout.stride, layout.stride};
    return r;
}

} // namespace rtas_support
