#ifndef RTAS_DETAIL_TRANSFORM_ROWS_HPP
#define RTAS_DETAIL_TRANSFORM_ROWS_HPP

// Internal: a transform's three rows as one value the packer checks and stores without a round trip through
// memory. With SSE2 (x86-64) the rows are three __m128 registers, finiteness is one mask test over the 12 floats
// and a store is three 16-byte writes; elsewhere the rows are a transform3x4 and the checks are scalar. Either
// way the bits are exactly those of transform_adapter<T>::convert. all_finite is the same finiteness test over a
// span of transforms (the instance set's whole-frame check). Not part of the public API.

#include <array>
#include <concepts>
#include <cstdint>
#include <cstring>
#include <span>
#include <type_traits>

#include "rtas/transform.hpp"

// RTAS_DETAIL_NO_SSE2 (tests only) selects the portable path on x86-64 too.
#if (defined(__SSE2__) || defined(_M_X64)) && !defined(RTAS_DETAIL_NO_SSE2)
#  include <emmintrin.h>
#  define RTAS_DETAIL_ROWS_SSE2 1
#endif

namespace rtas::detail {

// Whether every value of t is finite (the scalar rule the vector forms below answer too). A float is not finite when
// its exponent bits are all set; branch-free over the 12 values.
inline bool finite(const transform3x4& t) noexcept {
    std::uint32_t bits[12];
    std::memcpy(bits, &t, sizeof bits);
    constexpr std::uint32_t exponent = 0x7f800000u;
    std::uint32_t bad = 0;
    for (std::uint32_t b : bits) bad |= static_cast<std::uint32_t>((b & exponent) == exponent);
    return bad == 0;
}

#if defined(RTAS_DETAIL_ROWS_SSE2)
// Row i of a row-major 3x4 transform in r[i] (lane j = m[i][j]).
struct transform_rows {
    __m128 r[3];
};
// The 12 floats at p (row-major, 3 rows of 4) as rows; p needs no alignment.
inline transform_rows load_rows(const float* p) noexcept {
    return {{_mm_loadu_ps(p), _mm_loadu_ps(p + 4), _mm_loadu_ps(p + 8)}};
}
// Writes the rows as 12 row-major floats at dst (no alignment needed).
inline void store_rows(const transform_rows& t, float* dst) noexcept {
    _mm_storeu_ps(dst, t.r[0]);
    _mm_storeu_ps(dst + 4, t.r[1]);
    _mm_storeu_ps(dst + 8, t.r[2]);
}
// Whether all 12 values are finite. A float is not finite when its exponent bits are all set, i.e. when its
// magnitude bits are at least 0x7f800000, i.e. when their high 16 bits are at least 0x7f80 (the low 16 bits of
// 0x7f800000 are zero). The magnitudes' high halves (0..0x7fff, positive as int16) of the three rows are folded by
// a signed 16-bit max (row_magnitudes), then compared once (magnitudes_finite); the low halves are compared against
// 0x7fff, which nothing exceeds. all_finite folds many transforms' the same way before its one compare.
inline __m128i row_magnitudes(const transform_rows& t) noexcept {
    const __m128i magnitude = _mm_set1_epi32(0x7fffffff);
    const auto mag = [&](__m128 v) { return _mm_and_si128(_mm_castps_si128(v), magnitude); };
    return _mm_max_epi16(_mm_max_epi16(mag(t.r[0]), mag(t.r[1])), mag(t.r[2]));
}
inline bool magnitudes_finite(__m128i folded) noexcept {
    const __m128i limit = _mm_set1_epi32(0x7f7f7fff); // high half: largest finite 0x7f7f; low half: never
    return _mm_movemask_epi8(_mm_cmpgt_epi16(folded, limit)) == 0;
}
inline bool rows_finite(const transform_rows& t) noexcept { return magnitudes_finite(row_magnitudes(t)); }
#else
struct transform_rows {
    transform3x4 t;
};
inline transform_rows load_rows(const float* p) noexcept {
    transform_rows r;
    std::memcpy(&r.t, p, sizeof r.t);
    return r;
}
inline void store_rows(const transform_rows& t, float* dst) noexcept { std::memcpy(dst, &t.t, sizeof t.t); }
inline bool rows_finite(const transform_rows& t) noexcept { return finite(t.t); }
#endif

inline transform_rows load_rows(const transform3x4& t) noexcept { return load_rows(&t.m[0][0]); }

// Whether every value of every transform in ts is finite: rows_finite over a span, one fold per transform and one
// compare at the end with SSE2. Branch-free.
inline bool all_finite(std::span<const transform3x4> ts) noexcept {
#if defined(RTAS_DETAIL_ROWS_SSE2)
    __m128i folded = _mm_setzero_si128(); // below every high half's limit
    for (const transform3x4& t : ts) folded = _mm_max_epi16(folded, row_magnitudes(load_rows(t)));
    return magnitudes_finite(folded);
#else
    bool ok = true;
    for (const transform3x4& t : ts) ok &= finite(t);
    return ok;
#endif
}

// rows_loader<T>::load(const T&) -> transform_rows, for a T whose layout lets the rows be loaded (or transposed)
// straight into registers; its result must equal load_rows(transform_adapter<T>::convert(t)) bit for bit. Given
// here for the row-major types of transform.hpp; rtas/glm.hpp adds glm::mat4. Other types go through convert().
template <class T>
struct rows_loader {};
template <>
struct rows_loader<transform3x4> {
    static transform_rows load(const transform3x4& t) noexcept { return load_rows(&t.m[0][0]); }
};
template <>
struct rows_loader<VkTransformMatrixKHR> {
    static transform_rows load(const VkTransformMatrixKHR& t) noexcept { return load_rows(&t.matrix[0][0]); }
};
template <>
struct rows_loader<float[3][4]> {
    static transform_rows load(const float (&t)[3][4]) noexcept { return load_rows(&t[0][0]); }
};
template <>
struct rows_loader<float[12]> {
    static transform_rows load(const float (&t)[12]) noexcept { return load_rows(t); }
};
template <>
struct rows_loader<std::array<float, 12>> {
    static transform_rows load(const std::array<float, 12>& t) noexcept { return load_rows(t.data()); }
};

// The rows of any transform_source: its rows_loader where it has one, else its adapter's convert().
template <transform_source T>
transform_rows rows_of(const T& t) noexcept(noexcept(to_transform(t))) {
    using U = std::remove_cvref_t<T>;
    if constexpr (requires(const U& u) { { rows_loader<U>::load(u) } -> std::same_as<transform_rows>; })
        return rows_loader<U>::load(t);
    else
        return load_rows(to_transform(t));
}

} // namespace rtas::detail

#endif // RTAS_DETAIL_TRANSFORM_ROWS_HPP
