// Shared set-up for the rtas examples: a Vulkan 1.2+ instance and device through the PLAIN LOADER (the tests use
// volk, so rtas is shown working both ways), with the ray-tracing features rtas::vk::query_features asks for,
// frames in flight with their own command buffers and fences, and VK_LAYER_KHRONOS_validation with
// synchronization validation whenever the layer is installed (pass --no-validation to skip it). Any validation
// message makes the example exit non-zero. The examples own submission and fence waits; rtas never does.
// The bootstrap itself (instance, device pick, device, buffers) is rtas_support's, shared with the tests and
// bench_gpu; this file adds what only the examples want (frames in flight, flags, exit on error).
#pragma once

// rtas's RTAS_ASSERT comes from the examples' config/rtas_config.hpp (rtas/config.hpp finds it on the include
// path), so no include order matters.

#include <vulkan/vulkan.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>
#include <rtas_support/vk_support.hpp>

#include "vk_check.hpp"

#ifndef RTAS_EXAMPLE_CONFIG
#  error "examples/config/rtas_config.hpp was not found: link the example to rtas_example_config"
#endif

namespace example {

template <class T>
T must(rtas::result<T> r) {
    if (!r) fail(r.error().message);
    return std::move(*r);
}
inline void must(rtas::result<void> r) {
    if (!r) fail(r.error().message);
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

using buffer = rtas_support::buffer;

// The device (rtas_support's: handles, queue, pool, rtas's table `d`, the feature report, memory properties),
// its instance, and frames in flight.
class context : public rtas_support::device_context {
public:
    rtas_support::instance inst;
    std::string device_name;
    bool validation = false;

    // Frames in flight: one command buffer and one fence each.
    std::uint32_t frames_in_flight = 2;
    std::vector<VkCommandBuffer> frame_cmd;
    std::vector<VkFence> frame_fence;

    context(int argc, char** argv, std::uint32_t frames = 2) : frames_in_flight(frames) {
        inst = must(rtas_support::create_instance(
            {.get_instance_proc_addr = &vkGetInstanceProcAddr,
             .application_name = "rtas-example",
             .api_version = VK_API_VERSION_1_2,
             .validation = has_flag(argc, argv, "--no-validation") ? rtas_support::validation::off
                                                                     : rtas_support::validation::if_installed}));
        validation = inst.validation;

        // The first device that has everything rtas asks for by default (ray query); say what the others lack.
        const rtas::vk::feature_request wanted[] = {{}};
        auto candidates = must(rtas_support::list_devices(inst, wanted));
        for (const auto& c : candidates)
            if (!c.supported) std::fprintf(stderr, "skipping %s: %s\n", c.properties.deviceName, c.why.c_str());
        auto chosen = rtas_support::pick_device(candidates);
        if (!chosen) fail("no Vulkan device with acceleration structures and ray query");
        // The examples' shaders read buffer device addresses as uvec2 (GL_EXT_buffer_reference_uvec2), so no core
        // feature beyond rtas's is needed (the tests' fixture device runs them too).
        static_cast<rtas_support::device_context&>(*this) =
            must(rtas_support::create_device(inst, candidates[*chosen]));
        device_name = properties.deviceName;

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
        if (const int n = inst.validation_messages(); n > 0) {
            std::fprintf(stderr, "%d validation message(s)\n", n);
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
        must(rtas_support::begin_commands(*this, frame_cmd[slot]));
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
        if (auto type = rtas_support::find_memory_type(memory, bits, want)) return *type;
        fail("no suitable memory type");
    }

    // A buffer with its own memory and device address (the examples' geometry and images; rtas sub-allocates its own).
    buffer make_buffer(VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) const {
        return must(rtas_support::make_buffer(*this, size, usage,
                                              host_visible ? rtas_support::memory_kind::host_visible
                                                           : rtas_support::memory_kind::device_local));
    }

    void destroy(buffer& b) const { rtas_support::destroy(*this, b); }

    // Records a barrier that makes compute-shader writes visible to host reads after the fence wait.
    void compute_to_host_barrier(VkCommandBuffer cmd) const {
        rtas_support::memory_barrier(*this, cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                                     VK_PIPELINE_STAGE_HOST_BIT, VK_ACCESS_HOST_READ_BIT);
    }

private:
    void destroy() {
        if (inst.handle == VK_NULL_HANDLE) return;
        if (device != VK_NULL_HANDLE) {
            vkDeviceWaitIdle(device);
            for (auto f : frame_fence) vkDestroyFence(device, f, nullptr);
            frame_fence.clear();
            rtas_support::destroy(static_cast<rtas_support::device_context&>(*this));
        }
        rtas_support::destroy(inst);
    }
};

} // namespace example
