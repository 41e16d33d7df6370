// custom_allocator: rtas on an engine's own allocator. The engine here has a VMA-shaped allocator of its own
// (`engine_memory`: an allocator object, opaque allocation handles, create_buffer/destroy_buffer, persistently
// mapped host memory, flush_allocation), in the style of an engine wrapping VMA; rtas reaches it through a small
// adapter that satisfies rtas::vk::allocator (allocate / free / flush). The engine allocator gives every request a
// buffer and memory of its own (VMA's dedicated allocations); a real engine would pool, as VMA does.
//
// The example builds a BLAS and a TLAS with the manager on that allocator, traces a 4x4 grid of rays (hello's
// shader), and checks: every hit is right, rtas flushed the instance memory it wrote (the concept requires flush
// even where the memory is coherent), every range honoured its requested alignment, and after shutdown every
// allocation came back to the engine. Exits non-zero otherwise, or if validation said anything.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "common/example_context.hpp"
#include "common/hello_trace.hpp"
#include "common/hello_scene.hpp"

#include <rtas/vulkan/manager.hpp>

#include "rtas_custom_allocator_shaders.hpp"

// ---- the engine's allocator (stands in for VMA; an engine would have its own wrapper around vmaCreateBuffer) ----
namespace engine_memory {

enum class memory_usage { gpu_only, cpu_to_gpu, gpu_to_cpu }; // VMA_MEMORY_USAGE_GPU_ONLY / _CPU_TO_GPU / _GPU_TO_CPU

struct allocation_create_info {
    memory_usage usage = memory_usage::gpu_only;
    bool mapped = false; // VMA_ALLOCATION_CREATE_MAPPED_BIT: mapped for the allocation's lifetime
};

struct allocation_info { // VmaAllocationInfo
    VkDeviceMemory memory = VK_NULL_HANDLE;
    VkDeviceSize offset = 0;
    VkDeviceSize size = 0;
    void* mapped_data = nullptr;
};

struct allocation_t {
    allocation_info info;
    VkMemoryPropertyFlags flags = 0;
};
using allocation = allocation_t*; // VmaAllocation: an opaque handle

struct statistics {
    std::uint32_t live = 0;        // allocations not yet destroyed
    std::uint32_t total = 0;       // allocations ever made
    std::uint32_t flushes = 0;     // flush_allocation calls
    std::uint32_t flushed_ranges = 0; // vkFlushMappedMemoryRanges calls (non-coherent memory only)
};

class allocator { // VmaAllocator
public:
    allocator(const rtas::vk::dispatch& d, VkDeviceSize non_coherent_atom) : d_(&d), atom_(non_coherent_atom) {
        d.GetPhysicalDeviceMemoryProperties(d.physical_device, &memory_);
    }

    // vmaCreateBuffer: a buffer bound to its own memory (a dedicated allocation).
    VkResult create_buffer(const VkBufferCreateInfo& bci, const allocation_create_info& aci, VkBuffer* buffer,
                           allocation* out, allocation_info* info) {
        if (VkResult r = d_->CreateBuffer(d_->device, &bci, nullptr, buffer); r != VK_SUCCESS) return r;
        VkMemoryRequirements req{};
        d_->GetBufferMemoryRequirements(d_->device, *buffer, &req);
        const bool host = aci.usage != memory_usage::gpu_only;
        const VkMemoryPropertyFlags want =
            aci.usage == memory_usage::gpu_to_cpu ? VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT
            : host                                ? VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT
                                                  : VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT;
        std::uint32_t type = UINT32_MAX;
        for (std::uint32_t i = 0; i < memory_.memoryTypeCount && type == UINT32_MAX; ++i)
            if ((req.memoryTypeBits & (1u << i)) && (memory_.memoryTypes[i].propertyFlags & want) == want) type = i;
        if (type == UINT32_MAX) {
            d_->DestroyBuffer(d_->device, *buffer, nullptr);
            return VK_ERROR_FEATURE_NOT_PRESENT;
        }
        VkMemoryAllocateFlagsInfo fl{};
        fl.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO;
        fl.flags = VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT;
        VkMemoryAllocateInfo mai{};
        mai.sType = VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO;
        mai.pNext = &fl;
        mai.allocationSize = req.size;
        mai.memoryTypeIndex = type;
        auto* a = new allocation_t{};
        a->flags = memory_.memoryTypes[type].propertyFlags;
        a->info.size = req.size;
        VkResult r = d_->AllocateMemory(d_->device, &mai, nullptr, &a->info.memory);
        if (r == VK_SUCCESS) r = d_->BindBufferMemory(d_->device, *buffer, a->info.memory, 0);
        if (r == VK_SUCCESS && aci.mapped && host)
            r = d_->MapMemory(d_->device, a->info.memory, 0, VK_WHOLE_SIZE, 0, &a->info.mapped_data);
        if (r != VK_SUCCESS) {
            if (a->info.memory) d_->FreeMemory(d_->device, a->info.memory, nullptr);
            d_->DestroyBuffer(d_->device, *buffer, nullptr);
            delete a;
            return r;
        }
        ++stats_.live;
        ++stats_.total;
        *out = a;
        *info = a->info;
        return VK_SUCCESS;
    }

