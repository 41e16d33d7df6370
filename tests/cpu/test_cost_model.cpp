// cost_model.hpp: the online fit converges on a synthetic stream, follows a drift, handles one-line and degenerate
// samples; time_slice turns a time budget into a build budget, and the queue's cost limit clamps its slices.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "rtas/build_queue.hpp"
#include "rtas/cost_model.hpp"

namespace {
// A small deterministic generator (xorshift), so the stream is the same on every run.
struct stream {
    std::uint64_t s = 0x9E3779B97F4A7C15ull;
    double uniform() { // [0, 1)
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        return double(s >> 11) / double(1ull << 53);
    }
};
bool near(double got, double want, double rel) { return std::fabs(got - want) <= rel * std::fabs(want); }
} // namespace

TEST_CASE("the fit converges on a synthetic stream of frames: per-build and per-triangle cost within 3%") {
    // The "device": 20 us per build plus 3 ns per triangle, with +-5% noise per frame.
    constexpr double per_build = 20000, per_triangle = 3;
    rtas::cost_model m;
    stream rng;
    CHECK_FALSE(m.ready(rtas::work_kind::build));
    for (int f = 0; f < 400; ++f) {
        const double builds = 1 + std::floor(rng.uniform() * 16);
        double tris = 0;
        for (int b = 0; b < int(builds); ++b) tris += 100 + std::floor(rng.uniform() * 20000);
        const double t = (per_build * builds + per_triangle * tris) * (0.95 + 0.1 * rng.uniform());
        CHECK(m.add(rtas::work_kind::build, builds, tris, t));
    }
    REQUIRE(m.ready(rtas::work_kind::build));
    const auto c = m.estimate(rtas::work_kind::build);
    CHECK(near(c.per_item, per_build, 0.03));
    CHECK(near(c.per_unit, per_triangle, 0.03));
    // The other kinds have their own fits, untouched.
    CHECK(m.fit(rtas::work_kind::refit).samples() == 0);
    CHECK(m.predict(rtas::work_kind::compaction, 4, 1e6) == 0);
    // Prediction of an unseen frame shape.
    CHECK(near(m.predict(rtas::work_kind::build, 10, 50000), 10 * per_build + 50000 * per_triangle, 0.03));
}

TEST_CASE("the fit follows a device whose cost changes (decay), and ignores samples that carry nothing") {
    rtas::cost_fit fit({.decay = 0.9, .min_samples = 2});
    for (int f = 0; f < 100; ++f) fit.add(1 + f % 5, 1000.0 * (1 + f % 7), 500.0 * (1 + f % 5) + 2.0 * 1000 * (1 + f % 7));
    CHECK(near(fit.estimate().per_unit, 2.0, 0.01));
    for (int f = 0; f < 200; ++f) fit.add(1 + f % 5, 1000.0 * (1 + f % 7), 500.0 * (1 + f % 5) + 4.0 * 1000 * (1 + f % 7)); // slower
    CHECK(near(fit.estimate().per_unit, 4.0, 0.01));
    const auto n = fit.samples();
    CHECK_FALSE(fit.add(0, 100, 10));   // no items: nothing measured
    CHECK_FALSE(fit.add(1, 100, -1));   // a negative time (a bad readback)
    CHECK_FALSE(fit.add(1, 100, NAN));
    CHECK(fit.samples() == n);
}

TEST_CASE("samples along one line fit per unit alone; a negative coefficient is pinned at 0") {
    rtas::cost_fit line;
    for (int f = 1; f <= 10; ++f) line.add(f, 500.0 * f, 7000.0 * f); // every build 500 triangles, 14 per triangle
    CHECK(line.estimate().per_item == 0);
    CHECK(near(line.estimate().per_unit, 14, 1e-9));
    CHECK(near(line.estimate().predict(3, 1500), 21000, 1e-9));

    // Time falls with the item count at equal units: a least-squares per_item < 0 is pinned, per_unit refit alone.
    rtas::cost_fit neg;
    neg.add(1, 1000, 2000);
    neg.add(4, 1000, 1000);
    neg.add(2, 3000, 5000);
    CHECK(neg.estimate().per_item == 0);
    CHECK(neg.estimate().per_unit > 0);

    // Copies with no units (bytes unknown): per item alone.
    rtas::cost_fit items_only;
    items_only.add(2, 0, 100);
    items_only.add(4, 0, 200);
    CHECK(near(items_only.estimate().per_item, 50, 1e-9));
}

