// build_queue.hpp: dedup, cancel, priority + aging, budgets, progress, retries, liveness, no steady-state allocation.
#include <doctest/doctest.h>

#include <set>
#include <vector>

#include "cpu/alloc_counter.hpp"
#include "rtas/build_queue.hpp"

namespace {
rtas::build_job job(std::uint32_t index, std::uint64_t tris = 10, std::uint32_t prio = 0, std::uint32_t gen = 0) {
    return {.handle = {index, gen}, .triangles = tris, .bytes = tris * 100, .priority = prio};
}
std::vector<std::uint32_t> indices(std::span<const rtas::build_job> s) {
    std::vector<std::uint32_t> v;
    for (const auto& j : s) v.push_back(j.handle.index);
    return v;
}
} // namespace

TEST_CASE("dedup, cancel and FIFO among equal priorities") {
    rtas::build_queue q;
    CHECK(q.push(job(1), 0) == rtas::push_result::queued);
    CHECK(q.push(job(2), 0) == rtas::push_result::queued);
    CHECK(q.push(job(1), 0) == rtas::push_result::duplicate);
    CHECK(q.push(job(3), 0) == rtas::push_result::queued);
    CHECK(q.size() == 3);
    CHECK(q.cancel({2, 0}));
    CHECK_FALSE(q.cancel({2, 0}));
    CHECK_FALSE(q.cancel({3, 1})); // other generation
    CHECK(indices(q.next_slice({}, 0)) == std::vector<std::uint32_t>{1, 3});
    CHECK(q.empty());
}

TEST_CASE("a newer generation replaces the old job; is_live drops removed entries") {
    rtas::build_queue q;
    q.push(job(4, 10, 0, 0), 0);
    CHECK(q.push(job(4, 20, 0, 1), 0) == rtas::push_result::replaced);
    CHECK(q.size() == 1);
    CHECK_FALSE(q.contains({4, 0}));
    CHECK(q.contains({4, 1}));
    q.push(job(5), 0);
    auto s = q.next_slice({}, 0, [](rtas::blas_handle h) { return h.index != 5; });
    REQUIRE(s.size() == 1);
    CHECK(s[0].handle == rtas::blas_handle{4, 1});
    CHECK(s[0].triangles == 20);
    CHECK(q.stats().dropped == 1);
}

TEST_CASE("priority first; duplicate push raises priority") {
    rtas::build_queue q({.aging_per_frame = 0});
    q.push(job(1, 1, 1), 0);
    q.push(job(2, 1, 5), 0);
    q.push(job(3, 1, 3), 0);
    q.push(job(1, 1, 9), 0); // raise
    CHECK(indices(q.next_slice({}, 0)) == std::vector<std::uint32_t>{1, 2, 3});
}

TEST_CASE("aging: a low-priority job is not starved by a stream of high-priority jobs") {
    rtas::build_queue q({.aging_per_frame = 1});
    q.push(job(0, 1, 0), 0);
    std::uint64_t built_at = 0;
    for (std::uint64_t f = 1; f < 100 && !built_at; ++f) {
        q.push(job(std::uint32_t(f), 1, 10), f); // a new urgent job every frame
        for (const auto& j : q.next_slice({.max_builds = 1}, f))
            if (j.handle.index == 0) built_at = f;
    }
    CHECK(built_at != 0);
    CHECK(built_at <= 12);
    // Without aging it starves.
    rtas::build_queue strict({.aging_per_frame = 0});
    strict.push(job(0, 1, 0), 0);
    bool built = false;
    for (std::uint64_t f = 1; f < 100; ++f) {
        strict.push(job(std::uint32_t(f), 1, 10), f);
        for (const auto& j : strict.next_slice({.max_builds = 1}, f)) built |= j.handle.index == 0;
    }
    CHECK_FALSE(built);
}

TEST_CASE("aging stays exact for big frame numbers (timeline values) and saturates instead of overflowing") {
    rtas::build_queue q({.aging_per_frame = 1u << 31});
    const std::uint64_t f = 1ull << 32; // aging * f is 2^63: past int64
    q.push(job(1, 1, 0), f);
    q.push(job(2, 1, 10), f + 1); // one frame younger: 2^31 behind, 10 ahead
    CHECK(indices(q.next_slice({.max_builds = 1}, f + 1)) == std::vector<std::uint32_t>{1});
    CHECK(indices(q.next_slice({.max_builds = 1}, f + 1)) == std::vector<std::uint32_t>{2});
    const rtas::build_queue fast({.aging_per_frame = ~0u});
    rtas::build_job old = job(3, 1, 7);
    old.enqueued_frame = 0;
    CHECK(fast.effective_priority(old, 2) == 7 + 2 * std::int64_t(~0u));
    CHECK(fast.effective_priority(old, 1ull << 62) == 7 + (std::int64_t(1) << 62)); // saturated, not wrapped
}

