#version 460
// The streaming-shadows demo's cascaded shadow maps, rasterized in compute: one invocation per (triangle, caster,
// cascade) projects its triangle into the cascade's orthographic view of the sun and writes the depth of every
// texel centre it covers with atomicMin into a uint buffer (non-negative floats order like their bit patterns).
// Both windings are drawn (no culling), depth is clamped to [0, 1] (casters on the sun side of the box pancake
// onto its near plane), texels outside the map are clipped. The buffer must hold 0xFFFFFFFF (farther than any
// depth) before the dispatch; texel (x, y) of cascade k is maps[(k * map_size + y) * map_size + x].
// Dispatch (ceil(max triangles per caster / 64), caster_count, cascade count).
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_buffer_reference_uvec2 : require
layout(local_size_x = 64) in;

// One render object of the engine's draw list (std430, 96 bytes): its world transform and its surface's geometry.
struct Caster {
    mat4 world;
    uvec2 vertex_address; // the mesh's first vertex
    uvec2 index_address;  // the surface's first index; 32-bit indices
    uint vertex_stride;      // bytes; the position is the vertex's first three floats
    uint triangle_count;
    uint pad0, pad1;
};
// examples/common/shadow_scene.hpp's cascade_gpu (std430, 80 bytes).
struct Cascade {
    mat4 view_proj; // world -> map: x, y in [-1, 1], z in [0, 1]
    float texel_world;
    float depth_range;
    float map_size;
    float pad;
};
layout(std430, set = 0, binding = 0) readonly buffer Casters { Caster casters[]; };
layout(std430, set = 0, binding = 1) readonly buffer Cascades { Cascade cascades[]; };
layout(std430, set = 0, binding = 2) buffer Maps { uint maps[]; };
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Floats { float v[]; };
layout(buffer_reference, std430, buffer_reference_align = 4) readonly buffer Indices { uint i[]; };

layout(push_constant) uniform Push {
    uint caster_count;
    uint map_size;
    uint pad0, pad1;
} push;

// Vertex `index` of caster c in cascade k's texel space: x, y in texels, z the map depth.
vec3 to_map(Caster c, mat4 view_proj, uint index) {
    uint base = index * (c.vertex_stride / 4u);
    Floats f = Floats(c.vertex_address);
    vec4 q = view_proj * (c.world * vec4(f.v[base], f.v[base + 1u], f.v[base + 2u], 1.0));
    return vec3((q.xy * 0.5 + 0.5) * float(push.map_size), q.z);
}

float edge(vec2 a, vec2 b, vec2 p) { return (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x); }

void main() {
    uint tri = gl_GlobalInvocationID.x, ci = gl_WorkGroupID.y, k = gl_WorkGroupID.z;
    if (ci >= push.caster_count) return;
    Caster c = casters[ci];
    if (tri >= c.triangle_count) return;
    mat4 view_proj = cascades[k].view_proj;
    Indices ind = Indices(c.index_address);
    vec3 a = to_map(c, view_proj, ind.i[tri * 3u]);
    vec3 b = to_map(c, view_proj, ind.i[tri * 3u + 1u]);
    vec3 d = to_map(c, view_proj, ind.i[tri * 3u + 2u]);
    float area = edge(a.xy, b.xy, d.xy);
    if (abs(area) < 1.0e-6) return; // edge-on to the sun: covers no texel centre
    float s = sign(area);
    int size = int(push.map_size);
    vec2 lo_f = min(a.xy, min(b.xy, d.xy)), hi_f = max(a.xy, max(b.xy, d.xy));
    ivec2 lo = max(ivec2(floor(lo_f - 0.5)), ivec2(0));
    ivec2 hi = min(ivec2(ceil(hi_f - 0.5)), ivec2(size - 1));
    uint base = k * uint(size) * uint(size);
    for (int y = lo.y; y <= hi.y; ++y)
        for (int x = lo.x; x <= hi.x; ++x) {
            vec2 p = vec2(x, y) + 0.5;
            float w0 = edge(b.xy, d.xy, p) * s, w1 = edge(d.xy, a.xy, p) * s, w2 = edge(a.xy, b.xy, p) * s;
            if (w0 < 0.0 || w1 < 0.0 || w2 < 0.0) continue;
            float z = clamp((w0 * a.z + w1 * b.z + w2 * d.z) / abs(area), 0.0, 1.0);
            atomicMin(maps[base + uint(y) * uint(size) + uint(x)], floatBitsToUint(z));
        }
}
