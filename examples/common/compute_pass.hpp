// A compute pipeline for the examples' passes: one descriptor set layout (the TLAS at the seed's set 0, binding 1,
// unless the pass traces nothing, plus storage buffers), push constants, and one descriptor set per frame in
// flight, so a frame's set is rewritten only after that frame's fence wait (a set in use by a pending command
// buffer must not be updated). Calls Vulkan by its global names: include it after <volk.h> (the tests) or let it
// include <vulkan/vulkan.h> (the examples, plain loader).
#pragma once

#ifndef VOLK_H_
#  include <vulkan/vulkan.h>
#endif

#include <cstdint>
#include <span>
#include <vector>

#include <rtas/vulkan/descriptors.hpp>
#include <rtas_support/vk_support.hpp>

#include "vk_check.hpp"

namespace example {

using buffer = rtas_support::buffer;

class compute_pass {
public:
    VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
    VkPipelineLayout layout = VK_NULL_HANDLE;
    VkPipeline pipeline = VK_NULL_HANDLE;
    VkDescriptorPool pool = VK_NULL_HANDLE;
    std::vector<VkDescriptorSet> sets; // one per frame in flight

    static constexpr std::uint32_t no_tlas = ~0u; // tlas_binding of a pass that traces no rays

    // spirv: a compute shader with the TLAS at set 0 `tlas_binding` (or none: no_tlas) and `storage_buffers`
    // storage buffers at the bindings listed; push_bytes of push constants. set_count descriptor sets: one per
    // frame in flight.
    compute_pass(VkDevice device, std::uint32_t set_count, std::span<const std::uint32_t> spirv,
                 std::uint32_t tlas_binding, std::span<const std::uint32_t> storage_buffers, std::uint32_t push_bytes)
        : device_(device) {
        std::vector<VkDescriptorSetLayoutBinding> b;
        if (tlas_binding != no_tlas)
            b.push_back(rtas::vk::tlas_layout_binding({.set = 0, .binding = tlas_binding, .stages = VK_SHADER_STAGE_COMPUTE_BIT}));
        for (std::uint32_t s : storage_buffers) {
            VkDescriptorSetLayoutBinding lb{};
            lb.binding = s;
            lb.descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_BUFFER;
            lb.descriptorCount = 1;
            lb.stageFlags = VK_SHADER_STAGE_COMPUTE_BIT;
            b.push_back(lb);
        }
        VkDescriptorSetLayoutCreateInfo dl{};
        dl.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO;
        dl.bindingCount = static_cast<std::uint32_t>(b.size());
        dl.pBindings = b.data();
        check(vkCreateDescriptorSetLayout(device_, &dl, nullptr, &set_layout), "vkCreateDescriptorSetLayout");

        VkPushConstantRange pc{VK_SHADER_STAGE_COMPUTE_BIT, 0, push_bytes};
        VkPipelineLayoutCreateInfo pl{};
        pl.sType = VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO;
        pl.setLayoutCount = 1;
        pl.pSetLayouts = &set_layout;
        pl.pushConstantRangeCount = push_bytes ? 1u : 0u;
        pl.pPushConstantRanges = &pc;
        check(vkCreatePipelineLayout(device_, &pl, nullptr, &layout), "vkCreatePipelineLayout");

        VkShaderModuleCreateInfo sm{};
        sm.sType = VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO;
        sm.codeSize = spirv.size_bytes();
        sm.pCode = spirv.data();
        VkShaderModule module = VK_NULL_HANDLE;
        check(vkCreateShaderModule(device_, &sm, nullptr, &module), "vkCreateShaderModule");
        VkComputePipelineCreateInfo cp{};
        cp.sType = VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO;
        cp.stage.sType = VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO;
        cp.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
        cp.stage.module = module;
        cp.stage.pName = "main";
        cp.layout = layout;
        check(vkCreateComputePipelines(device_, VK_NULL_HANDLE, 1, &cp, nullptr, &pipeline), "vkCreateComputePipelines");
        vkDestroyShaderModule(device_, module, nullptr);

        const std::uint32_t n = set_count;
        std::vector<VkDescriptorPoolSize> sizes;
        if (tlas_binding != no_tlas) sizes.push_back({VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, n});
        if (!storage_buffers.empty())
            sizes.push_back({VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, n * static_cast<std::uint32_t>(storage_buffers.size())});
        VkDescriptorPoolCreateInfo dp{};
        dp.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO;
        dp.maxSets = n;
        dp.poolSizeCount = static_cast<std::uint32_t>(sizes.size());
        dp.pPoolSizes = sizes.data();
        check(vkCreateDescriptorPool(device_, &dp, nullptr, &pool), "vkCreateDescriptorPool");
        std::vector<VkDescriptorSetLayout> layouts(n, set_layout);
        sets.resize(n);
        VkDescriptorSetAllocateInfo da{};
        da.sType = VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO;
        da.descriptorPool = pool;
        da.descriptorSetCount = n;
        da.pSetLayouts = layouts.data();
        check(vkAllocateDescriptorSets(device_, &da, sets.data()), "vkAllocateDescriptorSets");
    }

    compute_pass(const compute_pass&) = delete;
    compute_pass& operator=(const compute_pass&) = delete;
    ~compute_pass() { destroy(); }

    // Call before the device is destroyed (context::finish()), once the device is idle.
    void destroy() {
        if (device_ == VK_NULL_HANDLE) return;
        vkDestroyDescriptorPool(device_, pool, nullptr);
        vkDestroyPipeline(device_, pipeline, nullptr);
        vkDestroyPipelineLayout(device_, layout, nullptr);
        vkDestroyDescriptorSetLayout(device_, set_layout, nullptr);
        device_ = VK_NULL_HANDLE;
    }

    // Points `binding` of set `slot` at the whole of `b`. Only while that slot's frame is not pending.
    void write_buffer(std::uint32_t slot, std::uint32_t binding, const buffer& b) const {
        VkDescriptorBufferInfo bi{b.handle, 0, VK_WHOLE_SIZE};
        VkWriteDescriptorSet w{};
        w.sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET;
        w.dstSet = sets[slot];
        w.dstBinding = binding;
        w.descriptorCount = 1;
        w.descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_BUFFER;
        w.pBufferInfo = &bi;
        vkUpdateDescriptorSets(device_, 1, &w, 0, nullptr);
    }

    // Binds the pipeline and set `slot`, pushes `push` and dispatches.
    void dispatch(VkCommandBuffer cmd, std::uint32_t slot, const void* push, std::uint32_t push_bytes, std::uint32_t x,
                  std::uint32_t y = 1, std::uint32_t z = 1) const {
        vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline);
        vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, layout, 0, 1, &sets[slot], 0, nullptr);
        if (push_bytes) vkCmdPushConstants(cmd, layout, VK_SHADER_STAGE_COMPUTE_BIT, 0, push_bytes, push);
        vkCmdDispatch(cmd, x, y, z);
    }

private:
    VkDevice device_ = VK_NULL_HANDLE;
};

} // namespace example
