#ifndef RTAS_DETAIL_TRANSFORM_ROWS_HPP
#define RTAS_DETAIL_TRANSFORM_ROWS_HPP

// Internal: a transform's three rows as one value the packer checks and stores without a round trip through
// memory. On x86-64 (SSE2) the rows are three __m128 registers, finiteness is one mask test over the 12 floats
// and a store is three 16-byte writes; elsewhere the rows are a transform3x4 and the checks are scalar. With GCC
// or Clang on x86 there is also an AVX2 form (two __m256 registers, the record written as two 32-byte stores),
// compiled through target attributes and chosen at run time by the packer's plain pass (avx2_rows_supported()).
// Either way the bits are exactly those of transform_adapter<T>::convert. finite() is the scalar rule every form
// answers; all_finite is the SSE2 test over a span of transforms (the instance set's whole-frame check). Not part
// of the public API.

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

// The AVX2 rows: GCC or Clang on x86 (function target attributes and __builtin_cpu_supports); MSVC keeps SSE2.
// RTAS_DETAIL_NO_AVX2 (tests only) leaves them out, so the packer's plain pass runs on SSE2 everywhere.
#if defined(RTAS_DETAIL_ROWS_SSE2) && (defined(__GNUC__) || defined(__clang__)) &&                                  \
    (defined(__x86_64__) || defined(__i386__)) && !defined(RTAS_DETAIL_NO_AVX2)
#  include <immintrin.h>
#  define RTAS_DETAIL_ROWS_AVX2 1
#  define RTAS_DETAIL_TARGET_AVX2 [[gnu::target("avx2")]]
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

// row_major_floats<T>::data(const T&) -> const float*: the 12 floats of a T laid out as row-major 3x4 (the rows
// load straight into registers). Given for the row-major types of transform.hpp.
template <class T>
struct row_major_floats {};
template <>
struct row_major_floats<transform3x4> {
    static const float* data(const transform3x4& t) noexcept { return &t.m[0][0]; }
};
template <>
struct row_major_floats<VkTransformMatrixKHR> {
    static const float* data(const VkTransformMatrixKHR& t) noexcept { return &t.matrix[0][0]; }
};
template <>
struct row_major_floats<float[3][4]> {
    static const float* data(const float (&t)[3][4]) noexcept { return &t[0][0]; }
};
template <>
struct row_major_floats<float[12]> {
    static const float* data(const float (&t)[12]) noexcept { return t; }
};
template <>
struct row_major_floats<std::array<float, 12>> {
    static const float* data(const std::array<float, 12>& t) noexcept { return t.data(); }
};
template <class T>
concept row_major_transform = requires(const T& t) {
    { row_major_floats<T>::data(t) } -> std::same_as<const float*>;
};

// rows_loader<T>::load(const T&) -> transform_rows, for a T whose layout lets the rows be transposed straight into
// registers; its result must equal load_rows(transform_adapter<T>::convert(t)) bit for bit. rtas/glm.hpp gives it
// for glm::mat4. Row-major types load directly; other types go through convert().
template <class T>
struct rows_loader {};

// The rows of any transform_source: loaded directly, through its rows_loader, or from its adapter's convert().
template <transform_source T>
transform_rows rows_of(const T& t) noexcept(noexcept(to_transform(t))) {
    using U = std::remove_cvref_t<T>;
    if constexpr (row_major_transform<U>)
        return load_rows(row_major_floats<U>::data(t));
    else if constexpr (requires(const U& u) { { rows_loader<U>::load(u) } -> std::same_as<transform_rows>; })
        return rows_loader<U>::load(t);
    else
        return load_rows(to_transform(t));
}

// The packer's row operations as one policy (its plain pass is written once over a policy): rows of a
// transform_source, their finiteness, and the whole 64-byte record written at dst (the rows, then `fields` and
// `address` as one 16-byte store). stream() writes the same bytes with non-temporal stores where the form has
// them (dst 64-byte aligned: the record is one whole cache line, sent to memory without being read into the cache
// first), and stream_fence() orders those stores before any later store (an sfence; call it after the last
// stream()). default_rows is the SSE2 or the portable form (whose stream() is store()).
struct default_rows {
    using type = transform_rows;
    template <transform_source T>
    static type load(const T& t) noexcept(noexcept(to_transform(t))) {
        return rows_of(t);
    }
    static bool finite(const type& t) noexcept { return rows_finite(t); }
    static void store(void* dst, const type& t, std::uint64_t fields, std::uint64_t address) noexcept {
        unsigned char* base = static_cast<unsigned char*>(dst);
        store_rows(t, reinterpret_cast<float*>(base));
#if defined(RTAS_DETAIL_ROWS_SSE2)
        _mm_storeu_si128(reinterpret_cast<__m128i*>(base + 48),
                         _mm_set_epi64x(static_cast<long long>(address), static_cast<long long>(fields)));
#else
        const std::uint64_t both[2] = {fields, address};
        std::memcpy(base + 48, both, sizeof both);
#endif
    }
    static void stream(void* dst, const type& t, std::uint64_t fields, std::uint64_t address) noexcept {
#if defined(RTAS_DETAIL_ROWS_SSE2)
        float* p = static_cast<float*>(dst);
        _mm_stream_ps(p, t.r[0]);
        _mm_stream_ps(p + 4, t.r[1]);
        _mm_stream_ps(p + 8, t.r[2]);
        _mm_stream_si128(reinterpret_cast<__m128i*>(p + 12),
                         _mm_set_epi64x(static_cast<long long>(address), static_cast<long long>(fields)));
#else
        store(dst, t, fields, address);
#endif
    }
    static void stream_fence() noexcept {
#if defined(RTAS_DETAIL_ROWS_SSE2)
        _mm_sfence();
#endif
    }
};

