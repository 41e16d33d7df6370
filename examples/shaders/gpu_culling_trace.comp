#version 460
// gpu_culling's tracer: one primary ray per pixel from a pinhole camera, by ray query over the frame's TLAS (set 0,
// binding 1); each pixel gets the closest hit's distance and instance custom index, or (-1, 0xFFFFFFFF) for a miss.
#extension GL_EXT_ray_query : require
layout(local_size_x = 8, local_size_y = 8) in;

layout(set = 0, binding = 1) uniform accelerationStructureEXT tlas;
struct pixel {
    float t;
    uint id;
};
layout(std430, set = 0, binding = 2) writeonly buffer image_block { pixel pixels[]; };

layout(push_constant, std430) uniform camera_block {
    vec4 eye;
    vec4 forward; // unit view direction
    vec4 right;   // unit right vector times tan(horizontal half angle)
    vec4 up;      // unit up vector times tan(vertical half angle)
    uvec2 size;   // image width, height
} cam;

void main() {
    uvec2 p = gl_GlobalInvocationID.xy;
    if (p.x >= cam.size.x || p.y >= cam.size.y) return;
    vec2 ndc = (vec2(p) + 0.5) / vec2(cam.size) * 2.0 - 1.0;
    vec3 dir = normalize(cam.forward.xyz + ndc.x * cam.right.xyz - ndc.y * cam.up.xyz);
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFFu, cam.eye.xyz, 0.0, dir, 10000.0);
    while (rayQueryProceedEXT(q)) {
    }
    pixel px = pixel(-1.0, 0xFFFFFFFFu);
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT)
        px = pixel(rayQueryGetIntersectionTEXT(q, true), uint(rayQueryGetIntersectionInstanceCustomIndexEXT(q, true)));
    pixels[p.y * cam.size.x + p.x] = px;
}
