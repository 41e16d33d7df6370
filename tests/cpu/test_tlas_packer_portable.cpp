// The TLAS packer's per-object cases (packer_checks.hpp) on its portable path: RTAS_DETAIL_NO_SSE2 turns the
// SSE2 row loads, finiteness mask and stores off, as on a target without SSE2.
#define RTAS_DETAIL_NO_SSE2 1
#include "cpu/packer_checks.hpp"

#if defined(RTAS_DETAIL_ROWS_SSE2)
#  error "RTAS_DETAIL_NO_SSE2 must select the portable path"
#endif

TEST_CASE("portable path: rows are a plain transform3x4") {
    static_assert(sizeof(rtas::detail::transform_rows) == sizeof(rtas::transform3x4));
    const rtas::transform3x4 t = test::translation(1, 2, 3);
    const rtas::detail::transform_rows r = rtas::detail::load_rows(t);
    CHECK(std::memcmp(&r, &t, sizeof t) == 0);
    CHECK(rtas::detail::rows_finite(r));
}
