// The streaming-shadows demo's GPU passes, shared by examples/streaming_shadows.cpp and
// tests/gpu/test_demo_shadows.cpp: csm.comp rasterizes the engine's render objects into cascaded shadow maps, then
// render.comp traces one primary ray per pixel and shades it in the shadow modes asked for, writing per mode a
// colour image and a shadow-mask image (shadow_scene.hpp's mask bits). One set of buffers per frame in flight
// ("slot"); everything a slot holds is rewritten only after that slot's fence wait.
//
// Per frame, after the TLAS build (whose own barrier makes it visible to the compute stage):
//   renderer.tlas_set(slot)  <- write the frame's TLAS at binding 1 (rtas::vk::manager::write_descriptor)
//   renderer.record(cmd, slot, draw_context, first_mode)
// and once the slot's fence signalled, image(slot, mode) and masks(slot, mode) hold what was drawn.
//
// Calls Vulkan by its global names (compute_pass.hpp says how it finds them); buffers and barriers go through
// rtas_support, so any rtas_support::device_context works (the examples' context, the tests' fixture).
#pragma once

#include <cstdint>
#include <cstring>
#include <span>
#include <vector>

#include "compute_pass.hpp"
#include "shadow_scene.hpp"

namespace example {

struct shadow_renderer_create_info {
    int width = 480, height = 270;
    std::uint32_t map_size = 512;       // texels per side of each cascade's map
    std::uint32_t slots = 2;            // frames in flight
    std::uint32_t max_casters = 0;      // render objects one frame may draw into the maps
    std::span<const surface_record> surfaces; // render.comp's surface table, copied
    std::span<const std::uint32_t> render_spirv, csm_spirv; // render.comp, csm.comp
};

class shadow_renderer {
public:
    // render.comp's push constants (80 bytes).
    struct lighting_push {
        float eye_width[4];
        float target_height[4];
        float sun_mode[4];
        float splits[4];
        float camera[4];
    };
    // csm.comp's caster record (std430, 96 bytes) and push constants.
    struct caster_record {
        glm::mat4 world;
        std::uint64_t vertex_address, index_address;
        std::uint32_t vertex_stride, triangle_count, pad[2];
    };
    static_assert(sizeof(caster_record) == 96);
    struct csm_push {
        std::uint32_t caster_count, map_size, pad[2];
    };

