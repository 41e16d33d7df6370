#ifndef RTAS_VULKAN_DESCRIPTORS_HPP
#define RTAS_VULKAN_DESCRIPTORS_HPP

// The TLAS descriptor: the layout binding to add to the engine's set layout (by default set 0, binding 1, added
// when acceleration structures are supported) and the descriptor write that points it at a TLAS.

#include <cstdint>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

// Where the TLAS is bound: set 0, binding 1, read by fragment and compute shaders, unless the engine says otherwise.
struct tlas_binding {
    std::uint32_t set = 0;
    std::uint32_t binding = 1;
    VkShaderStageFlags stages = VK_SHADER_STAGE_FRAGMENT_BIT | VK_SHADER_STAGE_COMPUTE_BIT;
};

// A VkDescriptorSetLayoutBinding of one acceleration structure at `b.binding`, visible to `b.stages`.
inline VkDescriptorSetLayoutBinding tlas_layout_binding(const tlas_binding& b = {}) {
    VkDescriptorSetLayoutBinding lb{};
    lb.binding = b.binding;
    lb.descriptorType = VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR;
    lb.descriptorCount = 1;
    lb.stageFlags = b.stages;
    return lb;
}

// A descriptor write for one TLAS. Holds the pNext struct it points to: keep the object alive (and unmoved)
// until vkUpdateDescriptorSets returns. Copying re-points the copy at its own pNext.
struct tlas_write {
    VkWriteDescriptorSetAccelerationStructureKHR as_info = make_info<VkWriteDescriptorSetAccelerationStructureKHR>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET_ACCELERATION_STRUCTURE_KHR);
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE;
    VkWriteDescriptorSet write = make_info<VkWriteDescriptorSet>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET);

    tlas_write(VkDescriptorSet set, VkAccelerationStructureKHR t, std::uint32_t binding, std::uint32_t array_element = 0)
        : tlas(t) {
        as_info.accelerationStructureCount = 1;
        write.dstSet = set;
        write.dstBinding = binding;
        write.dstArrayElement = array_element;
        write.descriptorCount = 1;
        write.descriptorType = VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR;
        relink();
    }
    tlas_write(const tlas_write& o) : as_info(o.as_info), tlas(o.tlas), write(o.write) { relink(); }
    tlas_write& operator=(const tlas_write& o) {
        as_info = o.as_info; tlas = o.tlas; write = o.write; relink();
        return *this;
    }
    const VkWriteDescriptorSet& get() const { return write; }

private:
    void relink() { as_info.pAccelerationStructures = &tlas; write.pNext = &as_info; }
};

// Writes `tlas` into `set` at `binding` now (vkUpdateDescriptorSets). The set must not be in use by pending
// command buffers unless it was allocated from an update-after-bind layout. Errors, nothing written:
// errc::invalid_argument for a null TLAS (writing VK_NULL_HANDLE needs the nullDescriptor feature, which rtas does
// not ask for: VUID-VkWriteDescriptorSetAccelerationStructureKHR-pAccelerationStructures-03580) or a null set.
inline result<void> write_tlas_descriptor(const dispatch& d, VkDescriptorSet set, VkAccelerationStructureKHR tlas,
                                          std::uint32_t binding, std::uint32_t array_element = 0) {
    if (tlas == VK_NULL_HANDLE)
        return make_error(errc::invalid_argument, "write_tlas_descriptor: null TLAS (no TLAS built yet?)");
    if (set == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "write_tlas_descriptor: null descriptor set");
    tlas_write w(set, tlas, binding, array_element);
    d.UpdateDescriptorSets(d.device, 1, &w.get(), 0, nullptr);
    return {};
}

} // namespace rtas::vk

#endif // RTAS_VULKAN_DESCRIPTORS_HPP
