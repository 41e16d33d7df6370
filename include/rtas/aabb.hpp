#ifndef RTAS_AABB_HPP
#define RTAS_AABB_HPP

// Axis-aligned boxes, as the retained instance set measures refit quality with them: a mesh's object-space box,
// an instance's world-space box (the mesh's box through the instance's transform, in centre / half-extent form),
// their half-perimeters and the growth of a box since a build. An empty box (lo > hi) means unknown and measures 0.
// A mesh box with a NaN or infinite bound (an "unbounded" mesh, such as a skybox's {-inf, +inf}) is unknown too: it
// has no extent to measure, so an instance of it counts as the point at its translation. A measure past float's
// range (a finite transform with a huge scale) counts as measure_limit, so that sums over many boxes stay finite.
// Pure, allocation-free.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <limits>

// The SSE2 form where detail/transform_rows.hpp has its SSE2 rows (RTAS_DETAIL_NO_SSE2, tests only, selects the
// portable form on x86-64 too).
#include "rtas/detail/transform_rows.hpp"
#include "rtas/transform.hpp"

namespace rtas {

// Axis-aligned box (object space for a mesh, world space for an instance). Empty (lo > hi) means unknown, and so
// does a box with a NaN or infinite bound (detail::known).
struct aabb {
    float lo[3] = {1, 1, 1};
    float hi[3] = {0, 0, 0};

