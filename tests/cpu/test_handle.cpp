// handle.hpp: generational handles' liveness, their 64-bit form, and advance_generation, the one rule by which the
// BLAS cache's entry table and the retained instance set free a slot: a slot whose generations are used up is
// retired, so that a generation never wraps round to one an old handle carries (no loop of 2^32 frees needed: the
// rule is tested at its edge directly).
#include <doctest/doctest.h>

#include <cstdint>
#include <vector>

#include "rtas/handle.hpp"

namespace {
struct slot {
    std::uint32_t generation = 0;
    bool live = false;
};
} // namespace

TEST_CASE("advance_generation: every free moves the generation on, and the last one retires the slot") {
    std::uint32_t g = 0;
    CHECK(rtas::detail::advance_generation(g));
    CHECK(g == 1u);
    g = 0xFFFFFFFEu;
    CHECK(rtas::detail::advance_generation(g)); // the last generation is still given out
    CHECK(g == 0xFFFFFFFFu);
    CHECK_FALSE(rtas::detail::advance_generation(g)); // no value left: retire, never wrap to 0
    CHECK(g == 0xFFFFFFFFu);
    CHECK_FALSE(rtas::detail::advance_generation(g)); // and it stays so
    CHECK(g == 0xFFFFFFFFu);
    static_assert([] {
        std::uint32_t x = 0xFFFFFFFFu;
        return !rtas::detail::advance_generation(x) && x == 0xFFFFFFFFu;
    }(), "advance_generation is usable in constant expressions");
}

TEST_CASE("a table freeing by advance_generation never lets a stale handle name a later occupant") {
    // A one-slot table at the edge of its generations, freed and refilled as the instance set and the BLAS cache do:
    // the handles of the last occupant stay stale, and the slot is not offered again.
    std::vector<slot> slots(1);
    std::vector<std::uint32_t> free_list;
    slots[0] = {0xFFFFFFFEu, true};
    const rtas::instance_handle second_last{0, 0xFFFFFFFEu};
    CHECK(rtas::detail::names_live_slot(slots, second_last));
    auto release = [&](std::uint32_t i) {
        slots[i].live = false;
        if (rtas::detail::advance_generation(slots[i].generation)) free_list.push_back(i);
    };
    release(0);
    CHECK_FALSE(rtas::detail::names_live_slot(slots, second_last));
    REQUIRE(free_list.size() == 1u); // reused once more, with the last generation
    free_list.pop_back();
    slots[0].live = true;
    const rtas::instance_handle last{0, slots[0].generation};
    CHECK(last.generation == 0xFFFFFFFFu);
    CHECK(rtas::detail::names_live_slot(slots, last));
    release(0);
    CHECK(free_list.empty()); // retired
    CHECK_FALSE(rtas::detail::names_live_slot(slots, last));
    CHECK_FALSE(rtas::detail::names_live_slot(slots, second_last));
    CHECK_FALSE(rtas::detail::names_live_slot(slots, rtas::instance_handle{0, 0})); // what a wrap would revive
    CHECK(rtas::detail::handle_bits(last) == 0xFFFFFFFF00000000ull);
}
