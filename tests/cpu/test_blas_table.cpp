// blas_table.hpp and the entry table's hook (blas_entry_table.hpp): set / collect / stage runs, growth and full
// uploads, abandon, every cache transition as the device table sees it (stale generation after free included), and
// a random-operation model test of the cache's mirror against a naive reference built from the cache's own entries.
#include <doctest/doctest.h>

#include <cstdint>
#include <map>
#include <memory>
#include <random>
#include <vector>

#include "cpu/alloc_counter.hpp"
#include "cpu/test_types.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/blas_table.hpp"

namespace {
using rtas::blas_table;
using rtas::blas_table_entry;
using rtas::blas_table_range;

struct payload {
    std::uint64_t address = 0;
};
struct retire_log {
    std::vector<std::uint64_t> addresses;
    void operator()(payload&& p) { addresses.push_back(p.address); }
};
using cache = rtas::basic_blas_cache<payload>;
using lru_cache = rtas::basic_blas_cache<payload, rtas::lru_policy>;

std::vector<blas_table_range> runs(const rtas::blas_table_upload& u) { return {u.ranges.begin(), u.ranges.end()}; }

// What the device table holds after applying every collect+stage so far.
struct device_copy {
    std::vector<blas_table_entry> entries;
    void apply(blas_table& t) {
        const rtas::blas_table_upload u = t.collect();
        std::vector<blas_table_entry> staged(u.entries);
        REQUIRE(t.stage(staged) == u.entries);
        if (entries.size() < t.capacity()) entries.resize(t.capacity(), blas_table_entry{0xDEAD, 0xDEAD, 0xDEAD});
        std::size_t k = 0;
        std::uint32_t prev_end = 0;
        bool first = true;
        for (const blas_table_range& r : u.ranges) {
            REQUIRE(r.count > 0);
            if (!first) REQUIRE(r.first > prev_end); // ascending, disjoint, coalesced (a gap between runs)
            first = false;
            prev_end = r.first + r.count;
            for (std::uint32_t i = 0; i < r.count; ++i) entries[r.first + i] = staged[k++];
        }
        REQUIRE(k == u.entries);
    }
};

} // namespace

static_assert(sizeof(blas_table_entry) == 16);
static_assert(rtas::blas_table_ready == 1 && rtas::blas_table_pending == 2 && rtas::blas_table_failed == 4,
              "the state bits are the shader's RTAS_BLAS_READY / _PENDING / _FAILED");

TEST_CASE("blas_table: set marks only real changes; collect answers ascending coalesced runs; stage writes them in order") {
    blas_table t(200);
    CHECK(t.capacity() >= 200);
    device_copy dev;
    t.request_full_upload();
    dev.apply(t); // a new device table gets every entry
    CHECK(t.changed() == 0);

    t.set(5, {0x1000, 1, rtas::blas_table_ready});
    t.set(6, {0x2000, 1, rtas::blas_table_ready});
    t.set(7, {0, 3, rtas::blas_table_pending});
    t.set(130, {0, 2, rtas::blas_table_failed});
    t.set(64, {0, 0, 0}); // unchanged: no mark
    CHECK(t.changed() == 4);
    const auto u = t.collect();
    CHECK(runs(u) == std::vector<blas_table_range>{{5, 3}, {130, 1}});
    CHECK(u.entries == 4);
    CHECK_FALSE(u.full);
    std::vector<blas_table_entry> staged(4);
    CHECK(t.stage(staged) == 4);
    CHECK(staged[0] == blas_table_entry{0x1000, 1, rtas::blas_table_ready});
    CHECK(staged[2] == blas_table_entry{0, 3, rtas::blas_table_pending});
    CHECK(staged[3] == blas_table_entry{0, 2, rtas::blas_table_failed});
    // A static frame collects nothing.
    CHECK(t.collect().entries == 0);
    CHECK(t.collect().ranges.empty());
    // Setting the same value again is not a change.
    t.set(5, {0x1000, 1, rtas::blas_table_ready});
    CHECK(t.changed() == 0);
}

