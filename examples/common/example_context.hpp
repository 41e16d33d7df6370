// Shared set-up for the rtas examples: a Vulkan 1.2+ instance and device through the PLAIN LOADER (the tests use
// volk, so rtas is shown working both ways), with the ray-tracing features rtas::vk::query_features asks for,
// frames in flight with their own command buffers and fences, and VK_LAYER_KHRONOS_validation with
// synchronization validation whenever the layer is installed (pass --no-validation to skip it). Any validation
// message makes the example exit non-zero. The examples own submission and fence waits; rtas never does.
#pragma once

// The examples route rtas's programmer-error checks into their own always-on check (rtas::config.hpp lets an
// engine do this): an example that misuses the API stops with the message, in Release builds too.
#ifndef RTAS_ASSERT
#  include <cstdio>
#  include <cstdlib>
#  define RTAS_ASSERT(cond, msg)                                                                      \
      do {                                                                                            \
          if (!(cond)) {                                                                              \
              std::fprintf(stderr, "%s:%d: rtas assertion failed: %s\n", __FILE__, __LINE__, msg);    \
              std::abort();                                                                           \
          }                                                                                           \
      } while (0)
#endif

#include <vulkan/vulkan.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>

namespace example {

inline int g_validation_messages = 0;

inline VKAPI_ATTR VkBool32 VKAPI_CALL on_validation(VkDebugUtilsMessageSeverityFlagBitsEXT severity,
                                                    VkDebugUtilsMessageTypeFlagsEXT,
                                                    const VkDebugUtilsMessengerCallbackDataEXT* data, void*) {
    if (severity >= VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT) {
        ++g_validation_messages;
        std::fprintf(stderr, "VALIDATION: %s\n", data && data->pMessage ? data->pMessage : "");
    }
    return VK_FALSE;
}

[[noreturn]] inline void fail(const std::string& what) {
    std::fprintf(stderr, "error: %s\n", what.c_str());
    std::exit(1);
}

inline void check(VkResult r, const char* what) {
    if (r != VK_SUCCESS) fail(std::string(what) + " failed: VkResult " + std::to_string(static_cast<int>(r)));
}

inline bool has_flag(int argc, char** argv, const char* flag) {
    for (int i = 1; i < argc; ++i)
        if (std::strcmp(argv[i], flag) == 0) return true;
    return false;
}

inline const char* flag_value(int argc, char** argv, const char* flag, const char* fallback) {
    for (int i = 1; i + 1 < argc; ++i)
        if (std::strcmp(argv[i], flag) == 0) return argv[i + 1];
    return fallback;
}

struct buffer {
    VkBuffer handle = VK_NULL_HANDLE;
    VkDeviceMemory memory = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
    void* mapped = nullptr;
    VkDeviceSize size = 0;
};

class context {
public:
    VkInstance instance = VK_NULL_HANDLE;
    VkDebugUtilsMessengerEXT messenger = VK_NULL_HANDLE;
    VkPhysicalDevice physical_device = VK_NULL_HANDLE;
    VkDevice device = VK_NULL_HANDLE;
    VkQueue queue = VK_NULL_HANDLE;
    std::uint32_t queue_family = 0;
    VkCommandPool pool = VK_NULL_HANDLE;
    rtas::vk::dispatch d{};
    rtas::vk::feature_report features{};
    VkPhysicalDeviceMemoryProperties memory{};
    std::string device_name;
    bool validation = false;

    // Frames in flight: one command buffer and one fence each.
    std::uint32_t frames_in_flight = 2;
    std::vector<VkCommandBuffer> frame_cmd;
    std::vector<VkFence> frame_fence;

