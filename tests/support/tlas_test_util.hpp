// Test-side helpers for TLAS tests: a simple allocator that satisfies rtas::vk::allocator (one VkBuffer and one
// VkDeviceMemory per allocation, made by rtas_support through the dispatch table it is given, so counting tables see them), a frame ring of
// real command buffers and fences, a small scene of hand-built BLAS instanced on a grid, and GPU-vs-CPU comparison.
#pragma once

#include "support/gpu_fixture.hpp"

#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include <rtas/vulkan/memory.hpp>

namespace rtas_test {

// One buffer + memory per allocation. Counts allocations per kind; fail_next makes the next allocate() fail.
class simple_allocator {
public:
    explicit simple_allocator(const rtas::vk::dispatch* d) : d_(d) {}
    simple_allocator(const simple_allocator&) = delete;
    simple_allocator& operator=(const simple_allocator&) = delete;
    ~simple_allocator() { CHECK(live == 0); }

    // Host-coherent memory only: nothing to flush (counted).
    rtas::result<void> flush(const rtas::vk::allocation&, VkDeviceSize, VkDeviceSize) {
        ++flushes;
        return {};
    }
    rtas::result<rtas::vk::allocation> allocate(const rtas::vk::allocation_request& r) {
        using rtas::vk::memory_kind;
        if (r.size == 0 || (r.alignment & (r.alignment - 1)) != 0)
            return rtas::make_error(rtas::errc::invalid_argument, "simple_allocator: bad request");
        if (inflate != 1) {
            // A rounding allocator: the buffer (and the reported size) are `inflate` times the request.
            rtas::vk::allocation_request big = r;
            big.size = r.size * inflate;
            const std::uint32_t keep = inflate;
            inflate = 1;
            auto a = allocate(big);
            inflate = keep;
            return a;
        }
        if (fail_next) {
            fail_next = false;
            return rtas::make_error(rtas::errc::out_of_device_memory, "simple_allocator: injected failure",
                                    VK_ERROR_OUT_OF_DEVICE_MEMORY);
        }
        VkBufferUsageFlags usage = VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT;
        bool host = false;
        switch (r.kind) {
        case memory_kind::acceleration_structure: usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR; break;
        case memory_kind::scratch: usage |= VK_BUFFER_USAGE_STORAGE_BUFFER_BIT; break;
        case memory_kind::upload:
            usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_TRANSFER_SRC_BIT;
            host = true;
            break;
        case memory_kind::device_instances:
            usage |= VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_TRANSFER_DST_BIT |
                     VK_BUFFER_USAGE_TRANSFER_SRC_BIT | VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;
            break;
        case memory_kind::readback:
            usage |= VK_BUFFER_USAGE_TRANSFER_DST_BIT;
            host = true;
            break;
        }
        // Through d_, so a counting table sees these calls too.
        auto b = rtas_support::make_buffer(*d_, gpu().memory, r.size, usage,
                                           host ? rtas_support::memory_kind::host_visible
                                                : rtas_support::memory_kind::device_local);
        if (!b) return rtas::make_error(rtas::errc::out_of_device_memory, "simple_allocator: " + b.error().message);
        rtas::vk::allocation a{};
        a.buffer = b->handle;
        a.address = b->address;
        a.mapped = b->mapped;
        REQUIRE(a.address % r.alignment == 0);
        a.size = r.size;
        a.id = reinterpret_cast<std::uint64_t>(b->memory);
        ++allocations[static_cast<int>(r.kind)];
        ++live;
        return a;
    }

    void free(const rtas::vk::allocation& a) {
        rtas_support::buffer b{.handle = a.buffer, .memory = reinterpret_cast<VkDeviceMemory>(a.id)};
        rtas_support::destroy(*d_, b);
        --live;
    }

    int allocations[5] = {0, 0, 0, 0, 0}; // by memory_kind
    int live = 0;
    int flushes = 0; // flush() calls
    bool fail_next = false;
    std::uint32_t inflate = 1; // > 1: allocations are that many times larger than asked (and say so)

