// Shared body of test_shadows.comp and test_shadows_alpha.comp (included after #version and the extensions).
layout(set = 0, binding = 1) uniform accelerationStructureEXT tlas; // the seed's binding
#include "rtas/shadows.glsl"

struct Item {
    vec4 p_mode;          // xyz position, w: mode (0 maps, 1 hybrid, 2 ray query, 3 punctual)
    vec4 n_cascade;       // xyz unit normal, w: cascade index
    vec4 l_split;         // xyz unit direction to the sun (or light position for punctual), w: farthest split
    vec4 map_mask;        // x: shadow-map visibility, y: cascade mask (as float), z: cull mask
};
struct Out { float visibility; float bias; float tmin; float ndotl; };
layout(std430, set = 0, binding = 2) readonly buffer Items { Item items[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Outs { Out outs[]; };
layout(push_constant) uniform Push { uint count; uint pad0; uint pad1; uint pad2; } push;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= push.count) return;
    Item it = items[i];
    vec3 p = it.p_mode.xyz;
    vec3 n = it.n_cascade.xyz;
    uint mode = uint(it.p_mode.w);
    uint cull = uint(it.map_mask.z);
    float v;
    if (mode == 3u) v = rtas_punctual_shadow(tlas, p, n, it.l_split.xyz, cull);
    else v = rtas_directional_shadow(tlas, mode, uint(it.n_cascade.w), uint(it.map_mask.y), it.map_mask.x, p, n,
                                     it.l_split.xyz, it.l_split.w, cull);
    outs[i].visibility = v;
    outs[i].bias = rtas_shadow_origin_bias(p);
    outs[i].tmin = rtas_shadow_tmin(p);
    outs[i].ndotl = dot(n, it.l_split.xyz);
}
