// rtas ray-query shadows: the seed's three shadow modes on the shader side.
//
//   RTAS_SHADOW_MODE_MAPS      (0) shadow maps only (CSM): the shadow-map visibility passes through
//   RTAS_SHADOW_MODE_HYBRID    (1) shadow maps, with ray queries assisting the cascades whose bit is set in a mask
//                                  (default 0b1110) where N.L < 0.25 (grazing light, where maps alias): a hit darkens
//   RTAS_SHADOW_MODE_RAY_QUERY (2) ray queries only, no shadow maps
//
// Include after `#extension GL_EXT_ray_query : require` and the TLAS declaration (the seed binds it at set 0,
// binding 1; rtas::vk::tlas_layout_binding makes that binding). Functions take the TLAS as a parameter.
// Shadow rays: gl_RayFlagsTerminateOnFirstHitEXT, cull mask configurable (0xFF by default); origin offset along the
// normal by max(0.01, 8 ulp(p)) and tmin max(0.02, 16 ulp(p)), both growing with the float spacing at |p| so that
// large worlds do not self-shadow.
//
// Alpha-tested surfaces (built non-opaque by rtas: surface_desc::opaque = false). Without a hook every surface
// occludes (gl_RayFlagsOpaqueEXT). To let cut-outs cast cut-out shadows, define before including this file
//   #define RTAS_SHADOW_ALPHA_TEST my_alpha_test
//   bool my_alpha_test(int custom_index, int geometry_index, int primitive_index, vec2 barycentrics);
// returning true where the surface is solid: non-opaque candidates are then confirmed only where it says so
// (opaque geometry always occludes).
#ifndef RTAS_SHADOWS_GLSL
#define RTAS_SHADOWS_GLSL

const uint RTAS_SHADOW_MODE_MAPS = 0u;
const uint RTAS_SHADOW_MODE_HYBRID = 1u;
const uint RTAS_SHADOW_MODE_RAY_QUERY = 2u;
const uint RTAS_DEFAULT_HYBRID_CASCADE_MASK = 0xEu; // cascades 1, 2, 3 assisted; cascade 0 has the densest map
const float RTAS_HYBRID_NDOTL_THRESHOLD = 0.25;
const uint RTAS_SHADOW_CULL_MASK = 0xFFu;
const float RTAS_MIN_ORIGIN_BIAS = 0.01;
const float RTAS_MIN_TMIN = 0.02;

// Spacing between x and the next float of larger magnitude (one ulp at |x|).
float rtas_ulp(float x) {
    float a = abs(x);
    return uintBitsToFloat(floatBitsToUint(a) + 1u) - a;
}

// ulp at the largest component of p: the float spacing that limits precision at p.
float rtas_ulp3(vec3 p) {
    vec3 a = abs(p);
    return rtas_ulp(max(a.x, max(a.y, a.z)));
}

float rtas_shadow_origin_bias(vec3 p) { return max(RTAS_MIN_ORIGIN_BIAS, 8.0 * rtas_ulp3(p)); }
float rtas_shadow_tmin(vec3 p) { return max(RTAS_MIN_TMIN, 16.0 * rtas_ulp3(p)); }

// True when anything in `tlas` (instances passing cull_mask) lies between p (offset along the unit normal n) and
// tmax along the unit direction l.
// tmax along the unit direction l. Shadow rays stop at the first hit.
bool rtas_occluded_from(accelerationStructureEXT tlas, vec3 origin, float tmin, vec3 l, float tmax, uint cull_mask) {
    if (tmax <= tmin) return false;
#ifdef RTAS_SHADOW_ALPHA_TEST
    const uint flags = gl_RayFlagsTerminateOnFirstHitEXT;
#else
    const uint flags = gl_RayFlagsTerminateOnFirstHitEXT | gl_RayFlagsOpaqueEXT;
#endif
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, flags, cull_mask, origin, tmin, l, tmax);
    while (rayQueryProceedEXT(q)) {
#ifdef RTAS_SHADOW_ALPHA_TEST
        if (rayQueryGetIntersectionTypeEXT(q, false) == gl_RayQueryCandidateIntersectionTriangleEXT &&
            RTAS_SHADOW_ALPHA_TEST(rayQueryGetIntersectionInstanceCustomIndexEXT(q, false),
                                   rayQueryGetIntersectionGeometryIndexEXT(q, false),
                                   rayQueryGetIntersectionPrimitiveIndexEXT(q, false),
                                   rayQueryGetIntersectionBarycentricsEXT(q, false)))
            rayQueryConfirmIntersectionEXT(q);
#endif
    }
    return rayQueryGetIntersectionTypeEXT(q, true) != gl_RayQueryCommittedIntersectionNoneEXT;
}

bool rtas_occluded(accelerationStructureEXT tlas, vec3 p, vec3 n, vec3 l, float tmax, uint cull_mask) {
    return rtas_occluded_from(tlas, p + n * rtas_shadow_origin_bias(p), rtas_shadow_tmin(p), l, tmax, cull_mask);
}

// Directional light (the sun), l = unit direction towards the light. shadow_map_visibility is what the cascade
// lookup gave (1 lit, 0 shadowed); cascade the index of the cascade p falls in; farthest_split the far distance
// of the last cascade (RT-only rays reach as far as the maps would). Returns visibility in [0, 1].
float rtas_directional_shadow(accelerationStructureEXT tlas, uint mode, uint cascade, uint cascade_mask,
                              float shadow_map_visibility, vec3 p, vec3 n, vec3 l, float farthest_split,
                              uint cull_mask) {
    if (mode == RTAS_SHADOW_MODE_RAY_QUERY)
        return rtas_occluded(tlas, p, n, l, farthest_split, cull_mask) ? 0.0 : 1.0;
    if (mode == RTAS_SHADOW_MODE_HYBRID) {
        bool assisted = cascade < 32u && ((cascade_mask >> cascade) & 1u) != 0u;
        if (assisted && dot(n, l) < RTAS_HYBRID_NDOTL_THRESHOLD &&
            rtas_occluded(tlas, p, n, l, farthest_split, cull_mask))
            return 0.0;
        return shadow_map_visibility;
    }
    return shadow_map_visibility;
}

// Punctual light (point or spot) at light_pos: the ray runs from the biased origin towards the light and stops
// tmin short of it, so geometry at the light itself (a bulb) does not shadow; give emitters their own cull-mask bit
// to exclude larger light proxies.
float rtas_punctual_shadow(accelerationStructureEXT tlas, vec3 p, vec3 n, vec3 light_pos, uint cull_mask) {
    vec3 origin = p + n * rtas_shadow_origin_bias(p);
    float tmin = rtas_shadow_tmin(p);
    vec3 to_light = light_pos - origin;
    float dist = length(to_light);
    if (dist <= 2.0 * tmin) return 1.0;
    return rtas_occluded_from(tlas, origin, tmin, to_light / dist, dist - tmin, cull_mask) ? 0.0 : 1.0;
}

#endif // RTAS_SHADOWS_GLSL
