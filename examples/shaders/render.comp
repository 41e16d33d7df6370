#version 460
// The streaming-shadows demo's renderer: one primary ray query per pixel, a geometric normal fetched from the
// hit surface's own vertex and index buffers (buffer device addresses), and the sun's shadow from
// shaders/rtas/shadows.glsl in the selected mode. The TLAS sits at the seed's set 0, binding 1.
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
layout(local_size_x = 8, local_size_y = 8) in;

layout(set = 0, binding = 1) uniform accelerationStructureEXT tlas;
#include "rtas/shadows.glsl"

// One record per surface. An instance's custom index is its mesh's first surface record; the geometry index
// picks the surface within the mesh (rtas builds one geometry per surface, in order).
struct Surface {
    uint64_t vertex_address;
    uint64_t index_address; // this surface's first index; 32-bit indices
    uint vertex_stride;     // bytes
    uint normal_offset;     // floats from the vertex start to its normal; 0: use the geometric normal
    uint checker;           // 1: modulate the albedo with a world-space checker (the ground)
    uint pad;
    vec4 albedo;
};
layout(std430, set = 0, binding = 2) readonly buffer Surfaces { Surface surfaces[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Image { uint pixels[]; }; // 3 images: mode 0, 1, 2
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Floats { float v[]; };
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Indices { uint i[]; };

layout(push_constant) uniform Push {
    vec4 eye_width;      // xyz eye, w image width
    vec4 target_height;  // xyz look-at point, w image height
    vec4 sun_mode;       // xyz unit direction to the sun, w shadow mode (0 maps, 1 hybrid, 2 ray query)
    vec4 splits;         // cascade far distances (the last is the farthest split)
} push;

vec3 fetch(Surface s, uint index, uint offset) {
    uint base = index * (s.vertex_stride / 4u) + offset;
    Floats f = Floats(s.vertex_address);
    return vec3(f.v[base], f.v[base + 1u], f.v[base + 2u]);
}

void main() {
    uvec2 px = gl_GlobalInvocationID.xy;
    uint width = uint(push.eye_width.w), height = uint(push.target_height.w);
    if (px.x >= width || px.y >= height) return;
    vec3 eye = push.eye_width.xyz;
    vec3 fwd = normalize(push.target_height.xyz - eye);
    vec3 right = normalize(cross(fwd, vec3(0, 1, 0)));
    vec3 up = cross(right, fwd);
    vec2 uv = (vec2(px) + 0.5) / vec2(width, height) * 2.0 - 1.0;
    float aspect = float(width) / float(height);
    const float tan_half_fov = 0.42; // about 45 degrees vertically
    vec3 dir = normalize(fwd + right * uv.x * aspect * tan_half_fov - up * uv.y * tan_half_fov);

    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFFu, eye, 0.01, dir, 1.0e4);
    while (rayQueryProceedEXT(q)) {
    }
    vec3 color = mix(vec3(0.55, 0.7, 0.9), vec3(0.2, 0.3, 0.5), clamp(dir.y * 2.0, 0.0, 1.0));
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT) {
        uint rec = uint(rayQueryGetIntersectionInstanceCustomIndexEXT(q, true) +
                        rayQueryGetIntersectionGeometryIndexEXT(q, true));
        Surface s = surfaces[rec];
        uint prim = uint(rayQueryGetIntersectionPrimitiveIndexEXT(q, true));
        Indices ind = Indices(s.index_address);
        uint i0 = ind.i[prim * 3u], i1 = ind.i[prim * 3u + 1u], i2 = ind.i[prim * 3u + 2u];
        vec3 a = fetch(s, i0, 0u), b = fetch(s, i1, 0u), c = fetch(s, i2, 0u);
        mat4x3 o2w = rayQueryGetIntersectionObjectToWorldEXT(q, true);
        mat3 n2w = transpose(inverse(mat3(o2w)));
        vec3 n = normalize(n2w * cross(b - a, c - a));
        if (dot(n, dir) > 0.0) n = -n;
        if (s.normal_offset != 0u) {
            // Smooth shading from the vertex normals; the geometric normal still decides the side.
            vec2 bc = rayQueryGetIntersectionBarycentricsEXT(q, true);
            vec3 sn = fetch(s, i0, s.normal_offset) * (1.0 - bc.x - bc.y) + fetch(s, i1, s.normal_offset) * bc.x +
                      fetch(s, i2, s.normal_offset) * bc.y;
            sn = normalize(n2w * sn);
            if (dot(sn, n) < 0.0) sn = -sn;
            n = sn;
        }
        float t = rayQueryGetIntersectionTEXT(q, true);
        vec3 p = eye + dir * t;
        vec3 l = push.sun_mode.xyz;
        uint cascade = t < push.splits.x ? 0u : t < push.splits.y ? 1u : t < push.splits.z ? 2u : 3u;
        // No shadow maps in this demo: the "map" says lit, so mode 0 shows none and hybrid shows only what the
        // masked cascades trace.
        float vis = rtas_directional_shadow(tlas, uint(push.sun_mode.w), cascade, RTAS_DEFAULT_HYBRID_CASCADE_MASK,
                                            1.0, p, n, l, push.splits.w, RTAS_SHADOW_CULL_MASK);
        float ndl = max(dot(n, l), 0.0);
        vec3 albedo = s.albedo.rgb;
        if (s.checker != 0u) albedo *= ((int(floor(p.x / 2.0)) + int(floor(p.z / 2.0))) & 1) == 0 ? 1.0 : 0.82;
        float sky = 0.5 + 0.5 * n.y; // a little sky light from above
        color = albedo * (0.10 + 0.12 * sky + 0.85 * ndl * vis);
        color = mix(color, vec3(0.55, 0.7, 0.9), clamp((t - 60.0) / 120.0, 0.0, 0.6)); // distance haze
    }
    color = pow(clamp(color, 0.0, 1.0), vec3(1.0 / 2.2));
    uvec3 c8 = uvec3(color * 255.0 + 0.5);
    // One image per shadow mode, one after another in the buffer.
    pixels[uint(push.sun_mode.w) * width * height + px.y * width + px.x] = c8.r | (c8.g << 8) | (c8.b << 16) | (255u << 24);
}
