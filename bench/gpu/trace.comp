#version 460
// bench_gpu ray-query throughput kernel: one incoherent ray per invocation (hashed origin inside the scene box,
// hashed direction), closest hit, writes the hit distance (or -1) so the work cannot be optimised away.
#extension GL_EXT_ray_query : require

layout(local_size_x = 64) in;

layout(set = 0, binding = 0) uniform accelerationStructureEXT tlas;
layout(set = 0, binding = 1, std430) writeonly buffer Hits { float t[]; } hits;

layout(push_constant) uniform Push {
    uint count;    // rays
    uint seed;
    float extent;  // scene box is [0, extent]^3
    float tmax;
} p;

uint pcg(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}
float unorm(inout uint s) { s = pcg(s); return float(s) * (1.0 / 4294967296.0); }

void main() {
    const uint i = gl_GlobalInvocationID.y * (gl_NumWorkGroups.x * 64u) + gl_GlobalInvocationID.x;
    if (i >= p.count) return;
    uint s = pcg(i ^ p.seed);
    vec3 o = vec3(unorm(s), unorm(s), unorm(s)) * p.extent;
    float z = unorm(s) * 2.0 - 1.0;
    float phi = unorm(s) * 6.2831853;
    float r = sqrt(max(0.0, 1.0 - z * z));
    vec3 d = vec3(r * cos(phi), r * sin(phi), z);

    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFF, o, 0.0, d, p.tmax);
    while (rayQueryProceedEXT(q)) {}
    float t = -1.0;
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT)
        t = rayQueryGetIntersectionTEXT(q, true);
    hits.t[i] = t;
}
