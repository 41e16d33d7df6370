#version 460
// hello's tracer: a 4x4 grid of rays straight down (-z) from z = 5 over [-2, 2]^2; each writes the hit distance
// and the hit instance's custom index (-1, -1 for a miss). TLAS at the seed's set 0, binding 1.
#extension GL_EXT_ray_query : require
layout(local_size_x = 4, local_size_y = 4) in;

layout(set = 0, binding = 1) uniform accelerationStructureEXT tlas;
layout(std430, set = 0, binding = 2) writeonly buffer Hits { vec2 hits[]; };

void main() {
    uvec2 c = gl_LocalInvocationID.xy;
    vec3 origin = vec3(-1.5 + float(c.x), 1.5 - float(c.y), 5.0);
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFFu, origin, 0.0, vec3(0.0, 0.0, -1.0), 100.0);
    while (rayQueryProceedEXT(q)) {
    }
    vec2 h = vec2(-1.0, -1.0);
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT)
        h = vec2(rayQueryGetIntersectionTEXT(q, true), float(rayQueryGetIntersectionInstanceCustomIndexEXT(q, true)));
    hits[c.y * 4u + c.x] = h;
}