    constexpr bool empty() const noexcept { return lo[0] > hi[0] || lo[1] > hi[1] || lo[2] > hi[2]; }
};

namespace detail {
// Whether the refit-quality rule can measure with b: not empty, and all six bounds finite. Any other box means
// unknown. (Each compare is false for NaN.)
constexpr bool known(const aabb& b) noexcept {
    constexpr float most = std::numeric_limits<float>::max();
    for (int i = 0; i < 3; ++i)
        if (!(b.lo[i] <= b.hi[i] && b.lo[i] >= -most && b.hi[i] <= most)) return false;
    return true;
}
// b when known(b), else the empty box: what a box given by the engine means to the rule.
constexpr aabb known_or_empty(const aabb& b) noexcept { return known(b) ? b : aabb{}; }

// The most one box's half-perimeter or growth counts for. A box whose measure overflows float (a finite transform
// with a huge scale: its extent is infinite, its growth infinite or NaN) counts this much, so that a sum over every
// slot (2^32 of them) stays finite in a double and such a box still outweighs any ordinary one.
inline constexpr float measure_limit = std::numeric_limits<float>::max();
// x, or measure_limit where x is past it or NaN (a compare and select that compiles to minss: branch-free).
constexpr float capped(float x) noexcept { return x < measure_limit ? x : measure_limit; }
constexpr double capped(double x) noexcept { return x < double(measure_limit) ? x : double(measure_limit); }

// Sum of the three extents (half the box's surface-area heuristic perimeter); 0 for an empty box, capped at
// measure_limit (an infinite or NaN bound measures that much).
constexpr double half_perimeter(const aabb& b) noexcept {
    if (b.empty()) return 0;
    return capped(double(b.hi[0] - b.lo[0]) + double(b.hi[1] - b.lo[1]) + double(b.hi[2] - b.lo[2]));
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

// A box as centre and half-extent, the form the refit-quality rule computes in: a mesh's box through a transform
// is its centre through the transform and its half-extent through the transform's absolute values (Arvo's method),
// with no compare. An unknown mesh box (not detail::known: empty, or a bound NaN or infinite) is the point at the
// origin (c = e = 0), so an instance of it is its translation point.
struct centred_box {
    float c[3] = {0, 0, 0};
    float e[3] = {0, 0, 0};
};
constexpr centred_box centred(const aabb& b) noexcept {
    centred_box r;
    if (!known(b)) return r;
    for (int j = 0; j < 3; ++j) {
        r.c[j] = 0.5f * (b.lo[j] + b.hi[j]);
        r.e[j] = 0.5f * (b.hi[j] - b.lo[j]);
    }
    return r;
}
constexpr aabb to_aabb(const centred_box& b) noexcept {
    aabb r;
    for (int i = 0; i < 3; ++i) {
        r.lo[i] = b.c[i] - b.e[i];
        r.hi[i] = b.c[i] + b.e[i];
    }
    return r;
}
// The world box of a mesh with object-space box `local` placed by t. Branch-free.
inline centred_box transform_box(const transform3x4& t, const centred_box& local) noexcept {
    centred_box w;
    for (int i = 0; i < 3; ++i) {
        const float* r = t.m[i];
        w.c[i] = r[3] + r[0] * local.c[0] + r[1] * local.c[1] + r[2] * local.c[2];
        w.e[i] = std::fabs(r[0]) * local.e[0] + std::fabs(r[1]) * local.e[1] + std::fabs(r[2]) * local.e[2];
    }
    return w;
}
// How much `now` grew `built`: the half-perimeter of their join minus built's, i.e. per axis how far `now` reaches
// past `built` on either side, max(0, d + k) + max(0, k - d) with d the centres' distance and k the half-extents'
// difference, computed as k + (|d + k| + |k - d|) / 2 (no compare: a compare and select compiles to a branch,
// mispredicted as often as the sign of the growth changes). Capped at measure_limit (a growth that overflows float
// is infinite or NaN). Branch-free.
inline float box_growth(const centred_box& built, const centred_box& now) noexcept {
    float g = 0;
    for (int i = 0; i < 3; ++i) {
        const float d = now.c[i] - built.c[i], k = now.e[i] - built.e[i];
        g += k + 0.5f * (std::fabs(d + k) + std::fabs(k - d));
    }
    return capped(g);
}
#if defined(RTAS_DETAIL_ROWS_SSE2)
// growth_at with t's rows in registers (t.r[i] lane j = m[i][j]), for a caller that has loaded them already. The
// three axes go in one register (the rows transposed to columns), in the same order of operations as the scalar
// form, so the two give the same value; lane 3 is computed and never read. `built` is read as two 16-byte loads
// from its own six floats (c0 c1 c2 e0 and c2 e0 e1 e2), not assembled from scalars. Branch-free.
inline float growth_rows(const transform_rows& t, const centred_box& local, const centred_box& built) noexcept {
    static_assert(sizeof(centred_box) == 6 * sizeof(float) && offsetof(centred_box, e) == 3 * sizeof(float),
                  "growth_rows reads centred_box as six packed floats: c[3] then e[3]");
    __m128 c0 = t.r[0], c1 = t.r[1], c2 = t.r[2], c3 = _mm_setzero_ps();
    _MM_TRANSPOSE4_PS(c0, c1, c2, c3); // c0..c2: the linear part's columns, c3: the translation; lane 3 zero
    const __m128 sign = _mm_set1_ps(-0.0f);
    const __m128 c = _mm_add_ps(_mm_add_ps(_mm_add_ps(c3, _mm_mul_ps(c0, _mm_set1_ps(local.c[0]))),
                                           _mm_mul_ps(c1, _mm_set1_ps(local.c[1]))),
                                _mm_mul_ps(c2, _mm_set1_ps(local.c[2])));
    const __m128 e = _mm_add_ps(_mm_add_ps(_mm_mul_ps(_mm_andnot_ps(sign, c0), _mm_set1_ps(local.e[0])),
                                           _mm_mul_ps(_mm_andnot_ps(sign, c1), _mm_set1_ps(local.e[1]))),
                                _mm_mul_ps(_mm_andnot_ps(sign, c2), _mm_set1_ps(local.e[2])));
    const float* b = &built.c[0];
    const __m128 bc = _mm_loadu_ps(b);                                       // c0 c1 c2 (e0)
    const __m128 b2 = _mm_loadu_ps(b + 2);                                   // (c2) e0 e1 e2
    const __m128 be = _mm_shuffle_ps(b2, b2, _MM_SHUFFLE(3, 3, 2, 1));       // e0 e1 e2 (e2)
    const __m128 d = _mm_sub_ps(c, bc);
    const __m128 k = _mm_sub_ps(e, be);
    const __m128 g = _mm_add_ps(k, _mm_mul_ps(_mm_set1_ps(0.5f), _mm_add_ps(_mm_andnot_ps(sign, _mm_add_ps(d, k)),
                                                                           _mm_andnot_ps(sign, _mm_sub_ps(k, d)))));
    // (g0 + g1) + g2 in lane 0, the scalar form's order, capped as the scalar form caps it.
    const __m128 g01 = _mm_add_ss(g, _mm_shuffle_ps(g, g, _MM_SHUFFLE(1, 1, 1, 1)));
    return capped(_mm_cvtss_f32(_mm_add_ss(g01, _mm_shuffle_ps(g, g, _MM_SHUFFLE(2, 2, 2, 2)))));
}
#endif
// box_growth(built, transform_box(t, local)): how much an instance of a mesh with object-space box `local`, placed
// by t, grew its box at the build. With SSE2, growth_rows over t's rows: the same value. Branch-free.
inline float growth_at(const transform3x4& t, const centred_box& local, const centred_box& built) noexcept {
#if defined(RTAS_DETAIL_ROWS_SSE2)
    return growth_rows(load_rows(t), local, built);
#else
    return box_growth(built, transform_box(t, local));
#endif
}
} // namespace detail

} // namespace rtas

#endif // RTAS_AABB_HPP
