#ifndef RTAS_GLM_HPP
#define RTAS_GLM_HPP

// GLM adapter (optional; the core never includes GLM). Makes glm::mat4 (column-major, m[col][row]) a
// transform_source: transform[row][col] = m[col][row] for rows 0..2 (the bottom row 0,0,0,1 is dropped). Include
// after or instead of rtas/traits.hpp.

#include <glm/mat4x4.hpp>

#include "rtas/detail/transform_rows.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// Row-major 3x4 from a column-major affine glm matrix. Pure, thread-safe. Any projective bottom row is ignored.
template <glm::qualifier Q>
constexpr transform3x4 to_transform3x4(const glm::mat<4, 4, float, Q>& m) noexcept {
    transform3x4 t{};
    for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 4; ++col) t.m[row][col] = m[col][row];
    return t;
}

template <glm::qualifier Q>
struct transform_adapter<glm::mat<4, 4, float, Q>> {
    static transform3x4 convert(const glm::mat<4, 4, float, Q>& m) noexcept { return to_transform3x4(m); }
};

#if defined(RTAS_DETAIL_ROWS_SSE2)
// The packer's row load: the four columns loaded and transposed in registers (rows 0..2 of the transpose are
// exactly to_transform3x4's rows).
template <glm::qualifier Q>
struct detail::rows_loader<glm::mat<4, 4, float, Q>> {
    static_assert(sizeof(glm::mat<4, 4, float, Q>) == 16 * sizeof(float), "glm::mat4 must be 16 contiguous floats");
    static transform_rows load(const glm::mat<4, 4, float, Q>& m) noexcept {
        const float* p = &m[0][0];
        const __m128 c0 = _mm_loadu_ps(p), c1 = _mm_loadu_ps(p + 4), c2 = _mm_loadu_ps(p + 8),
                     c3 = _mm_loadu_ps(p + 12);
        const __m128 t0 = _mm_unpacklo_ps(c0, c1); // m00 m01 m10 m11
        const __m128 t1 = _mm_unpacklo_ps(c2, c3); // m02 m03 m12 m13
        const __m128 t2 = _mm_unpackhi_ps(c0, c1); // m20 m21 m30 m31
        const __m128 t3 = _mm_unpackhi_ps(c2, c3); // m22 m23 m32 m33
        return {{_mm_movelh_ps(t0, t1), _mm_movehl_ps(t1, t0), _mm_movelh_ps(t2, t3)}};
    }
};
#endif

#if defined(RTAS_DETAIL_ROWS_AVX2)
// The same transpose in AVX2: columns 0|1 and 2|3 as two 256-bit loads; one in-lane shuffle pairs each column's
// first two (or last two) entries with the next column pair's, one cross-lane permute orders them into rows 0|1
// (or rows 2|3, whose row 3 the record's tail replaces).
template <glm::qualifier Q>
struct detail::rows_loader_avx2<glm::mat<4, 4, float, Q>> {
    static_assert(sizeof(glm::mat<4, 4, float, Q>) == 16 * sizeof(float), "glm::mat4 must be 16 contiguous floats");
    RTAS_DETAIL_TARGET_AVX2 static transform_rows_avx2 load(const glm::mat<4, 4, float, Q>& m) noexcept {
        const float* p = &m[0][0];
        const __m256 c01 = _mm256_loadu_ps(p), c23 = _mm256_loadu_ps(p + 8);
        // lanes: m00 m01 m20 m21 | m10 m11 m30 m31 (m[col][row]), and the same for rows 2 and 3.
        const __m256 lo = _mm256_shuffle_ps(c01, c23, _MM_SHUFFLE(1, 0, 1, 0));
        const __m256 hi = _mm256_shuffle_ps(c01, c23, _MM_SHUFFLE(3, 2, 3, 2));
        const __m256i order = _mm256_setr_epi32(0, 4, 2, 6, 1, 5, 3, 7);
        return {_mm256_permutevar8x32_ps(lo, order), _mm256_permutevar8x32_ps(hi, order)};
    }
};
#endif

} // namespace rtas

#endif // RTAS_GLM_HPP
