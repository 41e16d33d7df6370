// rtas_support: the Vulkan bootstrap the tests, the examples and bench_gpu share. Not part of rtas and never
// installed: rtas itself only records commands; this library creates what an engine would own (instance, device,
// queue, command pool, buffers) and submits and waits, which rtas never does.
//
// Loader-agnostic like rtas: every Vulkan call goes through function pointers loaded from the
// vkGetInstanceProcAddr the caller passes (volk's for the tests and bench_gpu, the plain loader's for the
// examples), so this library links no loader and calls no global prototype.
//
// Errors come back as rtas::result; each user decides what a failure means (the tests exit 77 for "no device",
// the examples exit 1, bench_gpu prints the device list first).
#ifndef RTAS_SUPPORT_VK_SUPPORT_HPP
#define RTAS_SUPPORT_VK_SUPPORT_HPP

#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <vulkan/vulkan_core.h>

#include <rtas/result.hpp>
#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>

namespace rtas_support {

// Global and instance-level functions this library calls (not rtas's table: rtas has no use for them).
#define RTAS_SUPPORT_GLOBAL_FUNCTIONS(X)                                                                          \
    X(EnumerateInstanceLayerProperties)                                                                           \
    X(CreateInstance)

#define RTAS_SUPPORT_INSTANCE_FUNCTIONS(X)                                                                        \
    X(DestroyInstance)                                                                                            \
    X(EnumeratePhysicalDevices)                                                                                   \
    X(GetPhysicalDeviceProperties)                                                                                \
    X(GetPhysicalDeviceProperties2)                                                                               \
    X(GetPhysicalDeviceFeatures)                                                                                  \
    X(GetPhysicalDeviceMemoryProperties)                                                                          \
    X(GetPhysicalDeviceQueueFamilyProperties)                                                                     \
    X(CreateDevice)                                                                                               \
    X(GetDeviceProcAddr)

// Loaded only with validation on (VK_EXT_debug_utils).
#define RTAS_SUPPORT_DEBUG_FUNCTIONS(X)                                                                           \
    X(CreateDebugUtilsMessengerEXT)                                                                               \
    X(DestroyDebugUtilsMessengerEXT)

// Device-level functions rtas's own table (rtas::vk::dispatch) lacks; buffers, memory, copies and barriers go
// through that table.
#define RTAS_SUPPORT_DEVICE_FUNCTIONS(X)                                                                          \
    X(DestroyDevice)                                                                                              \
    X(GetDeviceQueue)                                                                                             \
    X(DeviceWaitIdle)                                                                                             \
    X(CreateCommandPool)                                                                                          \
    X(DestroyCommandPool)                                                                                         \
    X(AllocateCommandBuffers)                                                                                     \
    X(FreeCommandBuffers)                                                                                         \
    X(BeginCommandBuffer)                                                                                         \
    X(EndCommandBuffer)                                                                                           \
    X(CreateFence)                                                                                                \
    X(DestroyFence)                                                                                               \
    X(ResetFences)                                                                                                \
    X(WaitForFences)                                                                                              \
    X(QueueSubmit)

#define RTAS_SUPPORT_DECLARE(name) PFN_vk##name name = nullptr;
struct instance_functions {
    RTAS_SUPPORT_GLOBAL_FUNCTIONS(RTAS_SUPPORT_DECLARE)
    RTAS_SUPPORT_INSTANCE_FUNCTIONS(RTAS_SUPPORT_DECLARE)
    RTAS_SUPPORT_DEBUG_FUNCTIONS(RTAS_SUPPORT_DECLARE)
};
struct device_functions {
    RTAS_SUPPORT_DEVICE_FUNCTIONS(RTAS_SUPPORT_DECLARE)
};
#undef RTAS_SUPPORT_DECLARE

// ---- instance ----

enum class validation {
    off,          // no layer
    if_installed, // VK_LAYER_KHRONOS_validation when the loader finds it, else none
    required,     // the layer or errc::missing_extension
};

// Called for each validation warning or error, after it was counted, from whichever thread the layer calls on.
// Must not call Vulkan.
using message_callback = void (*)(VkDebugUtilsMessageSeverityFlagBitsEXT severity, const char* text, void* user);

struct instance_create_info {
    PFN_vkGetInstanceProcAddr get_instance_proc_addr = nullptr; // required
    const char* application_name = "rtas";
    std::uint32_t api_version = VK_API_VERSION_1_2;
    // With the layer: VK_EXT_debug_utils, a messenger for warnings and errors (general, validation, performance)
    // that also covers vkCreateInstance/vkDestroyInstance, and synchronization validation on.
    rtas_support::validation validation = validation::if_installed;
    // Without a callback each message is printed to stderr as "VALIDATION ERROR: ..." / "VALIDATION WARNING: ...".
    message_callback on_message = nullptr;
    void* user = nullptr;
};

struct messenger_state {
    std::atomic<int> messages{0};
    message_callback on_message = nullptr;
    void* user = nullptr;
};

struct instance {
    VkInstance handle = VK_NULL_HANDLE;
    VkDebugUtilsMessengerEXT messenger = VK_NULL_HANDLE;
    PFN_vkGetInstanceProcAddr get_instance_proc_addr = nullptr;
    instance_functions fn{};
    rtas::vk::dispatch idispatch{}; // the instance-level part of rtas's table (query_features)
    bool validation = false;        // the layer is on
    std::unique_ptr<messenger_state> state = std::make_unique<messenger_state>(); // stable address for the layer

