#version 460
// gpu_culling's culling pass, the engine's own compute shader: placement i is tested against the camera's six
// frustum planes; a placement whose bounding sphere is inside (or crosses) them gets the next instance slot
// (atomicAdd) and its record through rtas_make_instance, which resolves the mesh's BLAS handle through rtas's table
// (a mesh not built yet gives the unhittable record and is counted and requested in the frame's feedback). The
// visible count is GPU-computed, so the host gives build_tlas_device an upper bound (every placement) and a second
// dispatch (phase 1) fills the inactive tail, slots visible .. count - 1, with rtas_unhittable_instance.
//
// The plane test is written out term by term under `precise` (no fused multiply-add, fixed order), the same
// arithmetic as the example's CPU cull, so both paths keep exactly the same placements.
#extension GL_GOOGLE_include_directive : require
#include "rtas/instances.glsl"
layout(local_size_x = 64) in;

struct placement {
    vec4 row0, row1, row2; // the 3x4 object-to-world transform, row-major (VkTransformMatrixKHR)
    vec4 sphere;           // world-space bounding sphere: centre xyz, radius w
    uint mesh;             // index into the frame's handle table
    uint id;               // the instance custom index (the tracer writes it per pixel)
    uint pad0, pad1;
};
layout(std430, set = 0, binding = 0) readonly buffer placements_block { placement placements[]; };
// This frame's camera planes (dot(xyz, p) + w >= 0 inside, xyz unit length) and one BLAS handle per mesh
// (rtas::blas_handle {index, generation}, from rtas::vk::manager::request).
layout(std430, set = 0, binding = 1) readonly buffer frame_block {
    vec4 planes[6];
    uvec2 handles[];
};
layout(std430, set = 0, binding = 2) coherent buffer counter_block { uint visible; };

layout(push_constant, std430) uniform push_block {
    rtas_frame_view view; // this frame's, from record_blas_table
    uvec2 instances;      // rtas's instance buffer for this frame (device_instance_buffer)
    uint count;           // placements = records given to build_tlas_device
    uint phase;           // 0: cull and write the visible instances; 1: the inactive tail
} pc;

bool in_frustum(vec4 s) {
    for (int k = 0; k < 6; ++k) {
        vec4 p = planes[k];
        precise float d = p.x * s.x;
        d = d + p.y * s.y;
        d = d + p.z * s.z;
        d = d + p.w;
        if (d < -s.w) return false;
    }
    return true;
}

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.count) return;
    if (pc.phase == 1u) {
        if (i >= visible) rtas_store_instance(pc.instances, i, rtas_unhittable_instance(pc.view));
        return;
    }
    placement p = placements[i];
    if (!in_frustum(p.sphere)) return;
    uint slot = atomicAdd(visible, 1u);
    // flags 1: VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR, the draw-list path's default
    rtas_store_instance(pc.instances, slot,
                        rtas_make_instance(pc.view, handles[p.mesh], p.row0, p.row1, p.row2, p.id, 0xFFu, 0u, 1u));
}
