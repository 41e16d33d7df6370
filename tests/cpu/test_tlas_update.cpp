// rtas::can_update: the TLAS update-or-rebuild rule, on the CPU.
#include <doctest/doctest.h>

#include <rtas/tlas_update.hpp>

using rtas::tlas_update_verdict;

namespace {
constexpr std::uint32_t updatable = rtas::tlas_allow_update_flag | 0x4u; // + PREFER_FAST_TRACE
rtas::tlas_previous_build previous_of(std::uint32_t count, std::uint64_t key, std::uint32_t chain = 0) {
    return {true, {count, key, updatable}, chain};
}
rtas::tlas_next_build next_of(std::uint32_t count, std::uint64_t key, std::uint32_t rebuild_every = 8) {
    return {{count, key, updatable}, rebuild_every, false};
}
} // namespace

TEST_CASE("the same count, order key and flags update") {
    CHECK(rtas::can_update(previous_of(10, 42), next_of(10, 42)));
    CHECK(rtas::update_verdict(previous_of(0, 0), next_of(0, 0)) == tlas_update_verdict::update);
}

TEST_CASE("no previous build, or a requested rebuild, builds") {
    CHECK(rtas::update_verdict(rtas::tlas_previous_build{}, next_of(0, 0)) == tlas_update_verdict::no_previous);
    auto now = next_of(10, 42);
    now.rebuild_requested = true;
    CHECK(rtas::update_verdict(previous_of(10, 42), now) == tlas_update_verdict::rebuild_requested);
}

TEST_CASE("a changed count or order key builds (VUID-03708: an update keeps the count)") {
    CHECK(rtas::update_verdict(previous_of(10, 42), next_of(11, 42)) == tlas_update_verdict::count_changed);
    CHECK(rtas::update_verdict(previous_of(10, 42), next_of(10, 43)) == tlas_update_verdict::order_changed);
}

TEST_CASE("flags without allow-update, or flags that differ, build") {
    auto now = next_of(10, 42);
    now.state.flags = 0x4u;
    auto prev = previous_of(10, 42);
    prev.state.flags = 0x4u;
    CHECK(rtas::update_verdict(prev, now) == tlas_update_verdict::not_updatable);
    now.state.flags = updatable;
    CHECK(rtas::update_verdict(prev, now) == tlas_update_verdict::not_updatable); // the source lacks it
    prev.state.flags = updatable | 0x2u;
    CHECK(rtas::update_verdict(prev, now) == tlas_update_verdict::not_updatable);
}

TEST_CASE("rebuild_every bounds the chain of updates; 0 never does") {
    rtas::tlas_previous_build prev = previous_of(5, 7);
    const auto now = next_of(5, 7, 3);
    int updates = 0;
    for (int frame = 0; frame < 3; ++frame) {
        const bool up = rtas::can_update(prev, now);
        updates += up;
        prev = rtas::after_build(prev, now, up);
    }
    CHECK(updates == 3);
    CHECK(prev.update_chain == 3);
    CHECK(rtas::update_verdict(prev, now) == tlas_update_verdict::chain_limit);
    prev = rtas::after_build(prev, now, false);
    CHECK(prev.update_chain == 0);
    CHECK(rtas::can_update(prev, now));
    CHECK(rtas::can_update(previous_of(5, 7, 1000), next_of(5, 7, 0)));
}

static_assert(rtas::can_update({true, {1, 2, rtas::tlas_allow_update_flag}, 0}, {{1, 2, rtas::tlas_allow_update_flag}, 0, false}),
              "can_update is usable in constant expressions");