    // vmaDestroyBuffer
    void destroy_buffer(VkBuffer buffer, allocation a) {
        d_->DestroyBuffer(d_->device, buffer, nullptr);
        d_->FreeMemory(d_->device, a->info.memory, nullptr);
        delete a;
        --stats_.live;
    }

    // vmaFlushAllocation: offset and size relative to the allocation; a no-op on HOST_COHERENT memory.
    VkResult flush_allocation(allocation a, VkDeviceSize offset, VkDeviceSize size) {
        ++stats_.flushes;
        if (a->flags & VK_MEMORY_PROPERTY_HOST_COHERENT_BIT) return VK_SUCCESS;
        ++stats_.flushed_ranges;
        const VkDeviceSize begin = (a->info.offset + offset) / atom_ * atom_;
        const VkDeviceSize end = std::min(a->info.size, (a->info.offset + offset + size + atom_ - 1) / atom_ * atom_);
        VkMappedMemoryRange range{};
        range.sType = VK_STRUCTURE_TYPE_MAPPED_MEMORY_RANGE;
        range.memory = a->info.memory;
        range.offset = begin;
        range.size = end - begin;
        return d_->FlushMappedMemoryRanges(d_->device, 1, &range);
    }

    const statistics& stats() const { return stats_; }

private:
    const rtas::vk::dispatch* d_;
    VkDeviceSize atom_;
    VkPhysicalDeviceMemoryProperties memory_{};
    statistics stats_{};
};

} // namespace engine_memory

// ---- the adapter: rtas::vk::allocator on top of the engine's allocator ----------------------------------------
// allocate: one engine buffer per request, with the usage flags rtas needs for the kind. The concept wants the
// range's offset AND device address aligned to request.alignment; a buffer's device address is only aligned to its
// memory requirements, so the adapter asks for alignment - 1 extra bytes and starts the range at the first aligned
// address inside the buffer. flush: the engine's flush_allocation, at the range's offset in the buffer.
class engine_allocator_adapter {
public:
    explicit engine_allocator_adapter(engine_memory::allocator& a, const rtas::vk::dispatch& d) : engine_(&a), d_(&d) {}

    rtas::result<rtas::vk::allocation> allocate(const rtas::vk::allocation_request& r) {
        if (r.size == 0 || r.alignment == 0 || (r.alignment & (r.alignment - 1)) != 0)
            return rtas::make_error(rtas::errc::invalid_argument, "engine allocator: zero size or bad alignment");
        VkBufferCreateInfo bci{};
        bci.sType = VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO;
        bci.size = r.size + r.alignment - 1;
        bci.usage = VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
        engine_memory::allocation_create_info aci{};
        switch (r.kind) {
        case rtas::vk::memory_kind::acceleration_structure:
            bci.usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR;
            break;
        case rtas::vk::memory_kind::scratch: bci.usage |= VK_BUFFER_USAGE_STORAGE_BUFFER_BIT; break;
        case rtas::vk::memory_kind::upload:
            bci.usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
                         VK_BUFFER_USAGE_TRANSFER_SRC_BIT | VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
            aci = {.usage = engine_memory::memory_usage::cpu_to_gpu, .mapped = true};
            break;
        case rtas::vk::memory_kind::device_instances:
            bci.usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR |
                         VK_BUFFER_USAGE_TRANSFER_DST_BIT | VK_BUFFER_USAGE_TRANSFER_SRC_BIT |
                         VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
            break;
        case rtas::vk::memory_kind::readback:
            bci.usage |= VK_BUFFER_USAGE_TRANSFER_DST_BIT;
            aci = {.usage = engine_memory::memory_usage::gpu_to_cpu, .mapped = true};
            break;
        }
        VkBuffer buffer = VK_NULL_HANDLE;
        engine_memory::allocation a = nullptr;
        engine_memory::allocation_info info{};
        if (VkResult vr = engine_->create_buffer(bci, aci, &buffer, &a, &info); vr != VK_SUCCESS)
            return rtas::make_vk_error(vr, "engine allocator: create_buffer failed");
        VkBufferDeviceAddressInfo ai{};
        ai.sType = VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO;
        ai.buffer = buffer;
        const VkDeviceAddress base = d_->GetBufferDeviceAddress(d_->device, &ai);
        const VkDeviceAddress aligned = (base + r.alignment - 1) & ~(r.alignment - 1);
        rtas::vk::allocation out;
        out.buffer = buffer;
        out.offset = aligned - base;
        out.size = r.size;
        out.address = aligned;
        out.mapped = info.mapped_data != nullptr ? static_cast<char*>(info.mapped_data) + out.offset : nullptr;
        out.block = 0;
        out.id = reinterpret_cast<std::uintptr_t>(a);
        // The concept wants both aligned; the address is by construction, the offset is when the buffer's own
        // address is (its memory requirements' alignment is at least request.alignment).
        if (out.offset % r.alignment != 0 || out.address % r.alignment != 0) ++misaligned_;
        return out;
    }