TEST_CASE("budget: builds, triangles and bytes each limit the slice; 0 is unlimited") {
    rtas::build_queue q;
    for (std::uint32_t i = 0; i < 10; ++i) q.push(job(i, 100), 0);
    CHECK(q.next_slice({.max_builds = 3}, 0).size() == 3);
    CHECK(q.next_slice({.max_triangles = 250}, 0).size() == 2);
    CHECK(q.next_slice({.max_bytes = 30000}, 0).size() == 3);
    CHECK(q.next_slice({.max_builds = 5, .max_triangles = 1000, .max_bytes = 15000}, 0).size() == 1);
    CHECK(q.next_slice({}, 0).size() == 1);
    CHECK(q.empty());
    CHECK(q.next_slice({.max_builds = 1}, 0).empty());
}

TEST_CASE("progress: a job larger than the budget goes alone; the slice stops at the first misfit") {
    rtas::build_queue q;
    q.push(job(1, 10), 0);
    q.push(job(2, 1'000'000), 0);
    q.push(job(3, 10), 0);
    const rtas::build_budget b{.max_triangles = 100};
    CHECK(indices(q.next_slice(b, 0)) == std::vector<std::uint32_t>{1}); // 2 does not fit, no skipping to 3
    CHECK(indices(q.next_slice(b, 1)) == std::vector<std::uint32_t>{2}); // alone
    CHECK(indices(q.next_slice(b, 2)) == std::vector<std::uint32_t>{3});
}

TEST_CASE("a huge estimate never wraps the slice's sums into fitting") {
    rtas::build_queue q;
    const std::uint64_t huge = ~std::uint64_t(0) - 5; // 10 + huge wraps to 4
    q.push({.handle = {1, 0}, .triangles = 10, .bytes = 10}, 0);
    q.push({.handle = {2, 0}, .triangles = huge, .bytes = 1}, 0);
    q.push({.handle = {3, 0}, .triangles = 1, .bytes = huge}, 0);
    CHECK(indices(q.next_slice({.max_triangles = 100}, 0)) == std::vector<std::uint32_t>{1}); // 2 does not fit
    CHECK(indices(q.next_slice({.max_triangles = 100, .max_bytes = 100}, 1)) == std::vector<std::uint32_t>{2});
    q.push({.handle = {4, 0}, .triangles = 10, .bytes = 10}, 2);
    q.push({.handle = {5, 0}, .triangles = 1, .bytes = huge}, 2);
    CHECK(indices(q.next_slice({.max_bytes = 100}, 2)) == std::vector<std::uint32_t>{3}); // alone, as the first
    CHECK(indices(q.next_slice({.max_bytes = 100}, 3)) == std::vector<std::uint32_t>{4}); // 5 does not fit after 4
    CHECK(indices(q.next_slice({.max_bytes = 100}, 4)) == std::vector<std::uint32_t>{5});
}

TEST_CASE("failures are re-queued up to max_attempts, keeping their age, then given up") {
    rtas::build_queue q({.max_attempts = 3});
    q.push(job(1), 0);
    q.push(job(2), 5);
    auto s = q.next_slice({.max_builds = 1}, 5);
    REQUIRE(s.size() == 1);
    rtas::build_job j = s[0];
    CHECK(j.handle.index == 1);
    CHECK(q.report_failure(j, 6) == rtas::failure_result::requeued);
    s = q.next_slice({.max_builds = 1}, 6);
    REQUIRE(s.size() == 1);
    CHECK(s[0].handle.index == 1); // kept its age (enqueued at 0): still ahead of job 2
    CHECK(s[0].attempts == 1);
    j = s[0];
    CHECK(q.report_failure(j, 7) == rtas::failure_result::requeued);
    j = q.next_slice({.max_builds = 1}, 7)[0];
    CHECK(j.attempts == 2);
    CHECK(q.report_failure(j, 8) == rtas::failure_result::gave_up);
    CHECK(q.stats().gave_up == 1);
    CHECK(indices(q.next_slice({}, 8)) == std::vector<std::uint32_t>{2});
}

