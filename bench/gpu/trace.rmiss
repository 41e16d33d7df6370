#version 460
// bench_gpu: no hit (trace.rgen).
#extension GL_EXT_ray_tracing : require
layout(location = 0) rayPayloadInEXT float payload;
void main() { payload = -1.0; }
