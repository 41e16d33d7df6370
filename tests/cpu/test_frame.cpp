// frame.hpp: a per-frame slot is handed out only once its last user completed, whatever the frame numbering;
// misuse is an errc with a message, never a silently shared slot.
#include <doctest/doctest.h>

#include <set>
#include <vector>

#include "rtas/frame.hpp"

namespace {
// Frames 1..n with `in_flight` frames in flight and frame values stepping by `step`; checks that no slot is ever
// written while its previous user is in flight, and returns the slot indices used.
std::vector<std::uint32_t> run(std::uint32_t slots, std::uint32_t in_flight, std::uint64_t step, int n) {
    rtas::frame_contract c(slots);
    std::vector<std::uint32_t> used;
    std::vector<std::uint64_t> values;
    for (int i = 1; i <= n; ++i) {
        const std::uint64_t frame = std::uint64_t(i) * step;
        const std::uint64_t completed = i > int(in_flight) ? values[std::size_t(i) - in_flight - 1] : 0;
        REQUIRE(c.begin(frame, completed));
        auto s = c.acquire();
        REQUIRE_MESSAGE(s.has_value(), (s ? "" : s.error().message));
        CHECK(s->frame == frame);
        CHECK(s->previous_complete);
        CHECK(s->previous <= completed); // the slot's last user is done
        // Same slot on a second call within the frame.
        auto again = c.acquire();
        REQUIRE(again);
        CHECK(again->index == s->index);
        CHECK(again->previous == s->previous);
        used.push_back(s->index);
        values.push_back(frame);
    }
    return used;
}
} // namespace

TEST_CASE("the usual loop: F slots in rotation, each reused only after its frame completed") {
    for (std::uint32_t f : {1u, 2u, 3u}) {
        const auto used = run(f, f, 1, 20);
        for (std::size_t i = f; i < used.size(); ++i) CHECK(used[i] == used[i - f]);
        CHECK(std::set<std::uint32_t>(used.begin(), used.end()).size() == f);
    }
}

TEST_CASE("timeline values stepping by 2 (or 3) still rotate over every slot, never one slot for all frames") {
    for (std::uint64_t step : {2u, 3u}) {
        const auto used = run(2, 2, step, 12);
        for (std::size_t i = 1; i < used.size(); ++i) CHECK(used[i] != used[i - 1]);
    }
}

TEST_CASE("more frames in flight than configured is errc::slot_in_use, with a message that says so") {
    rtas::frame_contract c(2);
    // Frames 1, 2, 3 in flight at once (completed stays 0): the third frame has no free slot.
    REQUIRE(c.begin(1, 0));
    REQUIRE(c.acquire());
    REQUIRE(c.begin(2, 0));
    REQUIRE(c.acquire());
    REQUIRE(c.begin(3, 0));
    auto s = c.acquire();
    REQUIRE_FALSE(s);
    CHECK(s.error().code == rtas::errc::slot_in_use);
    CHECK(s.error().message.find("frames_in_flight = 2") != std::string::npos);
    CHECK_FALSE(c.acquired());
    // Once frame 1 is known complete, frame 4 gets frame 1's slot.
    REQUIRE(c.begin(4, 1));
    auto t = c.acquire();
    REQUIRE(t);
    CHECK(t->previous == 1);
    CHECK(c.last_user(t->index) == 4);
}

TEST_CASE("frame numbering errors are errc::out_of_order and leave the contract as it was") {
    rtas::frame_contract c(2);
    CHECK(c.acquire().error().code == rtas::errc::out_of_order); // before any begin
    CHECK(c.begin(0, 0).error().code == rtas::errc::out_of_order);
    REQUIRE(c.begin(5, 2));
    CHECK(c.begin(5, 2).error().code == rtas::errc::out_of_order); // not after
    CHECK(c.begin(4, 2).error().code == rtas::errc::out_of_order);
    CHECK(c.begin(7, 7).error().code == rtas::errc::out_of_order); // completed >= frame
    CHECK(c.begin(7, 1).error().code == rtas::errc::out_of_order); // completed went backwards
    CHECK(c.frame() == 5);
    CHECK(c.completed() == 2);
    CHECK_FALSE(c.in_frame()); // a failed begin leaves no frame current
    CHECK(c.acquire().error().code == rtas::errc::out_of_order);
    REQUIRE(c.begin(6, 2));
    CHECK(c.acquire());
}

TEST_CASE("abandon gives the slot back to its previous user and ends the frame") {
    rtas::frame_contract c(2);
    REQUIRE(c.begin(1, 0));
    auto a = c.acquire();
    REQUIRE(a);
    c.abandon();
    CHECK(c.last_user(a->index) == 0);
    CHECK_FALSE(c.in_frame());
    CHECK(c.acquire().error().code == rtas::errc::out_of_order);
    // The abandoned frame held nothing: frames 2 and 3 can still be in flight together with F = 2.
    REQUIRE(c.begin(2, 0));
    REQUIRE(c.acquire());
    REQUIRE(c.begin(3, 0));
    REQUIRE(c.acquire());
}

TEST_CASE("a failed begin ends the frame but leaves it abandonable: abandon still gives its slot back") {
    rtas::frame_contract c(2);
    CHECK_FALSE(c.abandonable()); // before any begin
    REQUIRE(c.begin(1, 0));
    auto a = c.acquire();
    REQUIRE(a);
    CHECK(c.abandonable());
    CHECK(c.begin(1, 0).error().code == rtas::errc::out_of_order); // the engine repeats the frame number
    CHECK_FALSE(c.in_frame());
    CHECK(c.abandonable()); // frame 1's recording can still be undone
    CHECK(c.last_user(a->index) == 1);
    c.abandon();
    CHECK(c.last_user(a->index) == 0); // back to its previous user
    CHECK_FALSE(c.abandonable());
    REQUIRE(c.begin(2, 0));
    CHECK(c.abandonable());
}

TEST_CASE("unchecked_slot: the legacy frame % F mapping, its previous user not known complete") {
    constexpr auto s = rtas::unchecked_slot(7, 3);
    static_assert(s.index == 1 && s.previous == 4 && !s.previous_complete);
    CHECK(rtas::unchecked_slot(1, 0).index == 0);
}