TEST_CASE("a late failure of a job whose entry was re-requested meanwhile leaves the newer job alone") {
    for (rtas::failure_kind kind : {rtas::failure_kind::other, rtas::failure_kind::transient}) {
        rtas::build_queue q;
        q.push(job(7, 10, 0, 0), 0);
        const rtas::build_job old = q.next_slice({}, 0)[0];
        CHECK(q.push(job(7, 20, 0, 1), 1) == rtas::push_result::queued); // removed and requested again
        CHECK(q.report_failure(old, 1, kind) == rtas::failure_result::gave_up);
        CHECK(q.stats().dropped == 1);
        CHECK(q.contains({7, 1}));
        CHECK_FALSE(q.contains({7, 0}));
        CHECK(q.size() == 1);
        CHECK(q.waiting_count() == 0);
        const auto s = q.next_slice({}, 2);
        REQUIRE(s.size() == 1);
        CHECK(s[0].handle.generation == 1);
        CHECK(s[0].triangles == 20);
        CHECK(q.empty());
    }
}

TEST_CASE("random: the heap returns exactly the live jobs in effective-priority order") {
    rtas::build_queue q({.aging_per_frame = 2});
    std::uint64_t state = 12345;
    auto rnd = [&] { state = state * 6364136223846793005ull + 1442695040888963407ull; return std::uint32_t(state >> 33); };
    std::set<std::uint32_t> live;
    for (std::uint64_t f = 0; f < 300; ++f) {
        for (int k = 0; k < 8; ++k) {
            const std::uint32_t i = rnd() % 200;
            q.push(job(i, 1, rnd() % 50), f);
            live.insert(i);
        }
        if (rnd() % 2) {
            const std::uint32_t i = rnd() % 200;
            CHECK(q.cancel({i, 0}) == (live.erase(i) == 1));
        }
        auto s = q.next_slice({.max_builds = 6}, f);
        for (std::size_t k = 0; k < s.size(); ++k) {
            CHECK(live.erase(s[k].handle.index) == 1);
            if (k) CHECK(q.effective_priority(s[k - 1], f) >= q.effective_priority(s[k], f));
        }
        CHECK(q.size() == live.size());
    }
}

TEST_CASE("steady state is allocation-free") {
    rtas::build_queue q({.initial_capacity = 64});
    for (std::uint32_t i = 0; i < 64; ++i) q.push(job(i), 0);
    (void)q.next_slice({}, 0);
    const std::size_t before = test::allocations;
    for (std::uint64_t f = 1; f < 100; ++f) {
        for (std::uint32_t i = 0; i < 32; ++i) q.push(job(i, 5, std::uint32_t(f % 7)), f);
        (void)q.next_slice({.max_builds = 8}, f);
        (void)q.cancel({3, 0});
    }
    CHECK(test::allocations == before);
}

TEST_CASE("failure kinds: out of memory is transient, bad input and a lost device give up, driver errors retry") {
    CHECK(rtas::failure_kind_of(rtas::errc::out_of_device_memory) == rtas::failure_kind::transient);
    CHECK(rtas::failure_kind_of(rtas::errc::out_of_host_memory) == rtas::failure_kind::transient);
    CHECK(rtas::failure_kind_of(rtas::errc::invalid_argument) == rtas::failure_kind::input);
    CHECK(rtas::failure_kind_of(rtas::errc::capacity_exceeded) == rtas::failure_kind::input);
    CHECK(rtas::failure_kind_of(rtas::errc::out_of_range) == rtas::failure_kind::input);
    CHECK(rtas::failure_kind_of(rtas::errc::update_not_allowed) == rtas::failure_kind::input);
    CHECK(rtas::failure_kind_of(rtas::errc::vulkan_error) == rtas::failure_kind::other);
    CHECK(rtas::failure_kind_of(rtas::errc::device_lost) == rtas::failure_kind::fatal);

    rtas::build_queue q({.max_attempts = 3});
    q.push(job(1), 0);
    const rtas::build_job j = q.next_slice({}, 0)[0];
    CHECK(q.report_failure(j, 0, rtas::failure_kind::input) == rtas::failure_result::gave_up);
    CHECK(q.empty());
    CHECK(q.stats().gave_up == 1);
    q.push(job(2), 1);
    const rtas::build_job k = q.next_slice({}, 1)[0];
    CHECK(q.report_failure(k, 1, rtas::failure_kind::fatal) == rtas::failure_result::gave_up); // no attempt left to use
    CHECK(q.empty());
    CHECK(q.stats().gave_up == 2);
}