    void free(const rtas::vk::allocation& a) {
        engine_->destroy_buffer(a.buffer, reinterpret_cast<engine_memory::allocation>(static_cast<std::uintptr_t>(a.id)));
    }

    rtas::result<void> flush(const rtas::vk::allocation& a, VkDeviceSize offset, VkDeviceSize size) {
        auto* h = reinterpret_cast<engine_memory::allocation>(static_cast<std::uintptr_t>(a.id));
        if (VkResult vr = engine_->flush_allocation(h, a.offset + offset, size); vr != VK_SUCCESS)
            return rtas::make_vk_error(vr, "engine allocator: flush_allocation failed");
        return {};
    }

    int misaligned() const { return misaligned_; }

private:
    engine_memory::allocator* engine_;
    const rtas::vk::dispatch* d_;
    int misaligned_ = 0;
};
static_assert(rtas::vk::allocator<engine_allocator_adapter>);

namespace {
constexpr std::uint64_t frames = 4;
} // namespace

int main(int argc, char** argv) {
    example::context ctx(argc, argv);
    engine_memory::allocator engine(ctx.d, ctx.properties.limits.nonCoherentAtomSize);
    engine_allocator_adapter adapter(engine, ctx.d);

    example::hello_scene scene(ctx); // hello's ground and tile, traced by hello's shader
    const example::DrawList& draw = scene.draw;

    // The manager on the engine's allocator: the Allocator template parameter and the external_allocator pointer.
    using manager = rtas::vk::basic_manager<rtas::keep_all_policy, engine_allocator_adapter>;
    rtas::vk::manager_create_info info;
    info.frames_in_flight = ctx.frames_in_flight;
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    auto created = manager::create(ctx.d, info, &adapter);
    if (!created) example::fail(created.error().message);
    manager rt = std::move(*created);

    example::hello_trace trace(ctx, hello_comp); // the 4x4 grid, one hit buffer per frame in flight

    std::uint32_t live_during = 0;
    for (std::uint64_t f = 1; f <= frames; ++f) {
        VkCommandBuffer cmd = ctx.begin_frame(f);
        if (auto begun = rt.begin_frame(f, ctx.completed_before(f)); !begun) example::fail(begun.error().message);
        (void)rt.pump(cmd);
        auto tlas = rt.build_tlas(cmd, draw);
        if (!tlas) example::fail(tlas.error().message);
        trace.record(cmd, rt, f);
        ctx.compute_to_host_barrier(cmd);
        ctx.end_frame(f);
        live_during = engine.stats().live;
    }
    ctx.wait_idle();

    int wrong = 0;
    const auto* h = trace.hits(frames);
    for (int i = 0; i < 16; ++i) {
        const char want = example::hello_expected[i / 4][i % 4];
        const float want_t = example::hello_expected_t(want);
        if (h[2 * i] < 0 || static_cast<char>(h[2 * i + 1]) != want || std::fabs(h[2 * i] - want_t) > 1e-4f) ++wrong;
    }

    rt.shutdown();
    trace.destroy();
    scene.destroy(ctx);

    const auto& st = engine.stats();
    std::printf("engine allocator: %u allocations made, %u live while running, %u left after shutdown; "
                "%u flushes (%u on non-coherent memory)\n",
                st.total, live_during, st.live, st.flushes, st.flushed_ranges);
    if (wrong) std::fprintf(stderr, "custom_allocator: %d ray(s) saw the wrong thing\n", wrong);
    if (live_during == 0) { std::fprintf(stderr, "custom_allocator: rtas allocated nothing from the engine\n"); ++wrong; }
    if (st.live != 0) { std::fprintf(stderr, "custom_allocator: %u allocation(s) not given back\n", st.live); ++wrong; }
    if (st.flushes == 0) { std::fprintf(stderr, "custom_allocator: rtas never flushed its instance writes\n"); ++wrong; }
    if (adapter.misaligned() != 0) { std::fprintf(stderr, "custom_allocator: misaligned ranges\n"); ++wrong; }
    if (!wrong) std::printf("custom_allocator: the BLAS and TLAS on the engine's allocator trace right\n");
    const int rc = ctx.finish();
    return wrong ? 1 : rc;
}
