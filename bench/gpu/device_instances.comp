#version 460
// bench_gpu section `device`: the engine's compute pass of the device path, kept trivial (the section measures the
// host): placement i becomes record i through rtas/instances.glsl, its mesh's BLAS handle resolved through the table.
#extension GL_GOOGLE_include_directive : require
#include "rtas/instances.glsl"
layout(local_size_x = 64) in;

struct placement {
    vec4 row0, row1, row2; // 3x4 object to world, row-major
    uint mesh;             // index into the handle table
    uint custom_index;
    uint pad0, pad1;
};
layout(buffer_reference, std430, buffer_reference_align = 16) readonly buffer placements_ref { placement p[]; };
layout(buffer_reference, std430, buffer_reference_align = 8) readonly buffer handles_ref { uvec2 h[]; };

layout(push_constant, std430) uniform push_block {
    rtas_frame_view view;
    uvec2 placements; // placement[count]
    uvec2 handles;    // uvec2(index, generation) per mesh
    uvec2 instances;  // rtas's instance buffer (device_instance_buffer)
    uint count;
    uint pad;
} pc;

void main() {
    uint i = gl_GlobalInvocationID.x; // one dimension: up to 65,535 x 64 records
    if (i >= pc.count) return;
    placement p = placements_ref(pc.placements).p[i];
    rtas_store_instance(pc.instances, i,
                        rtas_make_instance(pc.view, handles_ref(pc.handles).h[p.mesh], p.row0, p.row1, p.row2,
                                           p.custom_index, 0xFFu, 0u, 1u));
}
