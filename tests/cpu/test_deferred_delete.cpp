// deferred_delete.hpp: never early, exactly once, every frame in flight, stateful deleters, flush, no allocation.
#include <doctest/doctest.h>

#include <map>
#include <new>
#include <type_traits>
#include <memory>
#include <vector>

#include "cpu/alloc_counter.hpp"
#include "rtas/deferred_delete.hpp"

namespace {
struct tracker {
    std::map<int, int> destroyed; // id -> times
    std::vector<int> order;
    std::uint64_t completed = 0;
    std::map<int, std::uint64_t> retired_at;
    bool early = false;
};
struct object {
    int id;
    std::unique_ptr<int> move_only = std::make_unique<int>(1);
};
struct deleter { // stateful, like a dispatch table pointer
    tracker* t;
    void operator()(object&& o) const {
        ++t->destroyed[o.id];
        t->order.push_back(o.id);
        if (t->retired_at[o.id] > t->completed) t->early = true;
    }
};
using ring = rtas::basic_deferred_delete<object, deleter>;
} // namespace

TEST_CASE("collect destroys exactly values <= completed, oldest first, each once") {
    tracker t;
    ring r({}, deleter{&t});
    for (int i = 0; i < 10; ++i) {
        t.retired_at[i] = std::uint64_t(i / 2);
        r.retire(object{i}, std::uint64_t(i / 2));
    }
    CHECK(r.collect(0) == 2);
    CHECK(r.collect(0) == 0);
    CHECK(t.order == std::vector<int>{0, 1});
    t.completed = 3;
    CHECK(r.collect(3) == 6);
    CHECK(r.size() == 2);
    CHECK(r.oldest_value() == 4);
    CHECK(r.flush() == 2);
    CHECK(r.empty());
    for (auto& [id, n] : t.destroyed) CHECK(n == 1);
    CHECK(t.destroyed.size() == 10);
}

TEST_CASE("three frames in flight: nothing is destroyed before the frame that used it completes") {
    tracker t;
    ring r({.initial_capacity = 2}, deleter{&t});
    constexpr std::uint64_t frames_in_flight = 3;
    int next = 0;
    for (std::uint64_t frame = 0; frame < 200; ++frame) {
        const std::uint64_t completed = frame >= frames_in_flight ? frame - frames_in_flight : 0;
        t.completed = completed;
        if (frame >= frames_in_flight) r.collect(completed);
        for (int k = 0; k < int(frame % 4); ++k) {
            t.retired_at[next] = frame;
            r.retire(object{next++}, frame);
        }
    }
    t.completed = ~0ull;
    r.flush();
    CHECK_FALSE(t.early);
    CHECK(int(t.destroyed.size()) == next);
    for (auto& [id, n] : t.destroyed) CHECK(n == 1);
}

TEST_CASE("a lower value than the newest pending one is raised (never early), growth keeps order") {
    tracker t;
    ring r({.initial_capacity = 1}, deleter{&t});
    t.retired_at = {{0, 5}, {1, 2}, {2, 6}};
    r.retire(object{0}, 5);
    r.retire(object{1}, 2); // raised to 5
    r.retire(object{2}, 6);
    CHECK(r.capacity() >= 3);
    t.completed = 2;
    CHECK(r.collect(2) == 0);
    t.completed = 5;
    CHECK(r.collect(5) == 2);
    CHECK(t.order == std::vector<int>{0, 1});
    CHECK_FALSE(t.early);
    t.completed = ~0ull; // shutdown: device idle
    r.flush();
    CHECK(t.destroyed[2] == 1);
}

TEST_CASE("destructor flushes; the deleter is reachable") {
    tracker t;
    {
        ring r({}, deleter{&t});
        CHECK(r.deleter().t == &t);
        r.retire(object{1}, 100);
        auto moved = std::move(r);
        CHECK(moved.size() == 1);
    }
    CHECK(t.destroyed[1] == 1);
}

TEST_CASE("default deleter invokes callables") {
    int calls = 0;
    {
        rtas::basic_deferred_delete<std::function<void()>> r;
        r.retire([&] { ++calls; }, 1);
        r.retire([&] { calls += 10; }, 2);
        r.collect(1);
        CHECK(calls == 1);
    }
    CHECK(calls == 11);
}

TEST_CASE("steady state is allocation-free") {
    struct plain { int v; };
    struct count_deleter { int* n; void operator()(plain&&) const { ++*n; } };
    int n = 0;
    rtas::basic_deferred_delete<plain, count_deleter> r({.initial_capacity = 16}, count_deleter{&n});
    const std::size_t before = test::allocations;
    for (std::uint64_t f = 0; f < 1000; ++f) {
        r.collect(f >= 2 ? f - 2 : 0);
        for (int k = 0; k < 4; ++k) r.retire(plain{k}, f);
    }
    CHECK(test::allocations == before);
    r.flush();
    CHECK(n == 4000);
}

TEST_CASE("move is allocation-free (so noexcept is true); the moved-from ring still takes retirements") {
    using ring = rtas::basic_deferred_delete<int, void (*)(int&&)>;
    static_assert(std::is_nothrow_move_constructible_v<ring>);
    static int destroyed = 0;
    ring r({.initial_capacity = 4}, [](int&&) { ++destroyed; });
    r.retire(1, 1);
    const std::size_t before = test::allocations;
    test::fail_in = 1; // any allocation in the move would fail (and, under noexcept, terminate)
    ring moved(std::move(r));
    const bool untouched = test::fail_in == 1;
    test::fail_in = 0;
    CHECK(untouched);
    CHECK(test::allocations == before);
    CHECK(moved.size() == 1);
    CHECK(r.empty());
    r.retire(2, 3); // grows from nothing
    CHECK(r.size() == 1);
    CHECK(r.collect(3) == 1);
    // A growth that fails leaves the ring as it was: bad_alloc propagates, nothing is lost.
    ring full({.initial_capacity = 1}, [](int&&) { ++destroyed; });
    full.retire(10, 1);
    test::fail_in = 1;
    bool threw = false;
    try {
        full.retire(11, 2);
    } catch (const std::bad_alloc&) {
        threw = true;
    }
    test::fail_in = 0;
    CHECK(threw);
    CHECK(full.size() == 1);
    CHECK(full.oldest_value() == 1);
    full.retire(11, 2);
    CHECK(full.flush() == 2);
    CHECK(moved.flush() == 1);
    CHECK(destroyed == 4);
}
