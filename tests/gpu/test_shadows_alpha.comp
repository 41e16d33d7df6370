#version 460
// shaders/rtas/shadows.glsl with an alpha-test hook: non-opaque triangles occlude only where the hook says solid.
// The test's "texture": primitive 0 of every non-opaque geometry is solid, primitive 1 is cut out.
#extension GL_EXT_ray_query : require
#extension GL_GOOGLE_include_directive : require
layout(local_size_x = 64) in;

bool test_alpha(int custom_index, int geometry_index, int primitive_index, vec2 barycentrics) {
    return primitive_index == 0;
}
#define RTAS_SHADOW_ALPHA_TEST test_alpha

#include "test_shadows_body.glsl"