    // Validation warnings and errors seen so far (all of them; the callback may classify further).
    int validation_messages() const { return state->messages.load(); }
};

// Fails with VK_ERROR_INCOMPATIBLE_DRIVER in error::vk_result when the loader found no driver; callers that treat
// "no device" as a skip test for it.
rtas::result<instance> create_instance(const instance_create_info& info);
void destroy(instance& inst) noexcept;

// ---- physical device ----

struct device_candidate {
    VkPhysicalDevice physical_device = VK_NULL_HANDLE;
    VkPhysicalDeviceProperties properties{};
    bool supported = false;
    std::size_t request = 0;          // with supported: the index of the first request the device meets
    rtas::vk::feature_report features{}; // with supported: what query_features answered for that request
    std::string why;                  // without: what the device lacks (for the last request tried)
};

// Every physical device, each checked against `requests` in order of preference (query_features).
rtas::result<std::vector<device_candidate>> list_devices(const instance& inst,
                                                         std::span<const rtas::vk::feature_request> requests);

// The device to use: `index` when >= 0, else the environment's RTAS_DEVICE_INDEX when set, else the first
// supported discrete GPU, else the first supported device (lavapipe, a CPU device, counts). Fails with
// errc::unsupported naming what each device lacks, or errc::invalid_argument for an index that is out of range
// or names an unsupported device.
rtas::result<std::size_t> pick_device(std::span<const device_candidate> candidates, int index = -1);

const char* device_type_name(VkPhysicalDeviceType type) noexcept;

// ---- device ----

struct device_create_info {
    // Passed to rtas::vk::make_feature_chain with what the candidate's report picked (ray query, pipeline).
    rtas::vk::feature_request request{};
    // Core features beyond rtas's (e.g. shaderInt64); each one set is checked against the device first.
    VkPhysicalDeviceFeatures core_features{};
    // Appended after rtas's feature chain (e.g. a VkPhysicalDeviceVulkan13Features); must outlive the call.
    void* extra_features = nullptr;
    // Also one queue of another family with compute (an async-compute queue) when the device has one: a compute
    // family without graphics first (device_context::async_family stays UINT32_MAX without one).
    bool async_compute_queue = false;
};

// A device with its queue, command pool and fence. The tests', examples' and bench_gpu's contexts derive from it.
struct device_context {
    VkInstance instance = VK_NULL_HANDLE; // not owned: the instance it was made from
    VkPhysicalDevice physical_device = VK_NULL_HANDLE;
    VkDevice device = VK_NULL_HANDLE;
    VkQueue queue = VK_NULL_HANDLE;
    std::uint32_t queue_family = 0; // graphics+compute when there is one, else the first compute family
    VkQueueFamilyProperties queue_family_properties{};
    VkPhysicalDeviceProperties properties{};
    VkPhysicalDeviceDriverProperties driver{}; // driverID, driverName, driverInfo
    VkPhysicalDeviceMemoryProperties memory{};
    rtas::vk::feature_report features{};
    rtas::vk::dispatch d{}; // rtas's table (load_dispatch)
    device_functions fn{};
    VkCommandPool pool = VK_NULL_HANDLE; // RESET_COMMAND_BUFFER, on queue_family
    VkFence fence = VK_NULL_HANDLE;      // submit_and_wait's, unsignalled between calls
    // device_create_info::async_compute_queue: the second family's queue and a RESET_COMMAND_BUFFER pool on it.
    std::uint32_t async_family = UINT32_MAX;
    VkQueue async_queue = VK_NULL_HANDLE;
    VkCommandPool async_pool = VK_NULL_HANDLE;
};

rtas::result<device_context> create_device(const instance& inst, const device_candidate& candidate,
                                   const device_create_info& info = {});
// Waits for the device, then destroys the fence, the pool and the device.
void destroy(device_context& dev) noexcept;

// ---- commands ----

// One primary command buffer from the device's pool (not begun).
rtas::result<VkCommandBuffer> allocate_commands(const device_context& dev);
// Begins `cmd` for one submit (ONE_TIME_SUBMIT; the pool's RESET flag resets it implicitly).
rtas::result<void> begin_commands(const device_context& dev, VkCommandBuffer cmd);
// Ends `cmd`, submits it alone to the device's queue and waits on the device's fence (then resets it). Not
// thread-safe: one submit_and_wait per device at a time.
rtas::result<void> submit_and_wait(const device_context& dev, VkCommandBuffer cmd);

// ---- buffers ----

struct buffer {
    VkBuffer handle = VK_NULL_HANDLE;
    VkDeviceMemory memory = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
    void* mapped = nullptr; // host-visible buffers only: mapped whole, for their lifetime
    VkDeviceSize size = 0;
};

enum class memory_kind {
    device_local, // DEVICE_LOCAL when a type has it, else any type the buffer allows
    host_visible, // HOST_VISIBLE | HOST_COHERENT, mapped
};

// The first memory type in `bits` with all of `want`.
std::optional<std::uint32_t> find_memory_type(const VkPhysicalDeviceMemoryProperties& memory, std::uint32_t bits,
                                              VkMemoryPropertyFlags want) noexcept;

// A buffer with its own dedicated memory and a device address (SHADER_DEVICE_ADDRESS is added to `usage`),
// made through `d` (a test's counting table sees the calls) from one of `memory`'s types.
rtas::result<buffer> make_buffer(const rtas::vk::dispatch& d, const VkPhysicalDeviceMemoryProperties& memory,
                                 VkDeviceSize size, VkBufferUsageFlags usage, memory_kind kind);
void destroy(const rtas::vk::dispatch& d, buffer& b) noexcept;
// The same on the device's own table.
inline rtas::result<buffer> make_buffer(const device_context& dev, VkDeviceSize size, VkBufferUsageFlags usage,
                                        memory_kind kind) {
    return make_buffer(dev.d, dev.memory, size, usage, kind);
}
inline void destroy(const device_context& dev, buffer& b) noexcept { destroy(dev.d, b); }

// A device-local buffer holding `size` bytes of `data`, copied through a staging buffer in one submit_and_wait on
// `cmd` (which must not be recording), with a barrier from the copy to `dst_stage` / `dst_access`.
rtas::result<buffer> make_device_buffer(const device_context& dev, VkCommandBuffer cmd, const void* data, VkDeviceSize size,
                                        VkBufferUsageFlags usage, VkPipelineStageFlags dst_stage,
                                        VkAccessFlags dst_access);

// ---- shader binding table ----

// The layout of a shader binding table of `group_count` groups with one record each, every group in its own region:
// each region starts at shaderGroupBaseAlignment and its record is the handle size rounded up to
// shaderGroupHandleAlignment (VUID-VkStridedDeviceAddressRegionKHR-stride-03694, VUID-vkCmdTraceRaysKHR-pRayGenShaderBindingTable-03682,
// -pMissShaderBindingTable-03685, -pHitShaderBindingTable-03689). `buffer_size` holds one base alignment extra: a
// buffer's device address is only aligned to its memory requirements, so the regions start at the first
// shaderGroupBaseAlignment boundary inside it.
struct sbt_layout {
    VkDeviceSize handle_size = 0;
    VkDeviceSize stride = 0;      // one record
    VkDeviceSize region = 0;      // distance between the starts of two regions
    VkDeviceSize base = 0;        // shaderGroupBaseAlignment
    VkDeviceSize buffer_size = 0; // what the SBT buffer needs
};
sbt_layout sbt_layout_for(const VkPhysicalDeviceRayTracingPipelinePropertiesKHR& p, std::uint32_t group_count) noexcept;

// The three regions a raygen / miss / hit pipeline traces with (callable empty).
struct sbt_regions {
    VkStridedDeviceAddressRegionKHR raygen{}, miss{}, hit{}, callable{};
};

// The handles of groups 0 (raygen), 1 (miss) and 2 (hit), as vkGetRayTracingShaderGroupHandlesKHR returned them
// (3 x layout.handle_size bytes), written into `mapped`, the host-visible memory of a buffer at device address
// `address` holding layout.buffer_size bytes (layout = sbt_layout_for(p, 3)). The raygen region's size equals its
// stride (VUID-vkCmdTraceRaysKHR-size-04023).
sbt_regions write_raygen_miss_hit_sbt(const sbt_layout& layout, std::span<const std::uint8_t> handles, void* mapped,
                                      VkDeviceAddress address) noexcept;

// ---- barriers ----

// One global memory barrier (vkCmdPipelineBarrier, Vulkan 1.0).
void memory_barrier(const device_context& dev, VkCommandBuffer cmd, VkPipelineStageFlags src_stage, VkAccessFlags src_access,
                    VkPipelineStageFlags dst_stage, VkAccessFlags dst_access) noexcept;

} // namespace rtas_support

#endif // RTAS_SUPPORT_VK_SUPPORT_HPP