TEST_CASE("blas_table: growth keeps the entries and marks; a full upload answers one run over the capacity") {
    blas_table t;
    CHECK(t.capacity() == 0);
    t.reserve(3);
    const std::uint32_t c0 = t.capacity();
    CHECK(c0 >= 3);
    t.set(2, {0x40, 7, rtas::blas_table_ready});
    t.reserve(c0 + 1); // doubles
    CHECK(t.capacity() >= 2 * c0);
    CHECK(t[2] == blas_table_entry{0x40, 7, rtas::blas_table_ready});
    CHECK(t[c0] == blas_table_entry{});
    t.set(c0, {0, 1, rtas::blas_table_pending});
    CHECK(runs(t.collect()) == std::vector<blas_table_range>{{2, 1}, {c0, 1}});
    t.request_full_upload();
    CHECK(t.changed() == t.capacity());
    const auto u = t.collect();
    CHECK(u.full);
    CHECK(runs(u) == std::vector<blas_table_range>{{0, t.capacity()}});
    CHECK(u.entries == t.capacity());
    std::vector<blas_table_entry> staged(u.entries);
    CHECK(t.stage(staged) == t.capacity());
    CHECK(staged[2] == blas_table_entry{0x40, 7, rtas::blas_table_ready});
    CHECK(t.collect().entries == 0);
}

TEST_CASE("blas_table: abandon re-sends the runs that never reached the device, with later changes") {
    blas_table t(100);
    t.set(10, {0x10, 0, rtas::blas_table_ready});
    t.set(11, {0x11, 0, rtas::blas_table_ready});
    (void)t.collect();
    t.abandon();
    t.set(50, {0, 4, rtas::blas_table_pending});
    CHECK(runs(t.collect()) == std::vector<blas_table_range>{{10, 2}, {50, 1}});
    // A full upload that was abandoned is full again.
    t.request_full_upload();
    (void)t.collect();
    t.abandon();
    CHECK(t.collect().full);
}

TEST_CASE("blas_table: collect and stage allocate nothing in steady frames") {
    blas_table t(4096);
    std::vector<blas_table_entry> staged(4096);
    for (std::uint32_t i = 0; i < 4096; i += 2) t.set(i, {i + 1u, 0, rtas::blas_table_ready}); // worst case: 2048 runs
    (void)t.collect();
    const std::size_t before = test::allocations;
    for (std::uint32_t i = 1; i < 4096; i += 2) t.set(i, {i + 1u, 0, rtas::blas_table_ready});
    const auto u = t.collect();
    (void)t.stage(std::span(staged).first(u.entries));
    CHECK(test::allocations == before);
    CHECK(u.ranges.size() == 2048);
}

TEST_CASE("entry table hook: request, building, built, compacted, moved, unbuilt, failed, removed and evicted as the table sees them") {
    cache c;
    retire_log r;
    CHECK(c.device_table() == nullptr);
    flat::mesh a{.id = 1, .surfaces = {test::make_surface(1, 0, 2)}, .buffers = {1}};
    flat::mesh b{.id = 2, .surfaces = {test::make_surface(2, 0, 2)}, .buffers = {2}};
    // Enabled after an entry exists: the mirror starts with it.
    c.begin_frame(1, 0, r);
    const rtas::blas_handle ha = c.request(a, 1, r)->handle;
    c.enable_blas_table();
    REQUIRE(c.device_table() != nullptr);
    blas_table& t = *c.device_table();
    CHECK(t.capacity() > ha.index);
    CHECK(t[ha.index] == blas_table_entry{0, ha.generation, rtas::blas_table_pending});

    const rtas::blas_handle hb = c.request(b, 1, r)->handle;
    CHECK(t[hb.index] == blas_table_entry{0, hb.generation, rtas::blas_table_pending});
    (void)t.collect();

    REQUIRE(c.mark_building(ha));
    CHECK(t.changed() == 0); // still pending
    REQUIRE(c.mark_built(ha, payload{0x1000}, 0x1000, 64));
    CHECK(t[ha.index] == blas_table_entry{0x1000, ha.generation, rtas::blas_table_ready});
    REQUIRE(c.mark_compacted(ha, 0x2000, 32)); // compaction: the address changes
    CHECK(t[ha.index].address == 0x2000);
    REQUIRE(c.replace_payload(ha, payload{0x3000}, 0x3000, 32, r)); // a refit's rebuild into new storage
    CHECK(t[ha.index] == blas_table_entry{0x3000, ha.generation, rtas::blas_table_ready});
    REQUIRE(c.set_address(ha, 0x4000, 32));
    CHECK(t[ha.index].address == 0x4000);
    REQUIRE(c.mark_unbuilt(ha, r)); // an abandoned frame: pending again, address gone
    CHECK(t[ha.index] == blas_table_entry{0, ha.generation, rtas::blas_table_pending});

    REQUIRE(c.mark_building(hb));
    REQUIRE(c.mark_queued(hb)); // a retry: still pending
    CHECK(t[hb.index].state == rtas::blas_table_pending);
    REQUIRE(c.mark_building(hb));
    REQUIRE(c.mark_failed(hb, rtas::make_error(rtas::errc::invalid_argument, "x")));
    CHECK(t[hb.index] == blas_table_entry{0, hb.generation, rtas::blas_table_failed});

    // Removal: free, with the bumped generation; a handle to it is stale forever (the shader compares generations).
    CHECK(c.remove_key(a.id, r) == ha);
    CHECK(t[ha.index] == blas_table_entry{0, ha.generation + 1, 0});
    CHECK(t[ha.index].generation != ha.generation);
    // The slot's next occupant gets the new generation; the old handle still does not match.
    flat::mesh d{.id = 4, .surfaces = {test::make_surface(4, 0, 2)}, .buffers = {4}};
    const rtas::blas_handle hd = c.request(d, 1, r)->handle;
    CHECK(hd.index == ha.index);
    CHECK(t[hd.index] == blas_table_entry{0, hd.generation, rtas::blas_table_pending});
    CHECK(t[hd.index].generation != ha.generation);
    // remove_by_buffer and clear report the same way.
    CHECK(c.remove_by_buffer(2, r) == 1);
    CHECK(t[hb.index] == blas_table_entry{0, hb.generation + 1, 0});
    c.clear(r);
    CHECK(t[hd.index] == blas_table_entry{0, hd.generation + 1, 0});
}