TEST_CASE("spread and the tracked quantile of measured / predicted: small for steady times, large for heavy tails") {
    stream rng;
    rtas::cost_fit steady, spiky;
    for (int f = 0; f < 2000; ++f) {
        const double items = 1 + std::floor(rng.uniform() * 8), units = 1000 * items * (1 + rng.uniform());
        const double t = 1000 * items + 2 * units;
        steady.add(items, units, t * (0.99 + 0.02 * rng.uniform()));
        spiky.add(items, units, t * (rng.uniform() < 0.15 ? 3.0 : 1.0)); // a stalled frame in seven
    }
    CHECK(steady.spread() < 0.02);
    CHECK(steady.ratio_quantile() < 1.05);
    CHECK(steady.ratio_quantile() > 0.95);
    CHECK(spiky.spread() > 0.3);
    CHECK(spiky.ratio_quantile() > 1.5); // the 95th percentile is a stalled frame
    rtas::cost_model m;
    CHECK(m.fit(rtas::work_kind::build).ratio_quantile() == 1); // before any sample
}

TEST_CASE("time_slice: the configured budget until the build fit is ready, then what is left of the time") {
    rtas::cost_model m({.decay = 1, .min_samples = 3});
    const rtas::build_budget configured{.max_builds = 64, .max_triangles = 1u << 20, .max_bytes = 128ull << 20};
    auto b = rtas::time_slice(m, 2e6, 0, configured);
    CHECK(b.max_cost == 0);
    CHECK(b.max_triangles == configured.max_triangles);
    for (int f = 1; f <= 3; ++f) m.add(rtas::work_kind::build, f, 1000.0 * f * f, 10000.0 * f + 100.0 * 1000 * f * f);
    REQUIRE(m.ready(rtas::work_kind::build));
    b = rtas::time_slice(m, 2e6, 5e5, configured);
    CHECK(b.max_triangles == 0); // time takes its place
    CHECK(b.max_builds == 64);
    CHECK(b.max_bytes == configured.max_bytes);
    CHECK(near(b.max_cost, 1.5e6, 1e-12));
    CHECK(near(b.cost_per_build, 10000, 1e-6));
    CHECK(near(b.cost_per_triangle, 100, 1e-6));
    // Other work used the whole frame: the limit stays positive (the first job still goes alone).
    CHECK(rtas::time_slice(m, 2e6, 3e6, configured).max_cost == 1);
    // Headroom: the budget is divided by it before the other work is taken off (below 1: none).
    CHECK(near(rtas::time_slice(m, 2e6, 5e5, configured, 2.0).max_cost, 5e5, 1e-12));
    CHECK(near(rtas::time_slice(m, 2e6, 5e5, configured, 0.5).max_cost, 1.5e6, 1e-12));
}

TEST_CASE("a fit that predicts no cost keeps the configured budget; a sample too large for the sums is refused") {
    const rtas::build_budget configured{.max_builds = 0, .max_triangles = 100000};
    // A timer that reads 0 (quantised or unsupported): builds look free, which must not lift the triangle limit.
    rtas::cost_model zero;
    for (int f = 0; f < 8; ++f) zero.add(rtas::work_kind::build, 4, 4000, 0.0);
    REQUIRE(zero.ready(rtas::work_kind::build));
    CHECK(zero.estimate(rtas::work_kind::build).per_unit == 0);
    auto b = rtas::time_slice(zero, 2e6, 0, configured);
    CHECK(b.max_triangles == configured.max_triangles);
    CHECK(b.max_cost == 0);
    // units * units overflows: the sample is refused, and the fit still follows the good ones.
    rtas::cost_fit fit;
    for (int f = 1; f <= 8; ++f) CHECK(fit.add(1, 1000.0 * f, 1000.0 * f));
    const auto n = fit.samples();
    CHECK_FALSE(fit.add(1, 1e200, 5.0));
    CHECK(fit.samples() == n);
    for (int f = 0; f < 100; ++f) fit.add(1, 1000, 1000);
    CHECK(near(fit.estimate().per_unit, 1, 1e-9));
}

TEST_CASE("the queue's cost limit clamps slices; a job over the limit goes alone") {
    rtas::build_queue q;
    for (std::uint32_t i = 0; i < 10; ++i) q.push({.handle = {i, 0}, .triangles = 1000}, 0);
    // 100 per build + 1 per triangle: 1100 a job; 3500 fits three.
    const rtas::build_budget b{.max_cost = 3500, .cost_per_build = 100, .cost_per_triangle = 1};
    CHECK(q.next_slice(b, 1).size() == 3);
    CHECK(q.next_slice(b, 2).size() == 3);
    const rtas::build_budget tiny{.max_cost = 1, .cost_per_build = 100, .cost_per_triangle = 1};
    CHECK(q.next_slice(tiny, 3).size() == 1); // progress: over the limit, alone
    CHECK(q.next_slice({}, 4).size() == 3);   // no limit: the rest
}
