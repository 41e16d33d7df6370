// compaction_advisor.hpp: on while sampling and while compaction pays; off at 0% saving (as lavapipe measures),
// with rare sampling that turns it back on when the saving returns.
#include <doctest/doctest.h>

#include "rtas/compaction_advisor.hpp"

TEST_CASE("0% saving turns compaction off after the first samples; rare samples keep measuring") {
    rtas::compaction_advisor a({.min_saving = 0.02, .min_samples = 4, .sample_every = 8, .decay = 1});
    for (int i = 0; i < 3; ++i) {
        CHECK(a.next_build());
        a.add(4096, 4096); // compacted size equals the original
    }
    CHECK(a.enabled()); // still sampling
    a.add(4096, 4096);
    CHECK(a.saving() == 0);
    CHECK_FALSE(a.enabled());
    int asked = 0;
    for (int i = 0; i < 64; ++i) asked += a.next_build() ? 1 : 0;
    CHECK(asked == 8); // one in sample_every
    CHECK(a.builds_without() == 56);
}

TEST_CASE("a saving above the threshold keeps it on; a saving that comes back turns it on again") {
    rtas::compaction_advisor a({.min_saving = 0.05, .min_samples = 2, .sample_every = 4, .decay = 0.5});
    a.add(1000, 820); // 18%
    a.add(1000, 820);
    CHECK(a.enabled());
    CHECK(a.saving() == doctest::Approx(0.18));
    for (int i = 0; i < 6; ++i) a.add(1000, 1000);
    CHECK_FALSE(a.enabled());
    for (int i = 0; i < 6; ++i) a.add(1000, 700); // sampled builds measure 30% again: the decayed mean follows
    CHECK(a.enabled());
    a.add_sum(0, 0, 0);            // nothing
    a.add(0, 0);                   // ignored
    a.add(100, 200);               // ignored (larger than the original)
    CHECK(a.enabled());
}

TEST_CASE("min_saving 0 never turns compaction off") {
    rtas::compaction_advisor a({.min_saving = 0, .min_samples = 1});
    for (int i = 0; i < 10; ++i) a.add(100, 100);
    CHECK(a.enabled());
    CHECK(a.next_build());
    CHECK(a.builds_without() == 0);
}
