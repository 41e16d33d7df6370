// hello's scene, shared with custom_allocator: the application's own types (rtas detects their members: a
// `surfaces` range of rtas::surface_desc and an `id`; a draw list with `objects`; no traits to write), a ground
// square and a tile drawn twice, and what shaders/hello.comp's 4x4 grid of rays must see once both are built.
#pragma once

#include <cstdint>
#include <cstring>
#include <vector>

#include "example_context.hpp"

#include <rtas/traits.hpp>

namespace example {

struct Mesh {
    std::uint64_t id = 0;                       // stable key: copies with one id share a BLAS
    std::vector<rtas::surface_desc> surfaces;   // one triangle geometry each
};
struct Object {
    const Mesh* mesh = nullptr;
    rtas::transform3x4 transform = rtas::identity_transform;
    std::uint32_t custom_index = 0;             // gl_InstanceCustomIndexEXT
};
struct DrawList {
    std::vector<Object> objects;
};

inline rtas::transform3x4 translate(float x, float y, float z) {
    rtas::transform3x4 t = rtas::identity_transform;
    t.m[0][3] = x, t.m[1][3] = y, t.m[2][3] = z;
    return t;
}

// What the 4x4 grid must see once everything is built: g = ground (t 5), A = tile at z 1 (t 4), B = tile at z 2 (t 3).
inline constexpr const char* hello_expected[4] = {"ggAA", "ggAA", "BBgg", "BBgg"};
inline float hello_expected_t(char c) { return c == 'g' ? 5.0f : c == 'A' ? 4.0f : 3.0f; }

// A ground square [-2,2]^2 (one surface) and a tile [0,2]^2 (two surfaces, one triangle each), z = 0, in two
// host-visible buffers; drawn as the ground, the tile lifted to z 1, and the tile moved to (-2,-2) at z 2.
struct hello_scene {
    buffer vb, ib;
    Mesh ground, tile;
    DrawList draw;

    explicit hello_scene(const context& ctx) {
        const float positions[] = {-2, -2, 0, 2, -2, 0, 2, 2, 0, -2, 2, 0,   // ground
                                   0, 0, 0,  2, 0, 0,  2, 2, 0, 0, 2, 0};   // tile
        const std::uint32_t indices[] = {0, 1, 2, 0, 2, 3, /* tile */ 0, 1, 3, 1, 2, 3};
        const VkBufferUsageFlags geometry = VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR;
        vb = ctx.make_buffer(sizeof positions, geometry, true);
        ib = ctx.make_buffer(sizeof indices, geometry, true);
        std::memcpy(vb.mapped, positions, sizeof positions);
        std::memcpy(ib.mapped, indices, sizeof indices);
        auto surface = [&](std::uint32_t first_vertex, std::uint32_t first_index, std::uint32_t triangles) {
            return rtas::surface_desc{.vertex_address = vb.address + first_vertex * 12u,
                                      .vertex_stride = 12,
                                      .max_vertex = 3,
                                      .index_address = ib.address + first_index * 4u,
                                      .triangle_count = triangles};
        };
        ground = {1, {surface(0, 0, 2)}};
        tile = {2, {surface(4, 6, 1), surface(4, 9, 1)}};
        draw = {{{&ground, translate(0, 0, 0), 'g'}, {&tile, translate(0, 0, 1), 'A'}, {&tile, translate(-2, -2, 2), 'B'}}};
    }
    hello_scene(const hello_scene&) = delete; // draw points at ground and tile
    hello_scene& operator=(const hello_scene&) = delete;

    void destroy(const context& ctx) {
        ctx.destroy(vb);
        ctx.destroy(ib);
    }
};

} // namespace example
