// Shared by the fault-injection and stress GPU tests: a small engine (keyed meshes in their own host-visible
// buffers, deformable ones included; a draw list of placed objects, each in its own cell of a grid), the README's
// frame loop with F frames in flight and real fences, and a CPU reference of what the drawn, ready objects trace.
// Header-only: the test targets are the only translation units that include it.
#pragma once

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp"

#include <rtas/vulkan/manager.hpp>

#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace rtas_test::scn {

// A mesh: `surfaces` quad grids in [0, 1]^2 of its cell (one strip each), at height `z`; its own buffers.
struct mesh {
    std::uint64_t id = 0;
    bool deformable = false;
    float z = 0.0f;
    std::vector<surface_data> src;
    uploaded_mesh data;

    mesh(std::uint64_t key, int surfaces, int n, float height, bool deform = false)
        : id(key), deformable(deform), z(height) {
        for (int s = 0; s < surfaces; ++s) {
            const float y0 = float(s) / float(surfaces), y1 = float(s + 1) / float(surfaces) - 0.02f;
            src.push_back(quad_grid(0.05f, y0 + 0.01f, 0.95f, y1, z, n, rtas::index_type::u32));
        }
        data = upload_mesh(src);
    }
    ~mesh() { destroy(data); }
    mesh(const mesh&) = delete;
    mesh& operator=(const mesh&) = delete;

    // Moves every vertex to height `height` (a deformation the TLAS must see after a refit). The GPU must not be
    // reading the buffers (the caller waits for its frames first).
    void set_height(float height) {
        z = height;
        for (auto& s : src)
            for (auto& p : s.positions) p.z = height;
        rewrite_positions(data, src);
    }
    VkBuffer vertex_buffer() const { return data.vertices.handle; }
};

// One placement: a mesh in grid cell (cx, cy) (translation only), custom index `id`.
struct object {
    const mesh* m = nullptr;
    int cx = 0, cy = 0;
    std::uint32_t id = 0;
    rtas::transform3x4 transform() const {
        return {{{1, 0, 0, float(cx)}, {0, 1, 0, float(cy)}, {0, 0, 1, 0}}};
    }
};
struct draw_list {
    std::vector<object> objects;
};

} // namespace rtas_test::scn

template <>
struct rtas::mesh_traits<rtas_test::scn::mesh> {
    static std::uint64_t key(const rtas_test::scn::mesh& m) { return m.id; }
    static std::size_t surface_count(const rtas_test::scn::mesh& m) { return m.data.surfaces.size(); }
    static rtas::surface_desc surface(const rtas_test::scn::mesh& m, std::size_t i) { return m.data.surfaces[i]; }
    static std::size_t buffer_count(const rtas_test::scn::mesh&) { return 2; }
    static std::uint64_t buffer(const rtas_test::scn::mesh& m, std::size_t i) {
        return reinterpret_cast<std::uint64_t>(i == 0 ? m.data.vertices.handle : m.data.indices.handle);
    }
    static bool deformable(const rtas_test::scn::mesh& m) { return m.deformable; }
};

template <>
struct rtas::draw_traits<rtas_test::scn::draw_list> {
    static const std::vector<rtas_test::scn::object>& objects(const rtas_test::scn::draw_list& d) { return d.objects; }
    static const rtas_test::scn::mesh& mesh(const rtas_test::scn::object& o) { return *o.m; }
    static rtas::transform3x4 transform(const rtas_test::scn::object& o) { return o.transform(); }
    static std::uint32_t custom_index(const rtas_test::scn::object& o) { return o.id; }
};

namespace rtas_test::scn {

// The README's frame loop, engine side: F command buffers and fences; frame f waits for frame f - F (its slot's
// fence) before begin_frame(f, completed). rtas never submits or waits: this does, through volk.
class frame_loop {
public:
    explicit frame_loop(std::uint32_t in_flight) : n_(in_flight), cmd_(in_flight), fence_(in_flight), pending_(in_flight) {
        auto& c = gpu();
        VkCommandBufferAllocateInfo ai{VK_STRUCTURE_TYPE_COMMAND_BUFFER_ALLOCATE_INFO};
        ai.commandPool = c.pool;
        ai.level = VK_COMMAND_BUFFER_LEVEL_PRIMARY;
        ai.commandBufferCount = n_;
        vkAllocateCommandBuffers(c.device, &ai, cmd_.data());
        for (auto& f : fence_) {
            VkFenceCreateInfo fci{VK_STRUCTURE_TYPE_FENCE_CREATE_INFO};
            vkCreateFence(c.device, &fci, nullptr, &f);
        }
    }
    ~frame_loop() {
        auto& c = gpu();
        wait_all();
        for (auto f : fence_) vkDestroyFence(c.device, f, nullptr);
        vkFreeCommandBuffers(c.device, c.pool, n_, cmd_.data());
    }
    frame_loop(const frame_loop&) = delete;
    frame_loop& operator=(const frame_loop&) = delete;

