#version 460
// Drives shaders/rtas/shadows.glsl: one query per item, the mode and light given per item. No alpha-test hook:
// every surface occludes.
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require
layout(local_size_x = 64) in;

#include "test_shadows_body.glsl"
