// Vulkan 1.2 is the minimum: on a device created with only the features rtas::vk::make_feature_chain asks for (no
// synchronization2, no other Vulkan 1.3 feature, no ray query), the manager streams meshes in, compacts, builds and updates the
// TLAS over many frames with two in flight, and the validation layers (which flag any synchronization2 command
// on a device without the feature) stay silent.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <rtas/vulkan/manager.hpp>

#include <cstring>
#include <string>
#include <vector>

using namespace rtas_test;

namespace {
struct quad_mesh {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};
struct object {
    const quad_mesh* mesh = nullptr;
    rtas::transform3x4 transform = rtas::identity_transform;
};
struct draw_list {
    std::vector<object> objects;
};

// A second device on the fixture's instance and physical device, with rtas's feature chain and nothing else
// (rtas_support::create_device with no extra features).
struct vulkan12_device : rtas_support::device_context {
    std::vector<buffer> buffers;

    vulkan12_device() {
        auto& c = gpu();
        // No ray query either, like the H200 of the device machine: query_features picks the ray-tracing pipeline,
        // without which acceleration-structure commands are invalid (VUID-03617).
        const rtas::vk::feature_request wanted[] = {{.ray_query = false}};
        auto candidates = rtas_support::list_devices(c.inst, wanted);
        REQUIRE(candidates);
        const rtas_support::device_candidate* mine = nullptr;
        for (const auto& k : *candidates)
            if (k.physical_device == c.physical_device) mine = &k;
        REQUIRE(mine != nullptr);
        REQUIRE(mine->supported);
        CHECK_FALSE(mine->features.ray_query);
        CHECK(mine->features.ray_tracing_pipeline);
        auto dev = rtas_support::create_device(c.inst, *mine);
        REQUIRE(dev);
        static_cast<rtas_support::device_context&>(*this) = std::move(*dev);
        CHECK(queue_family == c.queue_family);
    }
    ~vulkan12_device() {
        if (device != VK_NULL_HANDLE) fn.DeviceWaitIdle(device);
        for (auto& b : buffers) rtas_support::destroy(*this, b);
        rtas_support::destroy(static_cast<rtas_support::device_context&>(*this));
    }

    // A host-visible geometry buffer with `bytes` copied in; returns its device address.
    VkDeviceAddress upload(const void* bytes, VkDeviceSize size) {
        auto b = rtas_support::make_buffer(*this, size, geometry_usage, rtas_support::memory_kind::host_visible);
        REQUIRE(b);
        std::memcpy(b->mapped, bytes, size);
        buffers.push_back(*b);
        return b->address;
    }
};
} // namespace

TEST_CASE("on a device without synchronization2, 40 frames of streaming, compaction and TLAS updates are valid") {
    vulkan12_device dev;
    // 12 meshes of one quad each, in a row.
    const float xyz[] = {0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0};
    const std::uint32_t idx[] = {0, 1, 2, 0, 2, 3};
    std::vector<quad_mesh> meshes(12);
    draw_list dl;
    for (std::uint32_t m = 0; m < meshes.size(); ++m) {
        rtas::surface_desc s;
        s.vertex_address = dev.upload(xyz, sizeof xyz);
        s.vertex_stride = 12;
        s.max_vertex = 3;
        s.index_address = dev.upload(idx, sizeof idx);
        s.triangle_count = 2;
        meshes[m] = {100 + m, {s}};
    }
    for (std::uint32_t m = 0; m < meshes.size(); ++m) {
        object o{&meshes[m], rtas::identity_transform};
        o.transform.m[0][3] = 1.5f * float(m);
        dl.objects.push_back(o);
    }

    rtas::vk::manager_create_info info;
    info.budget = {.max_builds = 3, .max_triangles = 0, .max_bytes = 0};
    info.blas.min_compaction_saving = 0; // copy even where lavapipe saves nothing
    info.tlas.reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT;
    auto created = rtas::vk::manager::create(dev.d, info);
    REQUIRE(created);
    auto& mgr = *created;

    VkCommandBuffer cmd[2]{};
    VkFence fence[2]{};
    VkCommandBufferAllocateInfo cai{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
    cai.commandPool = dev.pool;
    cai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
    cai.commandBufferCount = 2;
    REQUIRE(vkAllocateCommandBuffers(dev.device, &cai, cmd) == VK_SUCCESS);
    for (auto& f : fence) {
        VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
        fci.flags = VK_FENCE_CREATE_SIGNALED_BIT;
        REQUIRE(vkCreateFence(dev.device, &fci, nullptr, &f) == VK_SUCCESS);
    }
    for (std::uint64_t frame = 1; frame <= 40; ++frame) {
        const auto s = frame % 2;
        vkWaitForFences(dev.device, 1, &fence[s], VK_TRUE, UINT64_MAX);
        vkResetFences(dev.device, 1, &fence[s]);
        vkResetCommandBuffer(cmd[s], 0);
        VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
        vkBeginCommandBuffer(cmd[s], &bi);
        REQUIRE(mgr.begin_frame(frame, frame > 2 ? frame - 2 : 0));
        auto p = mgr.pump(cmd[s]);
        CHECK_FALSE(p.first_error.has_value());
        auto t = mgr.build_tlas(cmd[s], dl);
        REQUIRE(t);
        if (frame == 40) CHECK(t->pack.written == meshes.size());
        vkEndCommandBuffer(cmd[s]);
        VkSubmitInfo si{VK_STRUCTURE_TYPE_SUBMIT_INFO};
        si.commandBufferCount = 1;
        si.pCommandBuffers = &cmd[s];
        REQUIRE(vkQueueSubmit(dev.queue, 1, &si, fence[s]) == VK_SUCCESS);
    }
    vkDeviceWaitIdle(dev.device);
    CHECK(mgr.stats().blas_built == meshes.size());
    CHECK(mgr.stats().blas_compacted == meshes.size());
    CHECK(mgr.stats().tlas_updates > 10);
    mgr.remove(meshes[0]);
    mgr.shutdown();
    for (auto f : fence) vkDestroyFence(dev.device, f, nullptr);
    vkFreeCommandBuffers(dev.device, dev.pool, 2, cmd);
}