    context(int argc, char** argv, std::uint32_t frames = 2) : frames_in_flight(frames) {
        const bool want_validation = !has_flag(argc, argv, "--no-validation");
        std::uint32_t lc = 0;
        vkEnumerateInstanceLayerProperties(&lc, nullptr);
        std::vector<VkLayerProperties> layers(lc);
        vkEnumerateInstanceLayerProperties(&lc, layers.data());
        for (auto& l : layers)
            if (want_validation && std::strcmp(l.layerName, "VK_LAYER_KHRONOS_validation") == 0) validation = true;

        VkApplicationInfo app{};
        app.sType = VK_STRUCTURE_TYPE_APPLICATION_INFO;
        app.pApplicationName = "rtas-example";
        app.apiVersion = VK_API_VERSION_1_2;
        const char* layer = "VK_LAYER_KHRONOS_validation";
        const char* ext = VK_EXT_DEBUG_UTILS_EXTENSION_NAME;
        VkValidationFeatureEnableEXT enables[] = {VK_VALIDATION_FEATURE_ENABLE_SYNCHRONIZATION_VALIDATION_EXT};
        VkValidationFeaturesEXT vf{};
        vf.sType = VK_STRUCTURE_TYPE_VALIDATION_FEATURES_EXT;
        vf.enabledValidationFeatureCount = 1;
        vf.pEnabledValidationFeatures = enables;
        VkDebugUtilsMessengerCreateInfoEXT mci{};
        mci.sType = VK_STRUCTURE_TYPE_DEBUG_UTILS_MESSENGER_CREATE_INFO_EXT;
        mci.messageSeverity = VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT;
        mci.messageType = VK_DEBUG_UTILS_MESSAGE_TYPE_GENERAL_BIT_EXT | VK_DEBUG_UTILS_MESSAGE_TYPE_VALIDATION_BIT_EXT |
                          VK_DEBUG_UTILS_MESSAGE_TYPE_PERFORMANCE_BIT_EXT;
        mci.pfnUserCallback = on_validation;
        mci.pNext = &vf;
        VkInstanceCreateInfo ici{};
        ici.sType = VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO;
        ici.pApplicationInfo = &app;
        if (validation) {
            ici.pNext = &mci;
            ici.enabledLayerCount = 1;
            ici.ppEnabledLayerNames = &layer;
            ici.enabledExtensionCount = 1;
            ici.ppEnabledExtensionNames = &ext;
        }
        check(vkCreateInstance(&ici, nullptr, &instance), "vkCreateInstance");
        if (validation) {
            mci.pNext = nullptr;
            auto create = reinterpret_cast<PFN_vkCreateDebugUtilsMessengerEXT>(
                vkGetInstanceProcAddr(instance, "vkCreateDebugUtilsMessengerEXT"));
            check(create(instance, &mci, nullptr, &messenger), "vkCreateDebugUtilsMessengerEXT");
        }

        // The seed's feature enablement: pick the first device that has everything, and say what the others lack.
        auto idisp = rtas::vk::load_instance_dispatch(instance, VK_NULL_HANDLE, &vkGetInstanceProcAddr);
        if (!idisp) fail(idisp.error().message);
        std::uint32_t n = 0;
        vkEnumeratePhysicalDevices(instance, &n, nullptr);
        std::vector<VkPhysicalDevice> pds(n);
        vkEnumeratePhysicalDevices(instance, &n, pds.data());
        for (auto pd : pds) {
            auto rep = rtas::vk::query_features(*idisp, pd);
            VkPhysicalDeviceProperties p{};
            vkGetPhysicalDeviceProperties(pd, &p);
            if (!rep) fail(rep.error().message);
            if (!rep->supported) {
                std::fprintf(stderr, "skipping %s: %s\n", p.deviceName, rep->message().c_str());
                continue;
            }
            physical_device = pd;
            features = std::move(*rep);
            device_name = p.deviceName;
            break;
        }
        if (physical_device == VK_NULL_HANDLE) fail("no Vulkan device with acceleration structures and ray query");
        vkGetPhysicalDeviceMemoryProperties(physical_device, &memory);

        std::uint32_t qn = 0;
        vkGetPhysicalDeviceQueueFamilyProperties(physical_device, &qn, nullptr);
        std::vector<VkQueueFamilyProperties> qfs(qn);
        vkGetPhysicalDeviceQueueFamilyProperties(physical_device, &qn, qfs.data());
        queue_family = UINT32_MAX;
        for (std::uint32_t i = 0; i < qn && queue_family == UINT32_MAX; ++i)
            if (qfs[i].queueFlags & VK_QUEUE_COMPUTE_BIT) queue_family = i;
        if (queue_family == UINT32_MAX) fail("no compute queue");
        float prio = 1.0f;
        VkDeviceQueueCreateInfo qci{};
        qci.sType = VK_STRUCTURE_TYPE_DEVICE_QUEUE_CREATE_INFO;
        qci.queueFamilyIndex = queue_family;
        qci.queueCount = 1;
        qci.pQueuePriorities = &prio;
        auto chain = rtas::vk::make_feature_chain();
        VkPhysicalDeviceFeatures core{};
        vkGetPhysicalDeviceFeatures(physical_device, &core);
        VkPhysicalDeviceFeatures2 f2{};
        f2.sType = VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2;
        f2.pNext = chain.link();
        // render.comp reads buffer device addresses as 64-bit integers (SPIR-V Int64).
        if (!core.shaderInt64) fail("the device lacks shaderInt64, which the examples' shaders use");
        f2.features.shaderInt64 = VK_TRUE;
        VkDeviceCreateInfo dci{};
        dci.sType = VK_STRUCTURE_TYPE_DEVICE_CREATE_INFO;
        dci.pNext = &f2;
        dci.queueCreateInfoCount = 1;
        dci.pQueueCreateInfos = &qci;
        dci.enabledExtensionCount = static_cast<std::uint32_t>(features.extensions.size());
        dci.ppEnabledExtensionNames = features.extensions.data();
        check(vkCreateDevice(physical_device, &dci, nullptr, &device), "vkCreateDevice");
        vkGetDeviceQueue(device, queue_family, 0, &queue);

        auto dr = rtas::vk::load_dispatch({.instance = instance, .physical_device = physical_device, .device = device,
                                           .get_instance_proc_addr = &vkGetInstanceProcAddr,
                                           .get_device_proc_addr = &vkGetDeviceProcAddr});
        if (!dr) fail(dr.error().message);
        d = *dr;

        VkCommandPoolCreateInfo pci{};
        pci.sType = VK_STRUCTURE_TYPE_COMMAND_POOL_CREATE_INFO;
        pci.flags = VK_COMMAND_POOL_CREATE_RESET_COMMAND_BUFFER_BIT;
        pci.queueFamilyIndex = queue_family;
        check(vkCreateCommandPool(device, &pci, nullptr, &pool), "vkCreateCommandPool");
        frame_cmd.resize(frames_in_flight);
        VkCommandBufferAllocateInfo cai{};
        cai.sType = VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO;
        cai.commandPool = pool;
        cai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
        cai.commandBufferCount = frames_in_flight;
        check(vkAllocateCommandBuffers(device, &cai, frame_cmd.data()), "vkAllocateCommandBuffers");
        frame_fence.resize(frames_in_flight);
        for (auto& f : frame_fence) {
            VkFenceCreateInfo fci{};
            fci.sType = VK_STRUCTURE_TYPE_FENCE_CREATE_INFO;
            fci.flags = VK_FENCE_CREATE_SIGNALED_BIT;
            check(vkCreateFence(device, &fci, nullptr, &f), "vkCreateFence");
        }
        std::printf("device: %s (validation %s)\n", device_name.c_str(), validation ? "on, with synchronization" : "off");
    }