TEST_CASE("entry table hook: eviction and an expired owner free the entry with a new generation") {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 150, .min_idle_frames = 1});
    c.enable_blas_table();
    retire_log r;
    flat::mesh a{.id = 1, .surfaces = {test::make_surface(1, 0, 2)}, .buffers = {1}};
    flat::mesh b{.id = 2, .surfaces = {test::make_surface(2, 0, 2)}, .buffers = {2}};
    c.begin_frame(1, 0, r);
    const auto ha = c.request(a, 1, r)->handle;
    const auto hb = c.request(b, 1, r)->handle;
    REQUIRE(c.mark_building(ha));
    REQUIRE(c.mark_built(ha, payload{0x100}, 0x100, 100));
    REQUIRE(c.mark_building(hb));
    REQUIRE(c.mark_built(hb, payload{0x200}, 0x200, 100));
    (void)c.device_table()->collect();
    CHECK(c.begin_frame(5, 4, r) == 1); // 200 bytes over a budget of 150: the least recently used goes
    const blas_table& t = *c.device_table();
    CHECK(t[ha.index] == blas_table_entry{0, ha.generation + 1, 0});
    CHECK(t[hb.index] == blas_table_entry{0x200, hb.generation, rtas::blas_table_ready});
    CHECK(runs(c.device_table()->collect()) == std::vector<blas_table_range>{{ha.index, 1}});
    c.clear(r);

    // A mesh without a key, whose owner dies.
    cache pc;
    pc.enable_blas_table();
    auto seed = test::seed_family::make_mesh(7, 1, 2);
    pc.begin_frame(1, 0, r);
    const auto hp = pc.request(seed, 1, r)->handle;
    CHECK((*pc.device_table())[hp.index].state == rtas::blas_table_pending);
    seed.reset();
    CHECK(pc.collect_expired(r) == 1);
    CHECK((*pc.device_table())[hp.index] == blas_table_entry{0, hp.generation + 1, 0});
}

TEST_CASE("entry table hook: the mirror grows with the slots (allocate first) and a full upload covers them") {
    cache c;
    c.enable_blas_table();
    retire_log r;
    c.begin_frame(1, 0, r);
    std::vector<flat::mesh> meshes;
    for (std::uint64_t i = 0; i < 300; ++i)
        meshes.push_back(flat::mesh{.id = 10 + i, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {i}});
    std::vector<rtas::blas_handle> hs;
    for (const auto& m : meshes) hs.push_back(c.request(m, 1, r)->handle);
    const blas_table& t = *c.device_table();
    CHECK(t.capacity() >= 300);
    for (const auto h : hs) CHECK(t[h.index] == blas_table_entry{0, h.generation, rtas::blas_table_pending});
    CHECK(runs(c.device_table()->collect()) == std::vector<blas_table_range>{{0, 300}});
}