    // Next frame: waits for the frame that last used this slot (frame - F), begins the slot's command buffer.
    VkCommandBuffer begin() {
        ++frame_;
        const std::uint32_t s = slot();
        if (pending_[s]) {
            vkWaitForFences(gpu().device, 1, &fence_[s], VK_TRUE, UINT64_MAX);
            vkResetFences(gpu().device, 1, &fence_[s]);
            pending_[s] = false;
        }
        // Every frame up to frame - F has been waited for in its slot, or was dropped (nothing ran).
        if (frame_ > n_) completed_ = std::max(completed_, frame_ - n_);
        vkResetCommandBuffer(cmd_[s], 0);
        VkCommandBufferBeginInfo bi{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
        vkBeginCommandBuffer(cmd_[s], &bi);
        return cmd_[s];
    }
    // Whether the last submitted frame is still executing on the GPU (call before begin(): the host has not waited).
    bool last_frame_running() const {
        return frame_ != 0 && pending_[slot()] && vkGetFenceStatus(gpu().device, fence_[slot()]) == VK_NOT_READY;
    }
    // The newest frame known complete (frame - F after the wait in begin(); 0 while none).
    std::uint64_t completed() const { return completed_; }
    std::uint64_t frame() const { return frame_; }
    std::uint32_t slot() const { return static_cast<std::uint32_t>(frame_ % n_); }
    std::uint32_t in_flight() const { return n_; }
    void submit() {
        const std::uint32_t s = slot();
        vkEndCommandBuffer(cmd_[s]);
        VkSubmitInfo si{VK_STRUCTURE_TYPE_SUBMIT_INFO};
        si.commandBufferCount = 1;
        si.pCommandBuffers = &cmd_[s];
        vkQueueSubmit(gpu().queue, 1, &si, fence_[s]);
        pending_[s] = true;
    }
    // The engine drops the frame's command buffer instead of submitting it (resize, minimise).
    void drop() { vkEndCommandBuffer(cmd_[slot()]); }
    // Waits for every submitted frame (the engine's idle wait); completed() becomes frame().
    void wait_all() {
        for (std::uint32_t s = 0; s < n_; ++s)
            if (pending_[s]) {
                vkWaitForFences(gpu().device, 1, &fence_[s], VK_TRUE, UINT64_MAX);
                vkResetFences(gpu().device, 1, &fence_[s]);
                pending_[s] = false;
            }
        completed_ = frame_;
    }

private:
    std::uint32_t n_;
    std::vector<VkCommandBuffer> cmd_;
    std::vector<VkFence> fence_;
    std::vector<bool> pending_;
    std::uint64_t frame_ = 0;
    std::uint64_t completed_ = 0;
};

// World-space reference triangles of `objects` (custom index = object id; instance ids are not compared).
inline std::vector<cpu_triangle> world(std::span<const object> objects) {
    std::vector<cpu_triangle> out;
    for (const object& o : objects) {
        const auto local = reference_triangles(o.m->src);
        const rtas::transform3x4 t = o.transform();
        append_world(out, local, &t.m[0][0], std::int32_t(o.id), 0);
    }
    return out;
}

// 2 x 2 rays per cell of a cells_x x cells_y grid, straight down.
inline std::vector<ray> cell_rays(int cells_x, int cells_y) {
    return ray_grid(0.0f, 0.0f, float(cells_x), float(cells_y), cells_x * 2, cells_y * 2, 5.0f);
}

// GPU hits against the CPU reference: hit or miss, t, custom index, primitive and geometry index (instance ids
// depend on the packer's order). FAIL_CHECKs the first few mismatches with `what`; returns the mismatch count.
inline int mismatches(std::span<const hit> got, std::span<const ray> rays, std::span<const cpu_triangle> tris,
                      const char* what) {
    REQUIRE(got.size() == rays.size());
    int bad = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const hit ref = cpu_trace(tris, rays[i], true);
        const hit& g = got[i];
        const bool same = g.committed == ref.committed &&
                          (ref.committed == 0 || (std::fabs(g.t - ref.t) < 1e-4f && g.custom_index == ref.custom_index &&
                                                  g.primitive_id == ref.primitive_id &&
                                                  g.geometry_index == ref.geometry_index));
        if (!same && ++bad <= 3)
            FAIL_CHECK(std::string(what) << ": ray " << i << " (" << rays[i].origin[0] << ", " << rays[i].origin[1]
                            << "): gpu committed=" << g.committed << " t=" << g.t << " ci=" << g.custom_index
                            << " prim=" << g.primitive_id << " vs cpu committed=" << ref.committed << " t=" << ref.t
                            << " ci=" << ref.custom_index << " prim=" << ref.primitive_id);
    }
    return bad;
}

// What each frame in flight traces and must see: one tracer per frame slot. record() traces the rays against the
// frame's TLAS into its slot's tracer and keeps the CPU reference; check(slot, frame) compares them once the slot's
// last frame completed (FAIL_CHECKs the first mismatches, naming `what`) and counts; a slot with nothing pending
// is skipped. check_all after the loop waited for every frame.
class frame_traces {
public:
    frame_traces(std::uint32_t in_flight, std::vector<ray> rays, const char* what)
        : rays_(std::move(rays)), expected_(in_flight), pending_(in_flight, false), what_(what) {
        for (std::uint32_t s = 0; s < in_flight; ++s)
            tracers_.push_back(std::make_unique<tracer>(static_cast<std::uint32_t>(rays_.size())));
    }
    void record(VkCommandBuffer cmd, std::uint32_t slot, VkAccelerationStructureKHR tlas,
                std::vector<cpu_triangle> expected) {
        expected_[slot] = std::move(expected);
        tracers_[slot]->record(cmd, tlas, rays_);
        pending_[slot] = true;
    }
    void check(std::uint32_t slot, std::uint64_t frame) {
        if (!pending_[slot]) return;
        pending_[slot] = false;
        ++traced_;
        CAPTURE(frame);
        const auto hits = tracers_[slot]->results();
        for (const hit& h : hits) hits_ += h.committed;
        if (mismatches(hits, rays_, expected_[slot], what_) != 0) ++mismatched_;
    }
    void check_all(std::uint64_t frame) {
        for (std::uint32_t s = 0; s < pending_.size(); ++s) check(s, frame);
    }
    bool pending(std::uint32_t slot) const { return pending_[slot]; }
    int traced() const { return traced_; }
    int mismatched() const { return mismatched_; } // frames with at least one mismatch
    std::uint64_t hits() const { return hits_; }   // rays that hit, over all checked frames

private:
    std::vector<ray> rays_;
    std::vector<std::unique_ptr<tracer>> tracers_;
    std::vector<std::vector<cpu_triangle>> expected_;
    std::vector<bool> pending_;
    const char* what_;
    int traced_ = 0, mismatched_ = 0;
    std::uint64_t hits_ = 0;
};

// Every entry the cache calls ready has a payload whose acceleration structure is live (created through the
// counting table, not destroyed) and whose address the cache reports. Returns the number that break this.
template <class Manager>
int ready_without_blas(const Manager& m) {
    int bad = 0;
    m.cache().for_each([&](rtas::blas_handle, const auto& e) {
        if (!rtas::is_ready(e.state)) return;
        const bool ok = e.payload.has_value() && e.payload->handle != VK_NULL_HANDLE && live_structure(e.payload->handle) &&
                        e.device_address == e.payload->address && e.device_address != 0;
        if (!ok && ++bad <= 3) FAIL_CHECK("mesh " << e.key << " is " << rtas::to_string(e.state) << " without a live BLAS");
    });
    return bad;
}

// Whether the mesh keyed `key` is ready in m's cache.
template <class Manager>
bool is_ready_key(const Manager& m, std::uint64_t key) {
    const auto* e = m.cache().get(m.cache().find(key));
    return e != nullptr && rtas::is_ready(e->state);
}

} // namespace rtas_test::scn
