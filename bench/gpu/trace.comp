#version 460
// bench_gpu ray-query throughput kernel: one incoherent ray per invocation (trace_rays.glsl), closest hit, writes
// the hit distance (or -1) so the work cannot be optimised away.
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require

layout(local_size_x = 64) in;

layout(set = 0, binding = 0) uniform accelerationStructureEXT tlas;
layout(set = 0, binding = 1, std430) writeonly buffer Hits { float t[]; } hits;

#include "trace_rays.glsl"

void main() {
    const uint i = gl_GlobalInvocationID.y * (gl_NumWorkGroups.x * 64u) + gl_GlobalInvocationID.x;
    if (i >= p.count) return;
    vec3 o, d;
    bench_ray(i, o, d);

    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFF, o, 0.0, d, p.tmax);
    while (rayQueryProceedEXT(q)) {}
    float t = -1.0;
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT)
        t = rayQueryGetIntersectionTEXT(q, true);
    hits.t[i] = t;
}