    int count(rtas::vk::memory_kind k) const { return allocations[static_cast<int>(k)]; }

private:
    const rtas::vk::dispatch* d_;
};

// Real frames in flight on the test side: one command buffer and one fence per slot.
class frame_ring {
public:
    explicit frame_ring(std::uint32_t frames) : cmd_(frames), fence_(frames), pending_(frames, false), frames_(frames, 0) {
        auto& c = gpu();
        VkCommandBufferAllocateInfo ai{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
        ai.commandPool = c.pool;
        ai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
        ai.commandBufferCount = frames;
        REQUIRE(vkAllocateCommandBuffers(c.device, &ai, cmd_.data()) == VK_SUCCESS);
        VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
        for (auto& f : fence_) REQUIRE(vkCreateFence(c.device, &fci, nullptr, &f) == VK_SUCCESS);
    }
    ~frame_ring() {
        auto& c = gpu();
        wait_all();
        for (auto f : fence_) vkDestroyFence(c.device, f, nullptr);
        vkFreeCommandBuffers(c.device, c.pool, static_cast<std::uint32_t>(cmd_.size()), cmd_.data());
    }
    // Waits for the frame that last used this slot (frame - frames), then begins its command buffer.
    VkCommandBuffer begin(std::uint64_t frame) {
        const std::size_t s = frame % cmd_.size();
        wait_slot(s);
        VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
        bi.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
        REQUIRE(vkResetCommandBuffer(cmd_[s], 0) == VK_SUCCESS);
        REQUIRE(vkBeginCommandBuffer(cmd_[s], &bi) == VK_SUCCESS);
        return cmd_[s];
    }
    void submit(std::uint64_t frame) {
        auto& c = gpu();
        const std::size_t s = frame % cmd_.size();
        REQUIRE(vkEndCommandBuffer(cmd_[s]) == VK_SUCCESS);
        VkSubmitInfo si{VK_STRUCTURE_TYPE_SUBMIT_INFO};
        si.commandBufferCount = 1;
        si.pCommandBuffers = &cmd_[s];
        REQUIRE(vkQueueSubmit(c.queue, 1, &si, fence_[s]) == VK_SUCCESS);
        pending_[s] = true;
        frames_[s] = frame;
    }
    void wait(std::uint64_t frame) { wait_slot(frame % cmd_.size()); }
    void wait_all() {
        for (std::size_t s = 0; s < cmd_.size(); ++s) wait_slot(s);
    }
    // Newest frame known complete (+1; 0 means none yet).
    std::uint64_t completed_plus_one() const { return completed_plus_one_; }

private:
    void wait_slot(std::size_t s) {
        if (!pending_[s]) return;
        auto& c = gpu();
        REQUIRE(vkWaitForFences(c.device, 1, &fence_[s], VK_TRUE, UINT64_MAX) == VK_SUCCESS);
        REQUIRE(vkResetFences(c.device, 1, &fence_[s]) == VK_SUCCESS);
        pending_[s] = false;
        completed_plus_one_ = std::max(completed_plus_one_, frames_[s] + 1);
    }
    std::vector<VkCommandBuffer> cmd_;
    std::vector<VkFence> fence_;
    std::vector<bool> pending_;
    std::vector<std::uint64_t> frames_;
    std::uint64_t completed_plus_one_ = 0;
};

// Two hand-built BLAS: a unit quad (2 triangles) and one triangle, both on z = 0, centred at the origin.
struct test_blas {
    hand_as quad, tri;
    std::vector<vec3> quad_tris, tri_tris; // local-space triangles, 3 vertices each

