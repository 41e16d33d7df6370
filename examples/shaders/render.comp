#version 460
// The streaming-shadows demo's renderer: one primary ray query per pixel, a geometric normal fetched from the
// hit surface's own vertex and index buffers (buffer device addresses), and the sun's shadow from
// shaders/rtas/shadows.glsl in the selected mode. The shadow-map visibility it hands to rtas_directional_shadow
// comes from csm.comp's cascaded maps, sampled with 3x3 PCF and a constant plus slope-scaled depth bias. The TLAS
// sits at the seed's set 0, binding 1. Besides the colour, each pixel's shadow-mask word records the visibility
// and what decided it (examples/common/shadow_scene.hpp decodes it).
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_buffer_reference_uvec2 : require
layout(local_size_x = 8, local_size_y = 8) in;

layout(set = 0, binding = 1) uniform accelerationStructureEXT tlas;
#include "rtas/shadows.glsl"

// One record per surface. An instance's custom index is its mesh's first surface record; the geometry index
// picks the surface within the mesh (rtas builds one geometry per surface, in order).
struct Surface {
    uvec2 vertex_address;
    uvec2 index_address; // this surface's first index; 32-bit indices
    uint vertex_stride;     // bytes
    uint normal_offset;     // floats from the vertex start to its normal; 0: use the geometric normal
    uint checker;           // 1: modulate the albedo with a world-space checker (the ground)
    uint pad;
    vec4 albedo;
};
layout(std430, set = 0, binding = 2) readonly buffer Surfaces { Surface surfaces[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Image { uint pixels[]; }; // 3 images: mode 0, 1, 2
// examples/common/shadow_scene.hpp's cascade_gpu (std430, 80 bytes).
struct Cascade {
    mat4 view_proj; // world -> map: x, y in [-1, 1], z in [0, 1]
    float texel_world; // one texel, in world units
    float depth_range; // world units per unit of map depth
    float map_size;
    float pad;
};
layout(std430, set = 0, binding = 4) readonly buffer Cascades { Cascade cascades[]; };
layout(std430, set = 0, binding = 5) readonly buffer Maps { uint maps[]; }; // csm.comp's depths, as float bits
layout(std430, set = 0, binding = 6) writeonly buffer Masks { uint masks[]; }; // 3 shadow masks: mode 0, 1, 2
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Floats { float v[]; };
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Indices { uint i[]; };

layout(push_constant) uniform Push {
    vec4 eye_width;      // xyz eye, w image width
    vec4 target_height;  // xyz look-at point, w image height
    vec4 sun_mode;       // xyz unit direction to the sun, w shadow mode (0 maps, 1 hybrid, 2 ray query)
    vec4 splits;         // cascade far distances (the last is the farthest split)
    vec4 camera;         // x tan(vertical fov / 2)
} push;

// The map's bias, in texels of the cascade (world units: times texel_world): a constant for the depth
// quantisation within a texel, plus a slope term for the PCF taps one texel away on a tilted receiver, whose depth
// differs by tan(angle to the sun) per texel. The slope term is clamped, so surfaces lit at very grazing angles
// (N.L below about 0.2) keep some acne, the map's usual fault there; everything else shows its other fault, a
// light leak at the foot of casters as wide as the bias (peter-panning).
const float MAP_BIAS_TEXELS = 1.0;
const float MAP_SLOPE_BIAS_TEXELS = 1.5;
const float MAP_MAX_SLOPE = 5.0;

// The shadow map's visibility of p (unit normal n, unit direction to the sun l) in cascade k: the fraction of the
// 3x3 texels around p's texel whose depth is not nearer than p's biased depth. Outside the map: lit.
float shadow_map_visibility(uint k, vec3 p, vec3 n, vec3 l) {
    Cascade c = cascades[k];
    vec4 q = c.view_proj * vec4(p, 1.0);
    int size = int(c.map_size);
    ivec2 texel = ivec2(floor((q.xy * 0.5 + 0.5) * c.map_size));
    if (any(lessThan(texel, ivec2(1))) || any(greaterThan(texel, ivec2(size - 2)))) return 1.0;
    float ndl = clamp(dot(n, l), 0.0, 1.0);
    float slope = min(sqrt(max(1.0 - ndl * ndl, 0.0)) / max(ndl, 1.0e-4), MAP_MAX_SLOPE);
    float depth = q.z - c.texel_world * (MAP_BIAS_TEXELS + MAP_SLOPE_BIAS_TEXELS * slope) / c.depth_range;
    uint base = k * uint(size) * uint(size);
    float lit = 0.0;
    for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
            lit += depth <= uintBitsToFloat(maps[base + uint(texel.y + dy) * uint(size) + uint(texel.x + dx)]) ? 1.0 : 0.0;
    return lit / 9.0;
}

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
    float tan_half_fov = push.camera.x;
    vec3 dir = normalize(fwd + right * uv.x * aspect * tan_half_fov - up * uv.y * tan_half_fov);

    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, gl_RayFlagsOpaqueEXT, 0xFFu, eye, 0.01, dir, 1.0e4);
    while (rayQueryProceedEXT(q)) {
    }
    vec3 color = mix(vec3(0.55, 0.7, 0.9), vec3(0.2, 0.3, 0.5), clamp(dir.y * 2.0, 0.0, 1.0));
    uint mode = uint(push.sun_mode.w);
    uint mask = 0u; // sky: no surface bit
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
        // The maps' answer (not looked up where mode 2 ignores it), then shadows.glsl decides per mode.
        float map = mode == RTAS_SHADOW_MODE_RAY_QUERY ? 1.0 : shadow_map_visibility(cascade, p, n, l);
        float vis = rtas_directional_shadow(tlas, mode, cascade, RTAS_DEFAULT_HYBRID_CASCADE_MASK, map, p, n, l,
                                            push.splits.w, RTAS_SHADOW_CULL_MASK);
        float ndl = max(dot(n, l), 0.0);
        // The mask word (shadow_scene.hpp): visibility, cascade, surface, facing, grazing, assisted.
        mask = uint(vis * 255.0 + 0.5) | (cascade << 8) | (1u << 10) | (dot(n, l) > 0.0 ? 1u << 11 : 0u) |
               (dot(n, l) < RTAS_HYBRID_NDOTL_THRESHOLD ? 1u << 12 : 0u) |
               (((RTAS_DEFAULT_HYBRID_CASCADE_MASK >> cascade) & 1u) != 0u ? 1u << 13 : 0u);
        vec3 albedo = s.albedo.rgb;
        if (s.checker != 0u) albedo *= ((int(floor(p.x / 2.0)) + int(floor(p.z / 2.0))) & 1) == 0 ? 1.0 : 0.82;
        float sky = 0.5 + 0.5 * n.y; // a little sky light from above
        color = albedo * (0.10 + 0.12 * sky + 0.85 * ndl * vis);
        color = mix(color, vec3(0.55, 0.7, 0.9), clamp((t - 60.0) / 120.0, 0.0, 0.6)); // distance haze
    }
    color = pow(clamp(color, 0.0, 1.0), vec3(1.0 / 2.2));
    uvec3 c8 = uvec3(color * 255.0 + 0.5);
    // One image and one mask per shadow mode, one after another in their buffers.
    uint at = mode * width * height + px.y * width + px.x;
    pixels[at] = c8.r | (c8.g << 8) | (c8.b << 16) | (255u << 24);
    masks[at] = mask;
}
