// The TLAS packer's per-object cases (packer_checks.hpp) on its portable path: RTAS_DETAIL_NO_SSE2 turns the
// SSE2 row loads, finiteness mask and stores off, as on a target without SSE2.
#define RTAS_DETAIL_NO_SSE2 1
#include "cpu/packer_checks.hpp"
#include "rtas/aabb.hpp"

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

TEST_CASE("portable path: the order key's multiply-fold from 32-bit pieces equals the 128-bit product's") {
    static_assert(rtas::detail::fold64_pieces(~0ull, ~0ull) == rtas::detail::fold64(~0ull, ~0ull));
    std::uint64_t st = 1;
    auto next = [&] { st = st * 6364136223846793005ull + 1442695040888963407ull; return st; };
    std::size_t mismatches = 0;
    for (int i = 0; i < 100000; ++i) {
        const std::uint64_t a = i % 3 == 0 ? ~0ull : next(), b = i % 5 == 0 ? ~0ull - std::uint64_t(i & 7) : next();
        mismatches += rtas::detail::fold64_pieces(a, b) != rtas::detail::fold64(a, b);
    }
    CHECK(mismatches == 0);
    CHECK(rtas::detail::fold64(1ull << 63, 2) == 1); // the carry into the high half
}

TEST_CASE("portable path: all_finite is finite() over the span") {
    std::vector<rtas::transform3x4> ts(9, test::translation(1, 2, 3));
    ts[4].m[1][1] = std::numeric_limits<float>::max();
    CHECK(rtas::detail::all_finite(ts));
    CHECK(rtas::detail::all_finite(std::span<const rtas::transform3x4>{}));
    for (const float bad : {std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
                            std::numeric_limits<float>::quiet_NaN()})
        for (std::size_t i = 0; i < ts.size(); ++i)
            for (int j = 0; j < 12; ++j) {
                std::vector<rtas::transform3x4> b(ts);
                b[i].m[j / 4][j % 4] = bad;
                CHECK_FALSE(rtas::detail::all_finite(b));
                CHECK_FALSE(rtas::detail::rows_finite(rtas::detail::load_rows(b[i])));
            }
}

TEST_CASE("portable path: growth_at is the scalar box growth") {
    const rtas::detail::centred_box unit{{0, 0, 0}, {1, 1, 1}};
    CHECK(rtas::detail::growth_at(test::translation(0, 0, 0), unit, unit) == 0.0f);
    // Moved by 0.5 along x and 0.25 along z: the built box must grow by 0.5 + 0.25.
    CHECK(rtas::detail::growth_at(test::translation(0.5f, 0, 0.25f), unit, unit) == 0.75f);
    const rtas::detail::centred_box local{{1, -2, 0.5f}, {0.5f, 2, 1}}, built{{0, 0, 0}, {3, 3, 3}};
    const rtas::transform3x4 t = test::translation(4, 1, -2);
    CHECK(rtas::detail::growth_at(t, local, built) ==
          rtas::detail::box_growth(built, rtas::detail::transform_box(t, local)));
}