    context(const context&) = delete;
    context& operator=(const context&) = delete;

    // Destroys everything (after an idle wait) if finish() was not called.
    ~context() { destroy(); }

    // Ends the run: waits for the device, destroys the frame objects, the device, the messenger and the instance,
    // then answers main()'s exit status: non-zero if validation said anything, including what it reports while
    // the device is destroyed (leaked objects). Destroy your own Vulkan objects (and the rtas manager) first.
    int finish() {
        destroy();
        if (g_validation_messages > 0) {
            std::fprintf(stderr, "%d validation message(s)\n", g_validation_messages);
            return 1;
        }
        if (validation) std::printf("zero validation messages\n");
        return 0;
    }

    // Waits for the fence of frame `frame`'s slot (the frame frames_in_flight earlier), resets and begins its
    // command buffer. Returns the command buffer. The frame before this one may still run on the GPU.
    VkCommandBuffer begin_frame(std::uint64_t frame) {
        const auto slot = static_cast<std::uint32_t>(frame % frames_in_flight);
        check(vkWaitForFences(device, 1, &frame_fence[slot], VK_TRUE, UINT64_MAX), "vkWaitForFences");
        check(vkResetFences(device, 1, &frame_fence[slot]), "vkResetFences");
        check(vkResetCommandBuffer(frame_cmd[slot], 0), "vkResetCommandBuffer");
        VkCommandBufferBeginInfo bi{};
        bi.sType = VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO;
        bi.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
        check(vkBeginCommandBuffer(frame_cmd[slot], &bi), "vkBeginCommandBuffer");
        return frame_cmd[slot];
    }

