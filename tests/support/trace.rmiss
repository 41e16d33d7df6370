#version 460
#extension GL_EXT_ray_tracing : require
#extension GL_GOOGLE_include_directive : require
#include "trace_hit.glsl"

layout(location = 0) rayPayloadInEXT Hit payload;

void main() {
    payload.committed = 0;
    payload.t = -1.0;
    payload.custom_index = -1;
    payload.instance_id = -1;
    payload.primitive_id = -1;
    payload.geometry_index = -1;
    payload.front_face = 0;
}