#if defined(RTAS_DETAIL_ROWS_AVX2)
// Rows 0 and 1 in r01 (lanes 0-3 row 0, 4-7 row 1), row 2 in the low half of r23; r23's high half is unspecified
// (never tested, never stored: the record's last 16 bytes replace it).
struct transform_rows_avx2 {
    __m256 r01;
    __m256 r23;
};

// rows_loader_avx2<T>::load(const T&) -> transform_rows_avx2, the AVX2 form of rows_loader (rtas/glm.hpp gives it
// for glm::mat4); same bits as convert().
template <class T>
struct rows_loader_avx2 {};

// Whether this CPU (and the OS, which must save the YMM state) runs AVX2; asked once per process.
inline bool avx2_rows_supported() noexcept {
#  if defined(__AVX2__)
    return true;
#  else
    static const bool supported = [] {
        __builtin_cpu_init();
        return __builtin_cpu_supports("avx2") != 0;
    }();
    return supported;
#  endif
}

// The policy of default_rows in AVX2; every function is compiled for AVX2, so callers must be too (and may run
// only where avx2_rows_supported()).
struct avx2_rows {
    using type = transform_rows_avx2;
    template <transform_source T>
    RTAS_DETAIL_TARGET_AVX2 static type load(const T& t) noexcept(noexcept(to_transform(t))) {
        using U = std::remove_cvref_t<T>;
        if constexpr (row_major_transform<U>) {
            return from_floats(row_major_floats<U>::data(t));
        } else if constexpr (requires(const U& u) {
                                 { rows_loader_avx2<U>::load(u) } -> std::same_as<transform_rows_avx2>;
                             }) {
            return rows_loader_avx2<U>::load(t);
        } else {
            const transform3x4 c = to_transform(t);
            return from_floats(&c.m[0][0]);
        }
    }
    // As rows_finite: a magnitude of at least 0x7f800000 is not finite. The 12 magnitudes (r23's high half masked
    // to zero) folded by a 32-bit max and compared once.
    RTAS_DETAIL_TARGET_AVX2 static bool finite(const type& t) noexcept {
        const __m256i magnitude = _mm256_set1_epi32(0x7fffffff);
        const __m256i low_magnitude = _mm256_setr_epi32(0x7fffffff, 0x7fffffff, 0x7fffffff, 0x7fffffff, 0, 0, 0, 0);
        const __m256i m = _mm256_max_epi32(_mm256_and_si256(_mm256_castps_si256(t.r01), magnitude),
                                           _mm256_and_si256(_mm256_castps_si256(t.r23), low_magnitude));
        const __m256i bad = _mm256_cmpgt_epi32(m, _mm256_set1_epi32(0x7f7fffff));
        return _mm256_testz_si256(bad, bad) != 0;
    }
    RTAS_DETAIL_TARGET_AVX2 static void store(void* dst, const type& t, std::uint64_t fields,
                                              std::uint64_t address) noexcept {
        _mm256_storeu_ps(static_cast<float*>(dst), t.r01);
        _mm256_storeu_ps(static_cast<float*>(dst) + 8, second_half(t, fields, address));
    }
    RTAS_DETAIL_TARGET_AVX2 static void stream(void* dst, const type& t, std::uint64_t fields,
                                               std::uint64_t address) noexcept {
        _mm256_stream_ps(static_cast<float*>(dst), t.r01);
        _mm256_stream_ps(static_cast<float*>(dst) + 8, second_half(t, fields, address));
    }
    static void stream_fence() noexcept { _mm_sfence(); }

private:
    // The record's second 32 bytes: row 2, then the fields word and the BLAS address.
    RTAS_DETAIL_TARGET_AVX2 static __m256 second_half(const type& t, std::uint64_t fields, std::uint64_t address) noexcept {
        const __m128i tail = _mm_set_epi64x(static_cast<long long>(address), static_cast<long long>(fields));
        return _mm256_insertf128_ps(t.r23, _mm_castsi128_ps(tail), 1);
    }
    RTAS_DETAIL_TARGET_AVX2 static type from_floats(const float* p) noexcept {
        return {_mm256_loadu_ps(p), _mm256_castps128_ps256(_mm_loadu_ps(p + 8))};
    }
};
#endif

} // namespace rtas::detail

#endif // RTAS_DETAIL_TRANSFORM_ROWS_HPP