    test_blas() {
        const std::vector<float> qv = {-0.5f, -0.5f, 0, 0.5f, -0.5f, 0, -0.5f, 0.5f, 0, 0.5f, 0.5f, 0};
        const std::vector<std::uint32_t> qi = {0, 1, 3, 0, 3, 2};
        const std::vector<float> tv = {-0.5f, -0.5f, 0, 0.5f, -0.5f, 0, 0.0f, 0.5f, 0};
        const std::vector<std::uint32_t> ti = {0, 1, 2};
        VkCommandBuffer cmd = begin_commands();
        quad = hand_triangle_blas(cmd, qv, qi);
        tri = hand_triangle_blas(cmd, tv, ti);
        submit_and_wait(cmd);
        for (auto i : qi) quad_tris.push_back({qv[i * 3], qv[i * 3 + 1], qv[i * 3 + 2]});
        for (auto i : ti) tri_tris.push_back({tv[i * 3], tv[i * 3 + 1], tv[i * 3 + 2]});
    }
    ~test_blas() {
        destroy(quad);
        destroy(tri);
    }
};

// One instance of the scene: which BLAS and where.
struct scene_instance {
    bool use_tri = false;
    float x = 0, y = 0, z = 0;
};

// Grid position of instance i (spacing 1.5: gaps of 0.5 between unit quads).
inline scene_instance grid_instance(std::uint32_t i, std::uint32_t columns = 20, bool alternate = true) {
    return {alternate && (i % 3 == 1), 1.5f * float(i % columns), 1.5f * float(i / columns), 0.25f * float(i % 4)};
}

inline VkAccelerationStructureInstanceKHR make_instance(const test_blas& b, const scene_instance& s, std::uint32_t custom) {
    VkAccelerationStructureInstanceKHR inst{};
    const float m[12] = {1, 0, 0, s.x, 0, 1, 0, s.y, 0, 0, 1, s.z};
    std::memcpy(&inst.transform, m, sizeof(m));
    inst.instanceCustomIndex = custom & 0xFFFFFFu;
    inst.mask = 0xFF;
    inst.instanceShaderBindingTableRecordOffset = 0;
    inst.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
    inst.accelerationStructureReference = s.use_tri ? b.tri.address : b.quad.address;
    return inst;
}

// Hash of the instances' BLAS addresses, in order (the order_key the builder compares).
inline std::uint64_t blas_key(const std::vector<scene_instance>& scene, const test_blas& b) {
    std::uint64_t h = 1469598103934665603ull;
    for (const auto& s : scene) {
        h ^= s.use_tri ? b.tri.address : b.quad.address;
        h *= 1099511628211ull;
    }
    return h;
}

inline void write_scene(const test_blas& b, const std::vector<scene_instance>& scene, VkAccelerationStructureInstanceKHR* out) {
    for (std::size_t i = 0; i < scene.size(); ++i) out[i] = make_instance(b, scene[i], static_cast<std::uint32_t>(100 + i));
}

inline std::vector<cpu_triangle> world_triangles(const test_blas& b, const std::vector<scene_instance>& scene) {
    std::vector<cpu_triangle> out;
    for (std::size_t i = 0; i < scene.size(); ++i) {
        const auto& s = scene[i];
        const float m[12] = {1, 0, 0, s.x, 0, 1, 0, s.y, 0, 0, 1, s.z};
        const auto& local = s.use_tri ? b.tri_tris : b.quad_tris;
        for (std::size_t p = 0; p < local.size() / 3; ++p)
            out.push_back({transform_point(m, local[p * 3]), transform_point(m, local[p * 3 + 1]),
                           transform_point(m, local[p * 3 + 2]), std::int32_t(100 + i), std::int32_t(i), std::int32_t(p),
                           0, true});
    }
    return out;
}

// Rays straight down: one inside each instance (away from edges and the quad's diagonal), one into the gap right
// of it; plus a ray into every position of `extra_positions` (where instances used to be, or will be).
inline std::vector<ray> scene_rays(const std::vector<scene_instance>& scene, const std::vector<scene_instance>& extra = {}) {
    std::vector<ray> rays;
    auto add = [&](float x, float y) { rays.push_back({{x, y, 5.0f}, 0.0f, {0.0f, 0.0f, -1.0f}, 100.0f}); };
    for (const auto& s : scene) {
        add(s.x + 0.1f, s.y - 0.15f);
        add(s.x + 0.75f, s.y + 0.05f);
    }
    for (const auto& s : extra) add(s.x + 0.1f, s.y - 0.15f);
    return rays;
}

// Compares GPU hits with the CPU reference; returns the number of mismatches (reports the first few).
inline int compare_hits(const std::vector<hit>& got, const std::vector<cpu_triangle>& world, const std::vector<ray>& rays,
                        int* hits_out = nullptr) {
    REQUIRE(got.size() == rays.size());
    int mismatches = 0, n_hit = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const hit ref = cpu_trace(world, rays[i]);
        const hit& g = got[i];
        const bool same = g.committed == ref.committed &&
                          (ref.committed == 0 || (std::fabs(g.t - ref.t) < 1e-4f && g.custom_index == ref.custom_index &&
                                                  g.instance_id == ref.instance_id && g.primitive_id == ref.primitive_id));
        if (!same && ++mismatches <= 5)
            FAIL_CHECK("ray " << i << ": gpu committed=" << g.committed << " t=" << g.t << " ci=" << g.custom_index
                              << " inst=" << g.instance_id << " prim=" << g.primitive_id << " vs cpu committed="
                              << ref.committed << " t=" << ref.t << " ci=" << ref.custom_index << " inst="
                              << ref.instance_id << " prim=" << ref.primitive_id);
        n_hit += ref.committed ? 1 : 0;
    }
    if (hits_out) *hits_out = n_hit;
    return mismatches;
}

} // namespace rtas_test