    // The newest frame known complete once begin_frame(frame) returned: frame - frames_in_flight (or none).
    std::uint64_t completed_before(std::uint64_t frame) const {
        return frame >= frames_in_flight ? frame - frames_in_flight : 0;
    }

    void end_frame(std::uint64_t frame) {
        const auto slot = static_cast<std::uint32_t>(frame % frames_in_flight);
        check(vkEndCommandBuffer(frame_cmd[slot]), "vkEndCommandBuffer");
        VkSubmitInfo si{};
        si.sType = VK_STRUCTURE_TYPE_SUBMIT_INFO;
        si.commandBufferCount = 1;
        si.pCommandBuffers = &frame_cmd[slot];
        check(vkQueueSubmit(queue, 1, &si, frame_fence[slot]), "vkQueueSubmit");
    }

    void wait_idle() { check(vkDeviceWaitIdle(device), "vkDeviceWaitIdle"); }

    std::uint32_t memory_type(std::uint32_t bits, VkMemoryPropertyFlags want) const {
        for (std::uint32_t i = 0; i < memory.memoryTypeCount; ++i)
            if ((bits & (1u << i)) && (memory.memoryTypes[i].propertyFlags & want) == want) return i;
        fail("no suitable memory type");
    }

    // A buffer with its own memory and device address (the examples' geometry and images; rtas sub-allocates its own).
    buffer make_buffer(VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) const {
        buffer b{};
        b.size = size;
        VkBufferCreateInfo bci{};
        bci.sType = VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO;
        bci.size = size;
        bci.usage = usage | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
        check(vkCreateBuffer(device, &bci, nullptr, &b.handle), "vkCreateBuffer");
        VkMemoryRequirements req{};
        vkGetBufferMemoryRequirements(device, b.handle, &req);
        VkMemoryAllocateFlagsInfo fl{};
        fl.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO;
        fl.flags = VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT;
        VkMemoryAllocateInfo mai{};
        mai.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO;
        mai.pNext = &fl;
        mai.allocationSize = req.size;
        mai.memoryTypeIndex = memory_type(req.memoryTypeBits, host_visible ? VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT |
                                                                                 VK_MEMORY_PROPERTY_HOST_COHERENT_BIT
                                                                           : VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT);
        check(vkAllocateMemory(device, &mai, nullptr, &b.memory), "vkAllocateMemory");
        check(vkBindBufferMemory(device, b.handle, b.memory, 0), "vkBindBufferMemory");
        if (host_visible) check(vkMapMemory(device, b.memory, 0, VK_WHOLE_SIZE, 0, &b.mapped), "vkMapMemory");
        VkBufferDeviceAddressInfo ai{};
        ai.sType = VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO;
        ai.buffer = b.handle;
        b.address = vkGetBufferDeviceAddress(device, &ai);
        return b;
    }

    void destroy(buffer& b) const {
        if (b.handle) vkDestroyBuffer(device, b.handle, nullptr);
        if (b.memory) vkFreeMemory(device, b.memory, nullptr);
        b = {};
    }

    // Records a barrier that makes compute-shader writes visible to host reads after the fence wait.
    void compute_to_host_barrier(VkCommandBuffer cmd) const {
        VkMemoryBarrier mb{};
        mb.sType = VK_STRUCTURE_TYPE_MEMORY_BARRIER;
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0,
                             nullptr, 0, nullptr);
    }

private:
    void destroy() {
        if (instance == VK_NULL_HANDLE) return;
        if (device != VK_NULL_HANDLE) {
            vkDeviceWaitIdle(device);
            for (auto f : frame_fence) vkDestroyFence(device, f, nullptr);
            frame_fence.clear();
            if (pool) vkDestroyCommandPool(device, pool, nullptr);
            vkDestroyDevice(device, nullptr);
            device = VK_NULL_HANDLE;
        }
        if (messenger) {
            auto destroy_messenger = reinterpret_cast<PFN_vkDestroyDebugUtilsMessengerEXT>(
                vkGetInstanceProcAddr(instance, "vkDestroyDebugUtilsMessengerEXT"));
            destroy_messenger(instance, messenger, nullptr);
            messenger = VK_NULL_HANDLE;
        }
        vkDestroyInstance(instance, nullptr);
        instance = VK_NULL_HANDLE;
    }
};

} // namespace example