TEST_CASE("transient failures back off exponentially with a cap and use no attempt") {
    rtas::build_queue q({.max_attempts = 1, .backoff_frames = 2, .max_backoff_frames = 8, .max_transient_failures = 0});
    CHECK(q.backoff(1) == 2);
    CHECK(q.backoff(2) == 4);
    CHECK(q.backoff(3) == 8);
    CHECK(q.backoff(4) == 8);
    CHECK(q.backoff(60) == 8);
    q.push(job(1), 0);
    std::uint64_t frame = 0;
    std::vector<std::uint64_t> tried;
    // 30 transient failures in a row: with max_attempts 1 a single counted failure would give up.
    while (tried.size() < 30 && frame < 1000) {
        auto s = q.next_slice({}, frame);
        if (!s.empty()) {
            REQUIRE(s.size() == 1);
            CHECK(s[0].attempts == 0);
            CHECK(s[0].enqueued_frame == 0); // keeps its age
            tried.push_back(frame);
            const rtas::build_job j = s[0];
            CHECK(q.report_failure(j, frame, rtas::failure_kind::transient) == rtas::failure_result::backed_off);
            CHECK(q.backing_off(j.handle));
            CHECK(q.contains(j.handle));
            CHECK(q.size() == 1);
            CHECK_FALSE(q.empty());
        }
        ++frame;
    }
    REQUIRE(tried.size() == 30);
    CHECK(tried[1] - tried[0] == 2);
    CHECK(tried[2] - tried[1] == 4);
    CHECK(tried[3] - tried[2] == 8);
    CHECK(tried[29] - tried[28] == 8);
    CHECK(q.stats().gave_up == 0);
    CHECK(q.stats().backed_off == 30);
    // Then it builds: a counted failure now gives up (max_attempts 1), proving attempts were never used.
    auto s = q.next_slice({}, frame + 8);
    REQUIRE(s.size() == 1);
    CHECK(q.report_failure(s[0], frame + 8) == rtas::failure_result::gave_up);
}

TEST_CASE("with the defaults, out of memory for 1,000 frames never fails a job for good; it builds once memory returns") {
    rtas::build_queue q; // default create info
    q.push(job(1), 0);
    q.push(job(2), 0);
    std::uint64_t frame = 0;
    int failures = 0;
    for (; frame < 1000; ++frame) {
        const auto s = q.next_slice({}, frame);
        const std::vector<rtas::build_job> slice(s.begin(), s.end());
        for (const rtas::build_job& j : slice) {
            CHECK(q.report_failure(j, frame, rtas::failure_kind::transient) == rtas::failure_result::backed_off);
            ++failures;
        }
    }
    CHECK(failures > 40); // retried all along, every max_backoff_frames at the slowest
    CHECK(q.stats().gave_up == 0);
    CHECK(q.size() == 2);
    // Memory is back: both are handed out (and built) within the longest backoff.
    std::size_t built = 0;
    for (std::uint64_t f = frame; f <= frame + rtas::build_queue_create_info{}.max_backoff_frames && built < 2; ++f)
        built += q.next_slice({}, f).size();
    CHECK(built == 2);
    CHECK(q.empty());
}

TEST_CASE("backoff 0 retries at the next slice; max_backoff_frames 0 keeps the wait constant") {
    rtas::build_queue now({.backoff_frames = 0});
    now.push(job(1), 0);
    rtas::build_job j = now.next_slice({}, 0)[0];
    CHECK(now.report_failure(j, 0, rtas::failure_kind::transient) == rtas::failure_result::backed_off);
    CHECK_FALSE(now.backing_off(j.handle));
    CHECK(now.next_slice({}, 1).size() == 1);

    rtas::build_queue flat({.backoff_frames = 3, .max_backoff_frames = 0});
    CHECK(flat.backoff(1) == 3);
    CHECK(flat.backoff(9) == 3);
}

