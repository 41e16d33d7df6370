#version 460
// bench_gpu: the closest hit's distance (trace.rgen).
#extension GL_EXT_ray_tracing : require
layout(location = 0) rayPayloadInEXT float payload;
void main() { payload = gl_HitTEXT; }
