#ifndef RTAS_VULKAN_MEMORY_BUDGET_HPP
#define RTAS_VULKAN_MEMORY_BUDGET_HPP

// The device's own view of memory headroom (VK_EXT_memory_budget), turned into the BLAS cache's byte budget.
//
// With the extension supported by the physical device, vkGetPhysicalDeviceMemoryProperties2 with
// VkPhysicalDeviceMemoryBudgetPropertiesEXT chained reports, per heap, the budget the process may use (heapBudget)
// and what it uses now (heapUsage). As physical-device-level functionality of a device extension it may be queried
// whenever vkEnumerateDeviceExtensionProperties lists the extension, enabled on the device or not (Vulkan spec,
// "Extending Physical Device Core Functionality"); without it the struct is never chained
// (VUID-VkPhysicalDeviceMemoryProperties2-pNext-pNext) and supported() is false.
//
// The byte budget rtas aims for is fraction * (heapBudget - other usage), where other usage is heapUsage minus the
// BLAS bytes rtas holds (the cache's resident bytes): the engine's textures and buffers, and rtas's own scratch and
// TLAS memory, which it does not evict. Re-read each frame; the manager writes it into a policy with a byte_budget
// member (rtas::lru_policy) before the policy runs, and leaves the configured number when the extension is absent.
// Pure queries: nothing is created, nothing is kept but the heap index.

#include <algorithm>
#include <cstdint>
#include <optional>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/features.hpp"

namespace rtas::vk {

struct memory_budget_options {
    // Follow the reported budget (opt-in). false: the policy's configured byte budget, always.
    bool enabled = false;
    // Share of the headroom (heapBudget - other usage) the BLAS cache may fill. In (0, 1].
    double fraction = 0.5;
    // The heap to follow. VK_MAX_MEMORY_HEAPS: the largest DEVICE_LOCAL heap (where acceleration structures live).
    std::uint32_t heap_index = VK_MAX_MEMORY_HEAPS;
};

// One reading of the followed heap.
struct memory_budget_reading {
    std::uint32_t heap = 0;
    VkDeviceSize heap_size = 0;
    VkDeviceSize heap_budget = 0; // VkPhysicalDeviceMemoryBudgetPropertiesEXT::heapBudget
    VkDeviceSize heap_usage = 0;  // heapUsage

    // fraction * (heap_budget - (heap_usage - own)), own = bytes rtas holds in the heap and may evict (counted
    // at most up to heap_usage); 0 when other usage fills the budget.
    std::uint64_t byte_budget(std::uint64_t own, double fraction) const noexcept {
        const VkDeviceSize others = heap_usage - std::min<VkDeviceSize>(own, heap_usage);
        if (others >= heap_budget) return 0;
        return static_cast<std::uint64_t>(static_cast<double>(heap_budget - others) * fraction);
    }
};

class device_memory_budget {
public:
    // Finds out whether the physical device supports VK_EXT_memory_budget and picks the heap.
    static device_memory_budget create(const dispatch& d, const memory_budget_options& options = {}) {
        device_memory_budget b;
        b.d_ = &d;
        b.options_ = options;
        std::uint32_t count = 0;
        if (d.EnumerateDeviceExtensionProperties(d.physical_device, nullptr, &count, nullptr) == VK_SUCCESS) {
            std::vector<VkExtensionProperties> list(count);
            if (d.EnumerateDeviceExtensionProperties(d.physical_device, nullptr, &count, list.data()) >= VK_SUCCESS) {
                list.resize(count);
                b.supported_ = detail::has_extension(list, VK_EXT_MEMORY_BUDGET_EXTENSION_NAME);
            }
        }
        VkPhysicalDeviceMemoryProperties mp{};
        d.GetPhysicalDeviceMemoryProperties(d.physical_device, &mp);
        b.heap_ = options.heap_index;
        if (b.heap_ >= mp.memoryHeapCount) {
            b.heap_ = 0;
            VkDeviceSize best = 0;
            for (std::uint32_t h = 0; h < mp.memoryHeapCount; ++h)
                if ((mp.memoryHeaps[h].flags & VK_MEMORY_HEAP_DEVICE_LOCAL_BIT) != 0 && mp.memoryHeaps[h].size > best) {
                    best = mp.memoryHeaps[h].size;
                    b.heap_ = h;
                }
        }
        return b;
    }

    device_memory_budget() = default;

    // The physical device lists VK_EXT_memory_budget.
    bool supported() const noexcept { return supported_; }
    // Following the device: enabled in the options and supported.
    bool active() const noexcept { return supported_ && options_.enabled; }
    std::uint32_t heap() const noexcept { return heap_; }
    const memory_budget_options& options() const noexcept { return options_; }

    // The followed heap's budget and usage now; none without the extension.
    std::optional<memory_budget_reading> read() const {
        if (!supported_) return std::nullopt;
        auto budget = make_info<VkPhysicalDeviceMemoryBudgetPropertiesEXT>(
            VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MEMORY_BUDGET_PROPERTIES_EXT);
        auto mp = make_info<VkPhysicalDeviceMemoryProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MEMORY_PROPERTIES_2);
        mp.pNext = &budget;
        d_->GetPhysicalDeviceMemoryProperties2(d_->physical_device, &mp);
        if (heap_ >= mp.memoryProperties.memoryHeapCount) return std::nullopt;
        return memory_budget_reading{heap_, mp.memoryProperties.memoryHeaps[heap_].size, budget.heapBudget[heap_],
                                     budget.heapUsage[heap_]};
    }

private:
    const dispatch* d_ = nullptr;
    memory_budget_options options_{};
    bool supported_ = false;
    std::uint32_t heap_ = 0;
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_MEMORY_BUDGET_HPP
