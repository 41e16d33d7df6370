#version 460
#extension GL_EXT_ray_tracing : require
#extension GL_GOOGLE_include_directive : require
#include "trace_hit.glsl"

layout(location = 0) rayPayloadInEXT Hit payload;
hitAttributeEXT vec2 barycentrics;

void main() {
    payload.committed = 1;
    payload.t = gl_HitTEXT;
    payload.custom_index = gl_InstanceCustomIndexEXT;
    payload.instance_id = gl_InstanceID;
    payload.primitive_id = gl_PrimitiveID;
    payload.geometry_index = gl_GeometryIndexEXT;
    payload.front_face = gl_HitKindEXT == gl_HitKindFrontFacingTriangleEXT ? 1u : 0u;
}
