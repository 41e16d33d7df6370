#version 460
// Test tracer: one ray query per ray, recording the committed hit and how many candidate (non-opaque) triangle
// intersections the traversal reported. push.confirm != 0 confirms every candidate (an alpha test that passes).
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require
#include "trace_hit.glsl"
layout(local_size_x = 64) in;

layout(set = 0, binding = 0) uniform accelerationStructureEXT tlas;
struct Ray { vec4 origin_tmin; vec4 dir_tmax; };
layout(std430, set = 0, binding = 1) readonly buffer Rays { Ray rays[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Hits { Hit hits[]; };
layout(push_constant) uniform Push { uint count; uint ray_flags; uint cull_mask; uint confirm; } push;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= push.count) return;
    Ray r = rays[i];
    rayQueryEXT q;
    rayQueryInitializeEXT(q, tlas, push.ray_flags, push.cull_mask, r.origin_tmin.xyz, r.origin_tmin.w,
                          r.dir_tmax.xyz, r.dir_tmax.w);
    uint candidates = 0;
    while (rayQueryProceedEXT(q)) {
        if (rayQueryGetIntersectionTypeEXT(q, false) == gl_RayQueryCandidateIntersectionTriangleEXT) {
            candidates++;
            if (push.confirm != 0) rayQueryConfirmIntersectionEXT(q);
        }
    }
    Hit h;
    h.candidates = candidates;
    if (rayQueryGetIntersectionTypeEXT(q, true) == gl_RayQueryCommittedIntersectionTriangleEXT) {
        h.committed = 1;
        h.t = rayQueryGetIntersectionTEXT(q, true);
        h.custom_index = rayQueryGetIntersectionInstanceCustomIndexEXT(q, true);
        h.instance_id = rayQueryGetIntersectionInstanceIdEXT(q, true);
        h.primitive_id = rayQueryGetIntersectionPrimitiveIndexEXT(q, true);
        h.geometry_index = rayQueryGetIntersectionGeometryIndexEXT(q, true);
        h.front_face = rayQueryGetIntersectionFrontFaceEXT(q, true) ? 1u : 0u;
    } else {
        h.committed = 0;
        h.t = -1.0;
        h.custom_index = -1;
        h.instance_id = -1;
        h.primitive_id = -1;
        h.geometry_index = -1;
        h.front_face = 0;
    }
    hits[i] = h;
}
