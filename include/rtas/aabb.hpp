#ifndef RTAS_AABB_HPP
#define RTAS_AABB_HPP

// Axis-aligned boxes, as the retained instance set measures refit quality with them: a mesh's object-space box,
// an instance's world-space box (the mesh's box through the instance's transform), their half-perimeters and the
// growth of a box since a build. An empty box (lo > hi) means unknown and measures 0. Pure, allocation-free.

#include <algorithm>

#include "rtas/transform.hpp"

namespace rtas {

// Axis-aligned box (object space for a mesh, world space for an instance). Empty (lo > hi) means unknown.
struct aabb {
    float lo[3] = {1, 1, 1};
    float hi[3] = {0, 0, 0};

    constexpr bool empty() const noexcept { return lo[0] > hi[0] || lo[1] > hi[1] || lo[2] > hi[2]; }
};

namespace detail {
// Sum of the three extents (half the box's surface-area heuristic perimeter); 0 for an empty box.
constexpr double half_perimeter(const aabb& b) noexcept {
    if (b.empty()) return 0;
    return double(b.hi[0] - b.lo[0]) + double(b.hi[1] - b.lo[1]) + double(b.hi[2] - b.lo[2]);
}
// The smallest box holding both (an empty one is ignored).
constexpr aabb join(const aabb& a, const aabb& b) noexcept {
    if (a.empty()) return b;
    if (b.empty()) return a;
    aabb r;
    for (int i = 0; i < 3; ++i) {
        r.lo[i] = std::min(a.lo[i], b.lo[i]);
        r.hi[i] = std::max(a.hi[i], b.hi[i]);
    }
    return r;
}
// How much `now` grew `built`: the half-perimeter of their join minus built's.
constexpr double box_growth(const aabb& built, const aabb& now) noexcept {
    return half_perimeter(join(built, now)) - half_perimeter(built);
}
// The world box of a mesh with object-space box `local` placed by t; an empty `local` gives the translation point.
constexpr aabb transform_box(const transform3x4& t, const aabb& local) noexcept {
    const float tx = t.m[0][3], ty = t.m[1][3], tz = t.m[2][3];
    aabb w{{tx, ty, tz}, {tx, ty, tz}};
    if (local.empty()) return w;
    // Arvo's method: each output axis gathers the min / max of every matrix term.
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
            const float a = t.m[i][j] * local.lo[j], b = t.m[i][j] * local.hi[j];
            w.lo[i] += std::min(a, b);
            w.hi[i] += std::max(a, b);
        }
    }
    return w;
}
} // namespace detail

} // namespace rtas

#endif // RTAS_AABB_HPP
