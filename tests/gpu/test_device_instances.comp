#version 460
// Drives shaders/rtas/instances.glsl as an engine's culling pass would: placement i of `count` becomes record i
// through rtas_make_instance; records count .. bound - 1 are rtas_unhittable_instance (the inactive tail). Every
// record also goes to `mirror` (host-visible), so the test reads back exactly what the TLAS was built from.
#extension GL_GOOGLE_include_directive : require
#include "rtas/instances.glsl"
layout(local_size_x = 64) in;

struct placement {
    uvec2 handle; // blas_handle {index, generation}
    uint custom_index;
    uint mask;
    vec4 row0;
    vec4 row1;
    vec4 row2;
};
layout(buffer_reference, std430, buffer_reference_align = 16) readonly buffer placements_ref { placement p[]; };

layout(push_constant, std430) uniform push_block {
    rtas_frame_view view;
    uvec2 placements; // placement[count]
    uvec2 instances;  // rtas_instance[bound]: what the TLAS is built from
    uvec2 mirror;     // rtas_instance[bound]: the test's copy
    uint count;
    uint bound;
} pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.bound) return;
    rtas_instance inst;
    if (i < pc.count) {
        placement p = placements_ref(pc.placements).p[i];
        inst = rtas_make_instance(pc.view, p.handle, p.row0, p.row1, p.row2, p.custom_index, p.mask, 0u, 0u);
    } else {
        inst = rtas_unhittable_instance(pc.view);
    }
    rtas_store_instance(pc.instances, i, inst);
    rtas_store_instance(pc.mirror, i, inst);
}