    shadow_renderer(const rtas_support::device_context& dev, const scene_geometry& scene,
                    const shadow_renderer_create_info& info)
        : dev_(dev), info_(info), pixels_(static_cast<std::size_t>(info.width) * static_cast<std::size_t>(info.height)),
          cascades_(fit_cascades(scene, info.width, info.height, info.map_size)),
          render_(dev.device, info.slots, info.render_spirv, 1, render_storage, sizeof(lighting_push)),
          csm_(dev.device, info.slots, info.csm_spirv, compute_pass::no_tlas, csm_storage, sizeof(csm_push)) {
        surfaces_ = make(info.surfaces.size_bytes(), VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
        std::memcpy(surfaces_.mapped, info.surfaces.data(), info.surfaces.size_bytes());
        const VkDeviceSize map_bytes = VkDeviceSize{cascade_count} * info.map_size * info.map_size * 4;
        for (std::uint32_t s = 0; s < info.slots; ++s) {
            slot_buffers b;
            b.image = make(3 * pixels_ * 4, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
            b.masks = make(3 * pixels_ * 4, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
            b.casters = make(std::max<std::size_t>(info.max_casters, 1) * sizeof(caster_record),
                             VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
            b.cascades = make(sizeof cascades_, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
            std::memcpy(b.cascades.mapped, cascades_.data(), sizeof cascades_);
            b.maps = make(map_bytes, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT | VK_BUFFER_USAGE_TRANSFER_DST_BIT, false);
            render_.write_buffer(s, 2, surfaces_);
            render_.write_buffer(s, 3, b.image);
            render_.write_buffer(s, 4, b.cascades);
            render_.write_buffer(s, 5, b.maps);
            render_.write_buffer(s, 6, b.masks);
            csm_.write_buffer(s, 0, b.casters);
            csm_.write_buffer(s, 1, b.cascades);
            csm_.write_buffer(s, 2, b.maps);
            slots_.push_back(b);
        }
    }
    shadow_renderer(const shadow_renderer&) = delete;
    shadow_renderer& operator=(const shadow_renderer&) = delete;
    ~shadow_renderer() { destroy(); }

    // Once the device is idle, before it is destroyed.
    void destroy() {
        if (slots_.empty()) return;
        render_.destroy();
        csm_.destroy();
        for (auto& b : slots_)
            for (buffer* x : {&b.image, &b.masks, &b.casters, &b.cascades, &b.maps}) rtas_support::destroy(dev_, *x);
        slots_.clear();
        rtas_support::destroy(dev_, surfaces_);
    }

    // The lighting pass's descriptor set of `slot`: write the frame's TLAS at binding 1 before record().
    VkDescriptorSet tlas_set(std::uint32_t slot) const { return render_.sets[slot]; }
    const std::array<cascade_gpu, cascade_count>& cascades() const { return cascades_; }
    std::size_t pixels() const { return pixels_; }

    // Records the frame into cmd: shadow modes first_mode..2 (2: ray queries only; 0: all three), the shadow maps
    // of dc's opaque render objects first when mode 0 or 1 is drawn, and a barrier to host reads at the end. Only
    // after slot's fence wait (its buffers are rewritten here and by the GPU).
    void record(VkCommandBuffer cmd, std::uint32_t slot, const seed::DrawContext& dc, std::uint32_t first_mode) {
        const slot_buffers& b = slots_[slot];
        if (first_mode < 2) record_maps(cmd, b, slot, dc);
        const auto groups_x = (static_cast<std::uint32_t>(info_.width) + 7) / 8;
        const auto groups_y = (static_cast<std::uint32_t>(info_.height) + 7) / 8;
        for (std::uint32_t mode = first_mode; mode <= 2; ++mode) {
            if (mode != first_mode) {
                // Each mode writes its own third of the image and mask buffers, but synchronization validation
                // tracks a storage-buffer descriptor as one access to everything it binds, so consecutive writes
                // through the same binding are a write-after-write hazard to it: order them (SYNC-HAZARD-WRITE-AFTER-WRITE).
                rtas_support::memory_barrier(dev_, cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                                             VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT);
            }
            const lighting_push pc{{eye.x, eye.y, eye.z, static_cast<float>(info_.width)},
                                   {target.x, target.y, target.z, static_cast<float>(info_.height)},
                                   {sun_direction.x, sun_direction.y, sun_direction.z, static_cast<float>(mode)},
                                   {cascade_splits.x, cascade_splits.y, cascade_splits.z, cascade_splits.w},
                                   {tan_half_fov, 0.0f, 0.0f, 0.0f}};
            render_.dispatch(cmd, slot, &pc, sizeof pc, groups_x, groups_y);
        }
        // Shader writes -> host reads after the fence wait (the fence makes them available; this makes the host
        // domain see them: VK_ACCESS_HOST_READ_BIT at VK_PIPELINE_STAGE_HOST_BIT).
        rtas_support::memory_barrier(dev_, cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                                     VK_PIPELINE_STAGE_HOST_BIT, VK_ACCESS_HOST_READ_BIT);
    }

    // What the slot's last completed record() drew for `mode`: pixels() RGBA8 words, pixels() mask words.
    const std::uint32_t* image(std::uint32_t slot, std::uint32_t mode) const {
        return static_cast<const std::uint32_t*>(slots_[slot].image.mapped) + mode * pixels_;
    }
    const std::uint32_t* masks(std::uint32_t slot, std::uint32_t mode = 0) const {
        return static_cast<const std::uint32_t*>(slots_[slot].masks.mapped) + mode * pixels_;
    }

private:
    struct slot_buffers {
        buffer image, masks, casters, cascades, maps;
    };
    static constexpr std::uint32_t render_storage[] = {2, 3, 4, 5, 6};
    static constexpr std::uint32_t csm_storage[] = {0, 1, 2};

    buffer make(VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) const {
        auto b = rtas_support::make_buffer(dev_, size, usage,
                                           host_visible ? rtas_support::memory_kind::host_visible
                                                        : rtas_support::memory_kind::device_local);
        if (!b) fail(b.error().message);
        return *b;
    }

    // The casters (one per opaque render object), the clear and the rasterization, ordered before the lighting.
    void record_maps(VkCommandBuffer cmd, const slot_buffers& b, std::uint32_t slot, const seed::DrawContext& dc) {
        // Host writes before vkQueueSubmit are visible to the submitted commands without a barrier (the submit's
        // implicit host-write ordering guarantee); the slot's fence wait said the GPU no longer reads them.
        auto* casters = static_cast<caster_record*>(b.casters.mapped);
        std::uint32_t count = 0, max_triangles = 0;
        for (const seed::RenderObject& o : dc.OpaqueSurfaces) {
            if (count == info_.max_casters) fail("shadow_renderer: more render objects than max_casters");
            const std::uint32_t triangles = o.indexCount / 3;
            casters[count++] = {o.transform, o.vertexBufferAddress,
                                o.sourceMesh->meshBuffers.indexBufferAddress + std::uint64_t{o.firstIndex} * 4u,
                                sizeof(seed::Vertex), triangles, {0, 0}};
            max_triangles = std::max(max_triangles, triangles);
        }
        // The clear: every texel farther than any depth. The previous reads of this slot's maps (its last frame's
        // lighting) completed before the fence wait that let this frame record, so the fill has no hazard to wait on.
        vkCmdFillBuffer(cmd, b.maps.handle, 0, VK_WHOLE_SIZE, 0xFFFFFFFFu);
        // Fill -> atomicMin: vkCmdFillBuffer writes at the transfer stage (VK_ACCESS_TRANSFER_WRITE_BIT); atomics
        // read and write (SYNC-HAZARD-READ-AFTER-WRITE / WRITE-AFTER-WRITE without this).
        rtas_support::memory_barrier(dev_, cmd, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_ACCESS_TRANSFER_WRITE_BIT,
                                     VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                                     VK_ACCESS_SHADER_READ_BIT | VK_ACCESS_SHADER_WRITE_BIT);
        const csm_push pc{count, info_.map_size, {0, 0}};
        if (count != 0) csm_.dispatch(cmd, slot, &pc, sizeof pc, (max_triangles + 63) / 64, count, cascade_count);
        // Rasterization -> lighting: the maps' atomic writes before render.comp's reads.
        rtas_support::memory_barrier(dev_, cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_WRITE_BIT,
                                     VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_ACCESS_SHADER_READ_BIT);
    }

    const rtas_support::device_context& dev_;
    shadow_renderer_create_info info_;
    std::size_t pixels_;
    std::array<cascade_gpu, cascade_count> cascades_;
    compute_pass render_, csm_;
    buffer surfaces_{};
    std::vector<slot_buffers> slots_;
};

} // namespace example