TEST_CASE("a transient failure shrinks the following slices down to one job alone, then gives up alone") {
    rtas::build_queue q({.backoff_frames = 1, .max_backoff_frames = 1, .max_transient_failures = 2});
    for (std::uint32_t i = 0; i < 8; ++i) q.push(job(i), 0);
    std::uint64_t f = 0;
    auto fail_all = [&](std::size_t expect) {
        auto s = q.next_slice({}, f);
        CHECK(s.size() == expect);
        const std::vector<rtas::build_job> jobs(s.begin(), s.end());
        std::vector<rtas::failure_result> out;
        for (const auto& j : jobs) out.push_back(q.report_failure(j, f, rtas::failure_kind::transient));
        ++f;
        return out;
    };
    (void)fail_all(8); // all 8: the scratch for the whole slice did not fit
    CHECK(q.slice_limit() == 4);
    CHECK(q.waiting_count() == 8);
    (void)fail_all(4);
    CHECK(q.slice_limit() == 2);
    (void)fail_all(2);
    CHECK(q.slice_limit() == 1);
    // Alone from now on: only these failures count toward max_transient_failures (2), so each of the 8 jobs gives
    // up after exactly two failures alone, never after its failures in shared slices.
    std::uint64_t gave_up = 0, alone = 0;
    while (!q.empty() && f < 200) {
        auto s = q.next_slice({}, f);
        CHECK(s.size() <= 1);
        if (!s.empty()) {
            const rtas::build_job j = s[0];
            ++alone;
            const auto r = q.report_failure(j, f, rtas::failure_kind::transient);
            CHECK((r == rtas::failure_result::gave_up) == (j.transient_failures_alone == 1));
            gave_up += r == rtas::failure_result::gave_up;
        }
        ++f;
    }
    CHECK(q.empty());
    CHECK(gave_up == 8);
    CHECK(alone == 16);
    CHECK(q.stats().gave_up == 8);
}

TEST_CASE("after a transient failure, passing slices grow the limit back; cancel and push reach backed-off jobs") {
    rtas::build_queue q({.backoff_frames = 4, .max_backoff_frames = 4});
    for (std::uint32_t i = 0; i < 20; ++i) q.push(job(i), 0);
    auto s = q.next_slice({.max_builds = 8}, 0);
    REQUIRE(s.size() == 8);
    const std::vector<rtas::build_job> failed(s.begin(), s.end());
    for (const auto& j : failed) q.report_failure(j, 0, rtas::failure_kind::transient);
    CHECK(q.slice_limit() == 4);
    // A backed-off job: duplicate push raises its priority, cancel removes it, a newer generation replaces it.
    CHECK(q.push(job(0, 10, 50), 1) == rtas::push_result::duplicate);
    CHECK(q.cancel({1, 0}));
    CHECK_FALSE(q.contains({1, 0}));
    CHECK(q.push(job(2, 10, 0, 1), 1) == rtas::push_result::replaced);
    CHECK_FALSE(q.backing_off({2, 1})); // queued fresh, no backoff
    CHECK(q.next_slice({.max_builds = 8}, 1).size() == 4); // builds pass (no failure reported)
    CHECK(q.next_slice({.max_builds = 8}, 2).size() == 8); // limit 8 again, the budget's
    CHECK(q.slice_limit() == 8);
    // Frame 4: the remaining backed-off jobs rejoin, job 0 first (priority 50).
    s = q.next_slice({}, 4);
    REQUIRE_FALSE(s.empty());
    CHECK(s[0].handle.index == 0);
    CHECK(s[0].transient_failures == 1);
    CHECK(q.empty() == (q.size() == 0));
}

TEST_CASE("a backed-off job whose entry went away is dropped when it rejoins; clear() empties the waiting jobs") {
    rtas::build_queue q({.backoff_frames = 2, .max_backoff_frames = 2});
    q.push(job(1), 0);
    q.push(job(2), 0);
    auto s = q.next_slice({}, 0);
    const std::vector<rtas::build_job> failed(s.begin(), s.end());
    for (const auto& j : failed) CHECK(q.report_failure(j, 0, rtas::failure_kind::transient) == rtas::failure_result::backed_off);
    CHECK(q.waiting_count() == 2);
    CHECK(q.next_slice({}, 1).empty()); // still waiting
    s = q.next_slice({}, 2, [](rtas::blas_handle h) { return h.index != 1; });
    CHECK(indices(s) == std::vector<std::uint32_t>{2});
    CHECK(q.stats().dropped == 1);
    CHECK(q.empty());

    q.push(job(3), 3);
    const rtas::build_job j = q.next_slice({}, 3)[0];
    (void)q.report_failure(j, 3, rtas::failure_kind::transient);
    q.push(job(4), 3);
    q.clear();
    CHECK(q.empty());
    CHECK(q.size() == 0);
    CHECK_FALSE(q.contains({3, 0}));
    CHECK(q.slice_limit() == 0);
    CHECK(q.push(job(3), 4) == rtas::push_result::queued); // its slot is free again
}
