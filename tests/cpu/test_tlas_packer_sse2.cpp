// The TLAS packer's per-object cases (packer_checks.hpp) on its SSE2 path: RTAS_DETAIL_NO_AVX2 leaves the AVX2
// rows out, so the plain pass runs on SSE2 even where the CPU has AVX2 (test_tlas_packer.cpp takes the AVX2 pass
// there, test_tlas_packer_portable.cpp the portable one).
#define RTAS_DETAIL_NO_AVX2 1
#include "cpu/packer_checks.hpp"

#if defined(RTAS_DETAIL_ROWS_AVX2)
#  error "RTAS_DETAIL_NO_AVX2 must leave the AVX2 rows out"
#endif

TEST_CASE("SSE2 path: selected on x86-64, AVX2 rows absent") {
#if defined(__x86_64__) || defined(_M_X64)
#  if !defined(RTAS_DETAIL_ROWS_SSE2)
#    error "x86-64 without the packer's SSE2 path"
#  endif
    static_assert(sizeof(rtas::detail::transform_rows) == 3 * 16);
    const rtas::transform3x4 t = test::translation(1, 2, 3);
    const rtas::detail::transform_rows r = rtas::detail::load_rows(t);
    float back[12];
    rtas::detail::store_rows(r, back);
    CHECK(std::memcmp(back, &t, sizeof t) == 0);
    CHECK(rtas::detail::rows_finite(r));
#else
    MESSAGE("not x86-64: this executable repeats the portable path");
    CHECK(true);
#endif
}