// The model: after any sequence of cache operations, the device copy (every collect+stage applied) equals the
// naive reference computed from the cache's own entries, and every handle ever handed out resolves on the device
// copy exactly as the cache answers it (live ready -> its address; stale -> generation mismatch or free).
TEST_CASE("model: 10^5 random cache operations; the device copy always equals the naive reference") {
    lru_cache c({}, rtas::lru_policy{.byte_budget = 40 * 64, .min_idle_frames = 2});
    c.enable_blas_table();
    retire_log r;
    std::mt19937_64 rng(9);
    std::vector<flat::mesh> meshes;
    for (std::uint64_t i = 0; i < 96; ++i)
        meshes.push_back(flat::mesh{.id = 100 + i, .surfaces = {test::make_surface(i, 0, 1)}, .buffers = {i % 17}});
    std::vector<rtas::blas_handle> handed; // every handle ever answered
    device_copy dev;
    std::uint64_t frame = 1, next_address = 0x10000;
    c.begin_frame(frame, 0, r);
    c.device_table()->request_full_upload();

    auto reference_entry = [&](std::uint32_t i) {
        blas_table_entry e{};
        bool found = false;
        c.for_each([&](rtas::blas_handle h, const auto& en) {
            if (h.index != i) return;
            found = true;
            e.generation = h.generation;
            if (rtas::is_ready(en.state)) {
                e.address = en.device_address;
                e.state = rtas::blas_table_ready;
            } else if (en.state == rtas::blas_state::failed) {
                e.state = rtas::blas_table_failed;
            } else {
                e.state = rtas::blas_table_pending;
            }
        });
        return std::pair{found, e};
    };
    auto check = [&] {
        dev.apply(*c.device_table());
        REQUIRE(dev.entries.size() >= c.slot_count());
        for (std::uint32_t i = 0; i < c.slot_count(); ++i) {
            const auto [live, e] = reference_entry(i);
            if (live) REQUIRE(dev.entries[i] == e);
            else REQUIRE((dev.entries[i].state == 0 && dev.entries[i].address == 0));
        }
        for (const rtas::blas_handle h : handed) { // what the shader would resolve
            const blas_table_entry& e = dev.entries[h.index];
            const bool live_on_device = e.generation == h.generation && e.state != 0;
            REQUIRE(live_on_device == c.contains(h));
            const auto* en = c.get(h);
            const bool ready_on_device = live_on_device && e.state == rtas::blas_table_ready;
            REQUIRE(ready_on_device == (en != nullptr && rtas::is_ready(en->state)));
            if (ready_on_device) REQUIRE(e.address == en->device_address);
        }
    };

    std::size_t ops = 0;
    for (; ops < 100000; ++ops) {
        const auto& m = meshes[rng() % meshes.size()];
        const rtas::blas_handle h = c.find(m.id);
        switch (rng() % 12) {
        case 0:
        case 1: {
            auto l = c.request(m, frame, r);
            REQUIRE(l);
            handed.push_back(l->handle);
            break;
        }
        case 2:
            if (h.valid()) (void)c.mark_building(h);
            break;
        case 3:
        case 4:
            if (h.valid() && c.get(h)->state == rtas::blas_state::building) {
                REQUIRE(c.mark_built(h, payload{next_address}, next_address, 64));
                next_address += 0x100;
            }
            break;
        case 5:
            if (h.valid() && c.get(h)->state == rtas::blas_state::building) (void)c.mark_queued(h);
            break;
        case 6:
            if (h.valid() && c.get(h)->state == rtas::blas_state::building && rng() % 4 == 0) (void)c.mark_failed(h);
            break;
        case 7:
            if (h.valid() && c.get(h)->state == rtas::blas_state::built) {
                REQUIRE(c.mark_compacted(h, next_address, 32));
                next_address += 0x100;
            } else if (h.valid() && rtas::is_ready(c.get(h)->state)) {
                REQUIRE(c.replace_payload(h, payload{next_address}, next_address, 48, r));
                next_address += 0x100;
            }
            break;
        case 8:
            if (h.valid() && rtas::is_ready(c.get(h)->state) && rng() % 3 == 0) (void)c.mark_unbuilt(h, r);
            break;
        case 9:
            if (rng() % 3 == 0) (void)c.remove_key(m.id, r);
            break;
        case 10:
            if (rng() % 16 == 0) (void)c.remove_by_buffer(m.buffers[0], r);
            break;
        case 11: // a frame: collect + stage (the device copy), then the policy may evict
            check();
            ++frame;
            c.begin_frame(frame, frame - 2, r);
            break;
        }
        if (handed.size() > 1024) handed.erase(handed.begin(), handed.begin() + 512);
    }
    check();
    CHECK(ops == 100000);
    CHECK(frame > 1000);
    c.clear(r);
    check();
}
