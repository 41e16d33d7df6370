// instance_set.hpp: add / change / remove / stale handles, dirty runs and upload bytes, a persistent buffer fed
// through per-frame staging with 2 and 3 frames in flight, mesh events, hole compaction and Morton order at rebuild,
// the update-versus-rebuild rule, update legality, zero allocations in steady frames, and a random-operation model
// test against a naive reference.
#include <doctest/doctest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <deque>
#include <limits>
#include <map>
#include <random>
#include <tuple>
#include <vector>

#include "cpu/alloc_counter.hpp"
#include "cpu/instance_move_checks.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/detail/morton.hpp"
#include "rtas/instance_set.hpp"

namespace {

constexpr std::uint64_t hole = 0xF00D00ull; // the Vulkan layer's empty BLAS

rtas::transform3x4 at(float x, float y, float z) {
    rtas::transform3x4 t = rtas::identity_transform;
    t.m[0][3] = x;
    t.m[1][3] = y;
    t.m[2][3] = z;
    return t;
}

// A rotation by `angle` about z, then a translation: a transform whose 3x3 part a hole record cannot keep.
rtas::transform3x4 turned(float x, float y, float z, float angle) {
    const float c = std::cos(angle), s = std::sin(angle);
    return rtas::transform3x4{{{c, -s, 0, x}, {s, c, 0, y}, {0, 0, 1, z}}};
}

bool same(const rtas::instance_record& a, const rtas::instance_record& b) { return std::memcmp(&a, &b, sizeof a) == 0; }
bool same(const rtas::transform3x4& a, const rtas::transform3x4& b) { return std::memcmp(&a, &b, sizeof a) == 0; }

// The record an active instance must have.
rtas::instance_record active_record(const rtas::transform3x4& t, const rtas::instance_fields& f, std::uint64_t address) {
    rtas::instance_record r{};
    r.transform = t;
    r.custom_index = f.custom_index & 0xFFFFFFu;
    r.mask = f.mask & 0xFFu;
    r.sbt_offset = f.sbt_offset & 0xFFFFFFu;
    r.flags = f.flags & 0xFFu;
    r.blas_address = address;
    return r;
}
bool is_hole_record(const rtas::instance_record& r, std::uint64_t hole_address) {
    if (r.mask != 0 || r.blas_address != hole_address) return false;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            if (r.transform.m[i][j] != 0.0f) return false;
    return true;
}

// Two sets fed the same events: mesh 1 ready with box `ready`, mesh 2 waiting with box `waiting`, n adds placed by
// placement_at(i), every 7th instance removed, then collect(1) (a rebuild: slots in Morton order, not handle order).
// One set is then driven call by call and the other in bulk, and the two must agree.
template <class PlacementAt>
void fill_twins(rtas::instance_set& a, rtas::instance_set& b, std::vector<rtas::instance_handle>& ha,
                std::vector<rtas::instance_handle>& hb, int n, const rtas::aabb& ready, const rtas::aabb& waiting,
                PlacementAt placement_at) {
    for (auto* s : {&a, &b}) {
        REQUIRE(s->on_blas_ready(1, 0x1000, ready));
        s->set_mesh_bounds(2, waiting); // mesh 2 has no BLAS: its instances are holes
    }
    for (int i = 0; i < n; ++i) {
        const rtas::placement p = placement_at(i);
        ha.push_back(*a.add(p));
        hb.push_back(*b.add(p));
    }
    for (int i = 0; i < n; i += 7) {
        REQUIRE(a.remove(ha[std::size_t(i)]));
        REQUIRE(b.remove(hb[std::size_t(i)]));
    }
    REQUIRE(a.collect(1));
    REQUIRE(b.collect(1));
}

// The GPU side, simulated: one persistent instance buffer, one staging segment per frame in flight, and a queue
// that executes a frame's copies only F - 1 frames after its collect (the frame contract's completion lag). Checks
// that a staging segment is never overwritten before its frame executed, and that after every executed frame the
// persistent buffer holds exactly what the set held at that frame's collect.
struct gpu_sim {
    struct pending {
        std::uint64_t frame = 0;
        std::vector<rtas::record_range> ranges;
        std::vector<rtas::instance_record> expected; // the set's records at collect time
        std::uint32_t segment = 0;
    };
    std::uint32_t frames_in_flight;
    std::vector<std::vector<rtas::instance_record>> staging;
    std::vector<std::uint64_t> segment_frame; // frame whose copies the segment holds (0: free)
    std::vector<rtas::instance_record> device;
    std::deque<pending> queue;
    std::size_t executed = 0;
    std::size_t mismatches = 0;

    explicit gpu_sim(std::uint32_t f) : frames_in_flight(f), staging(f), segment_frame(f, 0) {}

    void execute_one() {
        pending p = std::move(queue.front());
        queue.pop_front();
        const auto& seg = staging[p.segment];
        REQUIRE(segment_frame[p.segment] == p.frame); // not overwritten while in flight
        std::size_t off = 0;
        for (const auto& r : p.ranges) {
            if (device.size() < std::size_t(r.first) + r.count) device.resize(std::size_t(r.first) + r.count);
            std::memcpy(device.data() + r.first, seg.data() + off, r.count * sizeof(rtas::instance_record));
            off += r.count;
        }
        segment_frame[p.segment] = 0;
        ++executed;
        for (std::size_t i = 0; i < p.expected.size(); ++i)
            if (device.size() <= i || !same(device[i], p.expected[i])) ++mismatches;
    }
    // Frame `frame` collected plan; stage it into its segment (frame % F, free once frame - F executed).
    template <class Set>
    void submit(std::uint64_t frame, const Set& set, const rtas::upload_plan& plan) {
        while (!queue.empty() && queue.front().frame + frames_in_flight <= frame) execute_one(); // completed
        const std::uint32_t seg = std::uint32_t(frame % frames_in_flight);
        REQUIRE(segment_frame[seg] == 0);
        staging[seg].resize(plan.records);
        REQUIRE(set.stage(staging[seg]) == plan.records);
        segment_frame[seg] = frame;
        pending p;
        p.frame = frame;
        p.ranges.assign(plan.ranges.begin(), plan.ranges.end());
        p.expected.assign(set.records().begin(), set.records().end());
        p.segment = seg;
        queue.push_back(std::move(p));
    }
    // The engine dropped the newest frame's command buffer: its copies never run.
    void drop_newest() {
        segment_frame[queue.back().segment] = 0;
        queue.pop_back();
    }
    void drain() {
        while (!queue.empty()) execute_one();
    }
};

// Checks one plan: runs ascending and disjoint, byte count, and the legality of an update (same count as the build it
// refits, and with inactive holes no slot changed between active and inactive: VUID-03769, -03663, -03664).
struct plan_checker {
    std::uint32_t built_count = 0;
    std::vector<bool> built_active;
    bool has_build = false;
    std::size_t flips = 0; // slots an update would turn active <-> inactive: must stay 0

    template <class Set>
    void check(const Set& set, const rtas::upload_plan& p) {
        REQUIRE(p.count == set.slots());
        REQUIRE(p.bytes == p.records * rtas::instance_record_size);
        std::size_t sum = 0;
        std::uint64_t end = 0;
        for (std::size_t i = 0; i < p.ranges.size(); ++i) {
            REQUIRE(p.ranges[i].count > 0);
            if (i) REQUIRE(p.ranges[i].first > end); // disjoint and not adjacent (coalesced)
            end = std::uint64_t(p.ranges[i].first) + p.ranges[i].count;
            REQUIRE(end <= p.count);
            sum += p.ranges[i].count;
        }
        REQUIRE(sum == p.records);
        const auto rec = set.records();
        switch (p.decision.action) {
        case rtas::build_action::none:
            REQUIRE(p.records == 0);
            REQUIRE(has_build);
            REQUIRE(p.count == built_count);
            break;
        case rtas::build_action::update:
            REQUIRE(has_build);
            REQUIRE(p.count == built_count);
            for (std::uint32_t s = 0; s < p.count; ++s) flips += (rec[s].blas_address != 0) != built_active[s];
            break;
        case rtas::build_action::rebuild:
            REQUIRE(p.records == p.count);
            if (p.count) REQUIRE(p.ranges.size() == 1);
            has_build = true;
            built_count = p.count;
            built_active.assign(p.count, false);
            for (std::uint32_t s = 0; s < p.count; ++s) built_active[s] = rec[s].blas_address != 0;
            break;
        }
    }
};

} // namespace

TEST_CASE("add, ready, collect: the records are the placements; stale handles are errors, never another instance") {
    rtas::instance_set set({.hole_address = hole});
    auto a = set.add({.mesh = 7, .transform = at(1, 2, 3), .fields = {.mask = 0x0F, .custom_index = 42, .sbt_offset = 3}});
    auto b = set.add({.mesh = 8, .transform = at(4, 5, 6)});
    REQUIRE(a);
    REQUIRE(b);
    CHECK(set.size() == 2);
    CHECK(set.slots() == 2);
    // Not ready: holes (mask 0, collapsed, the hole BLAS).
    auto p = set.collect(1);
    REQUIRE(p);
    CHECK(p->decision == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::first_build});
    CHECK(p->count == 2);
    for (const auto& r : set.records()) CHECK(is_hole_record(r, hole));
    CHECK(set.records()[set.slot_of(*a)].transform.m[0][3] == 1.0f); // a point at the translation

    REQUIRE(set.on_blas_ready(7, 0x7000));
    p = set.collect(2);
    REQUIRE(p);
    CHECK(p->decision == rtas::build_decision{rtas::build_action::update, rtas::build_reason::changed});
    CHECK(p->records == 1);
    CHECK(p->bytes == 64);
    const auto& ra = set.records()[set.slot_of(*a)];
    CHECK(same(ra, active_record(at(1, 2, 3), {.mask = 0x0F, .custom_index = 42, .sbt_offset = 3}, 0x7000)));
    CHECK(is_hole_record(set.records()[set.slot_of(*b)], hole));

    // Nothing changed: no build at all.
    p = set.collect(3);
    REQUIRE(p);
    CHECK(p->decision == rtas::build_decision{rtas::build_action::none, rtas::build_reason::unchanged});
    CHECK(p->records == 0);
    CHECK(p->ranges.empty());

    // Remove: the handle is stale, and stays stale when its index is reused.
    REQUIRE(set.remove(*a));
    CHECK(set.remove(*a).code() == rtas::errc::stale_handle);
    CHECK(set.set_transform(*a, at(0, 0, 0)).code() == rtas::errc::stale_handle);
    CHECK(set.set_fields(*a, {}).code() == rtas::errc::stale_handle);
    CHECK(set.get(*a).code() == rtas::errc::stale_handle);
    CHECK(set.slot_of(*a) == 0xFFFFFFFFu);
    auto c = set.add({.mesh = 7, .transform = at(1.5f, 2, 3)}); // near a's build box: the refit stays good
    REQUIRE(c);
    CHECK(c->index == a->index); // the node is reused...
    CHECK(c->generation != a->generation);
    CHECK_FALSE(set.contains(*a)); // ...but the old handle never names the new instance
    CHECK(set.set_transform(*a, at(0, 0, 0)).code() == rtas::errc::stale_handle);
    CHECK(set.get(*c)->transform.m[0][3] == 1.5f);
    CHECK(set.slots() == 2); // c took a's dead slot: no growth, so an update
    CHECK(set.next_decision().action == rtas::build_action::update);
    CHECK(set.remove(rtas::instance_handle{}).code() == rtas::errc::stale_handle);
}

TEST_CASE("bad placements are rejected and leave the set unchanged") {
    rtas::instance_set set;
    rtas::transform3x4 nan = at(0, 0, 0);
    nan.m[1][1] = std::numeric_limits<float>::quiet_NaN();
    CHECK(set.add({.mesh = 1, .transform = nan}).code() == rtas::errc::non_finite_transform);
    CHECK(set.add({.mesh = 1, .fields = {.custom_index = 1u << 24}}).code() == rtas::errc::out_of_range);
    CHECK(set.add({.mesh = 1, .fields = {.sbt_offset = 1u << 24}}).code() == rtas::errc::out_of_range);
    CHECK(set.add({.mesh = 1, .fields = {.mask = 256}}).code() == rtas::errc::out_of_range);
    CHECK(set.add({.mesh = 1, .fields = {.flags = 256}}).code() == rtas::errc::out_of_range);
    CHECK(set.size() == 0);
    CHECK(set.slots() == 0);
    CHECK(set.mesh_instances(1) == 0);
    auto h = set.add({.mesh = 1, .fields = {.custom_index = (1u << 24) - 1}});
    REQUIRE(h);
    CHECK(set.set_transform(*h, nan).code() == rtas::errc::non_finite_transform);
    CHECK(set.set_fields(*h, {.mask = 300}).code() == rtas::errc::out_of_range);
    CHECK(set.get(*h)->fields.custom_index == (1u << 24) - 1);
    CHECK(set.on_blas_ready(1, 0).code() == rtas::errc::invalid_argument);
    CHECK(set.collect(5));
    CHECK(set.collect(5).code() == rtas::errc::out_of_order);
    CHECK(set.collect(4).code() == rtas::errc::out_of_order);
}

TEST_CASE("dirty runs: only changed records, coalesced, 64 bytes each") {
    rtas::instance_set set({.hole_address = hole});
    REQUIRE(set.on_blas_ready(1, 0x1000));
    std::vector<rtas::instance_handle> hs;
    for (int i = 0; i < 300; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(i), 0, 0)}));
    REQUIRE(set.collect(1)->decision.action == rtas::build_action::rebuild);
    // Slots follow Morton order of x here, i.e. the order of i: move slots 10..19, 40, 299.
    std::vector<std::uint32_t> moved;
    for (auto h : hs) {
        const std::uint32_t s = set.slot_of(h);
        if ((s >= 10 && s < 20) || s == 40 || s == 299) {
            REQUIRE(set.set_transform(h, at(float(s), 1, 0)));
            moved.push_back(s);
        }
    }
    REQUIRE(moved.size() == 12);
    // Setting the same transform again changes nothing.
    REQUIRE(set.set_transform(hs[0], set.get(hs[0])->transform));
    CHECK(set.dirty_records() == 12);
    auto p = set.collect(2);
    REQUIRE(p);
    CHECK(p->decision.action == rtas::build_action::update);
    CHECK(p->records == 12);
    CHECK(p->bytes == 12 * 64);
    REQUIRE(p->ranges.size() == 3);
    CHECK(p->ranges[0].first == 10);
    CHECK(p->ranges[0].count == 10);
    CHECK(p->ranges[1].first == 40);
    CHECK(p->ranges[1].count == 1);
    CHECK(p->ranges[2].first == 299);
    CHECK(p->ranges[2].count == 1);
    std::vector<rtas::instance_record> seg(12);
    CHECK(set.stage(seg) == 12);
    CHECK(same(seg[0], set.records()[10]));
    CHECK(same(seg[10], set.records()[40]));
    CHECK(same(seg[11], set.records()[299]));
    CHECK(set.stats().bytes_uploaded == (300 + 12) * 64);
    // Add then remove within one frame: the new slot is dropped again, nothing to do.
    auto t = set.add({.mesh = 1});
    REQUIRE(set.remove(*t));
    CHECK(set.slots() == 300);
    CHECK(set.collect(3)->decision.action == rtas::build_action::none);
}

TEST_CASE_TEMPLATE("persistent buffer through staging: every executed frame sees exactly the set's records", F_, std::integral_constant<std::uint32_t, 2>,
                   std::integral_constant<std::uint32_t, 3>) {
    constexpr std::uint32_t F = F_::value;
    rtas::instance_set set({.hole_address = hole});
    gpu_sim gpu(F);
    plan_checker pc;
    std::vector<rtas::instance_handle> hs;
    for (std::uint64_t m = 1; m <= 4; ++m) REQUIRE(set.on_blas_ready(m, m << 12));
    for (int i = 0; i < 64; ++i) hs.push_back(*set.add({.mesh = std::uint64_t(i % 4 + 1), .transform = at(float(i), 0, 0)}));
    std::uint64_t frame = 0;
    auto run = [&] {
        auto p = set.collect(++frame);
        REQUIRE(p);
        pc.check(set, *p);
        gpu.submit(frame, set, *p);
        return p->decision.action;
    };
    CHECK(run() == rtas::build_action::rebuild);
    // One instance moves per frame: each frame uploads one record, whatever F is.
    for (int f = 0; f < 10; ++f) {
        REQUIRE(set.set_transform(hs[std::size_t(f)], at(float(f), 2, 0)));
        CHECK(run() == rtas::build_action::update);
        CHECK(set.last_plan().records == 1);
    }
    CHECK(run() == rtas::build_action::none);
    // A frame abandoned after its collect: its copies never run; the next collect rebuilds and sends everything.
    REQUIRE(set.set_transform(hs[20], at(5, 5, 5)));
    CHECK(run() == rtas::build_action::update);
    gpu.drop_newest();
    set.abandon();
    CHECK(run() == rtas::build_action::rebuild);
    CHECK(set.last_plan().records == set.slots());
    gpu.drain();
    CHECK(gpu.mismatches == 0);
    CHECK(pc.flips == 0);
    CHECK(gpu.executed == frame - 1);
}

TEST_CASE("mesh events: ready, address change and gone rewrite exactly that mesh's instances") {
    rtas::instance_set set({.hole_address = hole});
    std::vector<rtas::instance_handle> a, b;
    for (int i = 0; i < 5; ++i) a.push_back(*set.add({.mesh = 100, .transform = at(float(i), 0, 0)}));
    for (int i = 0; i < 3; ++i) b.push_back(*set.add({.mesh = 200, .transform = at(float(i), 9, 0)}));
    CHECK(set.mesh_instances(100) == 5);
    CHECK(set.mesh_instances(200) == 3);
    REQUIRE(set.on_blas_ready(200, 0x2000));
    REQUIRE(set.collect(1));
    for (auto h : a) CHECK(is_hole_record(set.records()[set.slot_of(h)], hole));
    for (auto h : b) CHECK(set.records()[set.slot_of(h)].blas_address == 0x2000);

    REQUIRE(set.on_blas_ready(100, 0x1000)); // built: a's instances appear
    CHECK(set.dirty_records() == 5);
    REQUIRE(set.collect(2)->decision.action == rtas::build_action::update);
    for (auto h : a) CHECK(same(set.records()[set.slot_of(h)], active_record(set.get(h)->transform, {}, 0x1000)));

    REQUIRE(set.on_blas_ready(100, 0x1000)); // the same again: nothing
    CHECK(set.dirty_records() == 0);
    REQUIRE(set.on_blas_ready(100, 0x1800)); // compacted: every instance of 100 gets the new address
    CHECK(set.dirty_records() == 5);
    REQUIRE(set.collect(3)->decision.action == rtas::build_action::update);
    for (auto h : a) CHECK(set.records()[set.slot_of(h)].blas_address == 0x1800);

    set.on_blas_gone(200); // evicted: its instances are holes this frame, never the freed address
    CHECK(set.dirty_records() == 3);
    auto p = set.collect(4);
    CHECK(p->decision.action == rtas::build_action::update); // holes stay degenerate instances: still an update
    for (auto h : b) CHECK(is_hole_record(set.records()[set.slot_of(h)], hole));
    for (const auto& r : set.records()) CHECK(r.blas_address != 0x2000);
    CHECK_FALSE(set.mesh_ready(200));
    set.on_blas_gone(999); // unknown mesh: nothing
    CHECK(set.dirty_records() == 0);
    // Ready before any instance: a later add is active at once.
    REQUIRE(set.on_blas_ready(300, 0x3000));
    auto c = set.add({.mesh = 300});
    CHECK(set.records()[set.slot_of(*c)].blas_address == 0x3000);
    CHECK(set.stats().mesh_events == 5);
}

TEST_CASE("remove_mesh: every instance of one mesh goes, its handles go stale, the others stay") {
    rtas::instance_set set({.hole_address = hole});
    std::vector<rtas::instance_handle> a, b;
    for (int i = 0; i < 4; ++i) a.push_back(*set.add({.mesh = 100, .transform = at(float(i), 0, 0)}));
    for (int i = 0; i < 2; ++i) b.push_back(*set.add({.mesh = 200, .transform = at(float(i), 9, 0)}));
    REQUIRE(set.on_blas_ready(100, 0x1000));
    REQUIRE(set.on_blas_ready(200, 0x2000));
    REQUIRE(set.collect(1));
    CHECK(set.remove_mesh(100) == 4);
    CHECK(set.size() == 2);
    CHECK(set.mesh_instances(100) == 0);
    for (auto h : a) CHECK_FALSE(set.contains(h));
    for (auto h : b) CHECK(set.contains(h));
    auto p = set.collect(2); // the four slots are dead holes: an update, never the removed mesh's address
    REQUIRE(p);
    CHECK(p->decision.action != rtas::build_action::none);
    for (const auto& r : set.records()) CHECK(r.blas_address != 0x1000);
    CHECK(set.remove_mesh(100) == 0); // nothing left
    CHECK(set.remove_mesh(999) == 0); // unknown
    // Built again under the same key: no instance of the old placements comes back.
    REQUIRE(set.on_blas_ready(100, 0x1800));
    CHECK(set.dirty_records() == 0);
    REQUIRE(set.collect(3));
    for (const auto& r : set.records()) CHECK(r.blas_address != 0x1800);
}

TEST_CASE("on_blas_refit: a BLAS refit in place marks its mesh's active instances changed, records unchanged") {
    rtas::instance_set set({.hole_address = hole});
    std::vector<rtas::instance_handle> a;
    for (int i = 0; i < 4; ++i) a.push_back(*set.add({.mesh = 100, .transform = at(float(i), 0, 0)}));
    auto other = set.add({.mesh = 200, .transform = at(0, 5, 0)});
    REQUIRE(other);
    set.on_blas_refit(100); // not ready yet: nothing to refit
    CHECK(set.dirty_records() == 5);
    REQUIRE(set.on_blas_ready(100, 0x1000));
    REQUIRE(set.on_blas_ready(200, 0x2000));
    REQUIRE(set.collect(1));
    CHECK(set.collect(2)->decision.action == rtas::build_action::none);
    const std::vector<rtas::instance_record> before(set.records().begin(), set.records().end());
    set.on_blas_refit(100);
    CHECK(set.dirty_records() == 4);
    const auto p = set.collect(3);
    CHECK(p->decision.action == rtas::build_action::update); // the TLAS is refit over the BLAS's new bounds
    CHECK(p->records == 4);
    for (std::size_t i = 0; i < before.size(); ++i) CHECK(same(set.records()[i], before[i]));
    set.on_blas_refit(999); // unknown mesh: nothing
    CHECK(set.dirty_records() == 0);
}

TEST_CASE("mesh keys may be blas_handles") {
    rtas::basic_instance_set<rtas::blas_handle> set({.hole_address = hole});
    const rtas::blas_handle m1{3, 1}, m2{3, 2}; // one cache slot, two generations: two meshes
    auto a = set.add({.mesh = m1});
    auto b = set.add({.mesh = m2});
    REQUIRE(set.on_blas_ready(m2, 0x2000));
    CHECK(set.records()[set.slot_of(*a)].blas_address == hole);
    CHECK(set.records()[set.slot_of(*b)].blas_address == 0x2000);
    CHECK(set.get(*a)->mesh == m1);
}

TEST_CASE("rebuild: dead holes compacted away, Morton order restored, handles follow their instances") {
    rtas::instance_set set({.hole_address = hole, .policy = {.max_hole_fraction = 0.25}});
    REQUIRE(set.on_blas_ready(1, 0x1000));
    std::vector<rtas::instance_handle> hs;
    std::map<std::uint32_t, rtas::transform3x4> placed; // by handle index
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> pos(-100, 100);
    for (int i = 0; i < 400; ++i) {
        const rtas::transform3x4 t = turned(pos(rng), pos(rng), pos(rng), float(i));
        hs.push_back(*set.add({.mesh = 1, .transform = t}));
        placed[hs.back().index] = t;
    }
    REQUIRE(set.collect(1)->decision.action == rtas::build_action::rebuild);
    // Remove 25% exactly: holes stay, still an update.
    std::vector<rtas::instance_handle> kept;
    for (std::size_t i = 0; i < hs.size(); ++i) {
        if (i % 4 == 0) REQUIRE(set.remove(hs[i]));
        else kept.push_back(hs[i]);
    }
    CHECK(set.status().dead_holes == 100);
    auto p = set.collect(2);
    CHECK(p->decision.action == rtas::build_action::update);
    CHECK(p->count == 400);
    CHECK(p->records == 100);
    std::size_t holes = 0;
    for (const auto& r : set.records()) holes += is_hole_record(r, hole);
    CHECK(holes == 100);
    // One more: past the fraction, rebuild; the holes are gone.
    REQUIRE(set.remove(kept.back()));
    kept.pop_back();
    p = set.collect(3);
    CHECK(p->decision == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::holes});
    CHECK(p->count == 299);
    CHECK(set.slots() == 299);
    CHECK(set.status().dead_holes == 0);
    for (const auto& r : set.records()) CHECK(r.blas_address == 0x1000);
    // Each surviving handle still names its own placement, at its new slot; slots are a permutation.
    std::vector<bool> seen(299, false);
    for (auto h : kept) {
        const std::uint32_t s = set.slot_of(h);
        REQUIRE(s < 299);
        CHECK_FALSE(seen[s]);
        seen[s] = true;
        CHECK(same(set.records()[s], active_record(placed.at(h.index), {}, 0x1000)));
        CHECK(same(set.get(h)->transform, placed.at(h.index)));
    }
    // Morton order: codes over the records' translations do not decrease along the slots.
    float lo[3] = {1e30f, 1e30f, 1e30f}, hi[3] = {-1e30f, -1e30f, -1e30f};
    for (const auto& r : set.records())
        for (int a = 0; a < 3; ++a) {
            lo[a] = std::min(lo[a], r.transform.m[a][3]);
            hi[a] = std::max(hi[a], r.transform.m[a][3]);
        }
    std::uint64_t prev = 0;
    for (const auto& r : set.records()) {
        std::uint32_t q[3];
        for (int a = 0; a < 3; ++a)
            q[a] = std::uint32_t((double(r.transform.m[a][3]) - lo[a]) * (double((1u << 21) - 1) / (double(hi[a]) - lo[a])));
        const std::uint64_t code = rtas::detail::morton3(q[0], q[1], q[2]);
        CHECK(code >= prev);
        prev = code;
    }
}

TEST_CASE("decide: every rule, in order") {
    const rtas::update_policy pol{.max_hole_fraction = 0.25, .max_growth = 1.0, .max_updates = 4};
    rtas::instance_set_status s{.built = true, .slots = 100, .built_slots = 100, .dirty = 1, .built_extent = 10};
    using A = rtas::build_action;
    using R = rtas::build_reason;
    CHECK(rtas::decide(pol, s) == rtas::build_decision{A::update, R::changed});
    auto t = s;
    t.dirty = 0;
    CHECK(rtas::decide(pol, t) == rtas::build_decision{A::none, R::unchanged});
    t = s;
    t.built = false;
    CHECK(rtas::decide(pol, t) == rtas::build_decision{A::rebuild, R::first_build});
    t = s;
    t.rebuild_requested = true;
    CHECK(rtas::decide(pol, t) == rtas::build_decision{A::rebuild, R::requested});
    t = s;
    t.slots = 101;
    t.dirty = 0;
    CHECK(rtas::decide(pol, t) == rtas::build_decision{A::rebuild, R::count_grew});
    t = s;
    t.activity_flips = 1;
    CHECK(rtas::decide(pol, t).action == A::update); // holes are degenerate (hole_address set): legal
    t.inactive_holes = true;
    CHECK(rtas::decide(pol, t) == rtas::build_decision{A::rebuild, R::activity_changed});
    // The threshold rules: at the limit an update, one step past it a rebuild that names the rule.
    using status = rtas::instance_set_status;
    struct threshold {
        void (*set)(status&, double);
        double at, past;
        R reason;
    };
    const threshold rules[] = {
        {[](status& u, double v) { u.dead_holes = std::uint32_t(v); }, 25, 26, R::holes},  // 0.25 of 100 built
        {[](status& u, double v) { u.growth = v; }, 10, 10.5, R::degraded},                // 1.0 x the extent
        {[](status& u, double v) { u.updates = std::uint32_t(v); }, 3, 4, R::update_limit}, // max_updates 4
    };
    for (const threshold& rule : rules) {
        CAPTURE(rtas::to_string(rule.reason));
        t = s;
        rule.set(t, rule.at);
        CHECK(rtas::decide(pol, t).action == A::update);
        rule.set(t, rule.past);
        CHECK(rtas::decide(pol, t) == rtas::build_decision{A::rebuild, rule.reason});
    }
    CHECK(rtas::decide({}, t).action == A::update); // default: no update limit (t: 4 updates, the last rule's)
    CHECK(std::string(rtas::to_string(R::degraded)) == "degraded");
}

TEST_CASE("refit quality: moving boxes far from where they were built forces a rebuild") {
    rtas::instance_set set({.hole_address = hole, .policy = {.max_growth = 1.0}});
    rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    REQUIRE(set.on_blas_ready(1, 0x1000, unit));
    std::vector<rtas::instance_handle> hs;
    for (int i = 0; i < 10; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(4 * i), 0, 0)}));
    REQUIRE(set.collect(1));
    // Built extent: 10 boxes of half-perimeter 6 plus the scene box (38 + 2 + 2) = 102.
    CHECK(set.status().built_extent == doctest::Approx(102.0));
    // One box moves 10 along x: its joined box grows by 10.
    REQUIRE(set.set_transform(hs[0], at(-10, 0, 0)));
    CHECK(set.status().growth == doctest::Approx(10.0));
    CHECK(set.collect(2)->decision.action == rtas::build_action::update);
    // Moving it back shrinks the growth again (it is measured against the build, not accumulated).
    REQUIRE(set.set_transform(hs[0], at(0, 0, 0)));
    CHECK(set.status().growth == doctest::Approx(0.0));
    // Far moves: past 102, rebuild.
    REQUIRE(set.set_transform(hs[1], at(4, 60, 0)));
    REQUIRE(set.set_transform(hs[2], at(8, -50, 0)));
    CHECK(set.status().growth == doctest::Approx(110.0));
    auto p = set.collect(3);
    CHECK(p->decision == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::degraded});
    CHECK(set.status().growth == 0.0);
    // A scaled, rotated placement: the world box of a 90-degree rotation about z with scale 2.
    rtas::transform3x4 rot{{{0, -2, 0, 0}, {2, 0, 0, 0}, {0, 0, 2, 0}}};
    REQUIRE(set.set_transform(hs[3], rot));
    // hs[3] was built at (12, 0, 0) with half-perimeter 6; now a 4x4x4 box at the origin: joined 15 + 4 + 4 = 23.
    CHECK(set.status().growth == doctest::Approx(23.0 - 6.0));
}

TEST_CASE("set_mesh_bounds: boxes known before the BLAS; on_blas_ready without bounds keeps them") {
    // Ten placements on a line, all moved 0.25 along z: with the mesh's unit box known, the growth is small against
    // the built extent (an update); as points the same motion is all growth (a rebuild).
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    auto frame_after_small_motion = [&](bool give_bounds) {
        rtas::instance_set set({.hole_address = hole, .policy = {.max_growth = 1.0}});
        if (give_bounds) set.set_mesh_bounds(1, unit);
        std::vector<rtas::instance_handle> hs;
        for (int i = 0; i < 10; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(4 * i), 0, 0)}));
        REQUIRE(set.on_blas_ready(1, 0x1000)); // the manager's event carries no bounds
        REQUIRE(set.collect(1)->decision.action == rtas::build_action::rebuild); // the first build
        for (int i = 0; i < 10; ++i) REQUIRE(set.set_transform(hs[std::size_t(i)], at(float(4 * i), 0, 0.25f)));
        const double growth = set.status().growth, extent = set.status().built_extent;
        return std::tuple{set.collect(2)->decision, growth, extent};
    };
    const auto [with_box, growth_box, extent_box] = frame_after_small_motion(true);
    CHECK(extent_box == doctest::Approx(10 * 6.0 + (38 + 2 + 2))); // ten boxes of half-perimeter 6 + the scene box
    CHECK(growth_box == doctest::Approx(10 * 0.25));
    CHECK(with_box.action == rtas::build_action::update);
    const auto [as_points, growth_pts, extent_pts] = frame_after_small_motion(false);
    CHECK(extent_pts == doctest::Approx(36.0)); // the scene box of the points only
    CHECK(growth_pts == doctest::Approx(10 * 0.25));
    CHECK(as_points.action == rtas::build_action::update); // 2.5 < 36: still an update at this scale...
    // ...but at a thousand placements the points' growth passes their scene box while boxes stay far below theirs.
    auto many = [&](bool give_bounds) {
        rtas::instance_set set({.hole_address = hole, .policy = {.max_growth = 1.0}});
        if (give_bounds) set.set_mesh_bounds(1, unit);
        std::vector<rtas::instance_handle> hs;
        for (int i = 0; i < 1000; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(4 * (i % 10)), float(4 * (i / 10 % 10)), float(4 * (i / 100)))}));
        REQUIRE(set.on_blas_ready(1, 0x1000));
        REQUIRE(set.collect(1));
        for (int i = 0; i < 1000; ++i)
            REQUIRE(set.set_transform(hs[std::size_t(i)], at(float(4 * (i % 10)), float(4 * (i / 10 % 10)), float(4 * (i / 100)) + 0.25f)));
        return set.collect(2)->decision;
    };
    CHECK(many(true).action == rtas::build_action::update);
    CHECK(many(false) == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::degraded});
    // A new box is what the next move is measured with; the records (which hold no box) are not uploaded again.
    rtas::instance_set set({.hole_address = hole});
    set.set_mesh_bounds(7, unit);
    auto h = *set.add({.mesh = 7, .transform = at(0, 0, 0)});
    REQUIRE(set.on_blas_ready(7, 0x2000));
    REQUIRE(set.collect(1));
    set.set_mesh_bounds(7, rtas::aabb{{0, 0, 0}, {2, 2, 2}});
    CHECK(set.collect(2)->decision.action == rtas::build_action::none);
    REQUIRE(set.set_transform(h, at(0, 0, 0.5f)));
    // Built as [-1,1]^3 (half-perimeter 6); now [0,2]^2 x [0.5,2.5], joined [-1,2]^2 x [-1,2.5]: 9.5. With the old
    // unit box the same move would join to [-1,1]^2 x [-1,1.5]: 6.5.
    CHECK(set.status().growth == doctest::Approx(9.5 - 6.0));
}

TEST_CASE("non-finite mesh bounds are unknown: an unbounded mesh's instances count as points, the degraded rule holds") {
    // A hundred unit boxes on a line and one instance of mesh 2, told as unbounded ({-inf, +inf}, a skybox's box),
    // NaN, or not told at all (the reference). Every route leaves mesh 2 unknown: the same finite extent, and moving
    // the hundred far away is a rebuild for degraded quality.
    constexpr float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    const rtas::aabb unbounded{{-inf, -inf, -inf}, {inf, inf, inf}};
    const rtas::aabb half_nan{{nan, 0, 0}, {1, 1, 1}};
    enum class route { untold, ready_unbounded, ready_nan, bounds_unbounded, add_with_state_nan, known_then_unbounded };
    auto run = [&](route how) {
        rtas::instance_set set({.hole_address = hole, .policy = {.max_hole_fraction = 1.0, .max_growth = 1.0}});
        REQUIRE(set.on_blas_ready(1, 0x1000, unit));
        std::vector<rtas::instance_handle> hs;
        for (int i = 0; i < 100; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(i), 0, 0)}));
        const rtas::placement sky{.mesh = 2, .transform = at(3, 4, 5)};
        switch (how) {
        case route::untold: REQUIRE(set.on_blas_ready(2, 0x2000)); REQUIRE(set.add(sky)); break;
        case route::ready_unbounded: REQUIRE(set.on_blas_ready(2, 0x2000, unbounded)); REQUIRE(set.add(sky)); break;
        case route::ready_nan: REQUIRE(set.on_blas_ready(2, 0x2000, half_nan)); REQUIRE(set.add(sky)); break;
        case route::bounds_unbounded:
            set.set_mesh_bounds(2, unbounded);
            REQUIRE(set.on_blas_ready(2, 0x2000));
            REQUIRE(set.add(sky));
            break;
        case route::add_with_state_nan: REQUIRE(set.add(sky, {.address = 0x2000, .bounds = half_nan})); break;
        case route::known_then_unbounded: // a known box is forgotten when the mesh is then told unbounded
            REQUIRE(set.on_blas_ready(2, 0x2000, unit));
            REQUIRE(set.add(sky));
            REQUIRE(set.on_blas_ready(2, 0x2000, unbounded));
            break;
        }
        REQUIRE(set.collect(1)->decision.reason == rtas::build_reason::first_build);
        const double extent = set.status().built_extent;
        for (int i = 0; i < 100; ++i) REQUIRE(set.set_transform(hs[std::size_t(i)], at(float(i) + 1000, 500, 500)));
        return std::tuple{extent, set.status().growth, set.next_decision()};
    };
    const auto [extent, growth, decision] = run(route::untold);
    // 100 boxes of half-perimeter 6 and a point, in a scene box of 101 x 5 x 6 (the point at (3, 4, 5)).
    CHECK(extent == doctest::Approx(100 * 6.0 + (101 + 5 + 6)));
    CHECK(decision == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::degraded});
    for (const route how : {route::ready_unbounded, route::ready_nan, route::bounds_unbounded, route::add_with_state_nan,
                            route::known_then_unbounded}) {
        CAPTURE(int(how));
        const auto [e, g, d] = run(how);
        CHECK(std::isfinite(e));
        CHECK(e == extent);
        CHECK(g == growth);
        CHECK(d == decision);
    }
    // The rule's own test of a box: known exactly when not empty and every bound finite.
    CHECK(rtas::detail::known(unit));
    CHECK_FALSE(rtas::detail::known(rtas::aabb{}));
    CHECK_FALSE(rtas::detail::known(unbounded));
    CHECK_FALSE(rtas::detail::known(half_nan));
    CHECK_FALSE(rtas::detail::known(rtas::aabb{{0, 0, 0}, {1, 1, inf}}));
    const rtas::detail::centred_box none = rtas::detail::centred(unbounded);
    for (int i = 0; i < 3; ++i) CHECK((none.c[i] == 0.0f && none.e[i] == 0.0f));
}

TEST_CASE("a huge finite transform: growth and extent stay finite (capped at measure_limit), never inf or NaN") {
    rtas::instance_set set({.hole_address = hole, .policy = {.max_growth = 1.0}});
    REQUIRE(set.on_blas_ready(1, 0x1000, rtas::aabb{{-1, -1, -1}, {1, 1, 1}}));
    std::vector<rtas::instance_handle> hs;
    for (int i = 0; i < 10; ++i) hs.push_back(*set.add({.mesh = 1, .transform = at(float(i), 0, 0)}));
    REQUIRE(set.collect(1));
    rtas::transform3x4 big = at(0, 0, 0);
    big.m[0][0] = big.m[1][1] = big.m[2][2] = 3e38f; // finite, so accepted; its box's measures overflow float
    REQUIRE(set.set_transform(hs[0], big));
    CHECK(set.status().growth == double(rtas::detail::measure_limit));
    CHECK(set.next_decision() == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::degraded});
    REQUIRE(set.collect(2)->decision.action == rtas::build_action::rebuild);
    CHECK(std::isfinite(set.status().built_extent));
    CHECK(set.status().built_extent >= double(rtas::detail::measure_limit));
    // Moving it back and the others about: every sum stays finite (an infinite growth would turn NaN here).
    REQUIRE(set.set_transform(hs[0], at(0, 0, 0)));
    for (std::uint64_t f = 3; f < 6; ++f) {
        for (int i = 1; i < 10; ++i) REQUIRE(set.set_transform(hs[std::size_t(i)], at(float(i) * 1000 + float(f), 1e4f, 0)));
        CHECK(std::isfinite(set.status().growth));
        CHECK(std::isfinite(set.status().built_extent));
        REQUIRE(set.collect(f));
    }
    // The measures themselves: an overflowing growth or half-perimeter counts as measure_limit, NaN too.
    const rtas::detail::centred_box unit{{0, 0, 0}, {1, 1, 1}};
    CHECK(rtas::detail::growth_at(big, unit, unit) == rtas::detail::measure_limit);
    constexpr float inf = std::numeric_limits<float>::infinity();
    const rtas::detail::centred_box infinite{{0, 0, 0}, {inf, inf, inf}};
    CHECK(rtas::detail::box_growth(infinite, infinite) == rtas::detail::measure_limit); // inf - inf: NaN
    CHECK(rtas::detail::half_perimeter(rtas::aabb{{-inf, 0, 0}, {inf, 1, 1}}) == double(rtas::detail::measure_limit));
}

TEST_CASE("on_blas_ready with a new box at the same address re-measures its instances' growth at once, uploads nothing") {
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}}, tenfold{{-10, -10, -10}, {10, 10, 10}};
    rtas::instance_set set({.hole_address = hole});
    REQUIRE(set.on_blas_ready(1, 0x1000, unit));
    auto h = *set.add({.mesh = 1, .transform = at(0, 0, 0)});
    auto other = *set.add({.mesh = 2, .transform = at(50, 0, 0)}); // another mesh: untouched by mesh 1's event
    REQUIRE(set.on_blas_ready(2, 0x2000, unit));
    REQUIRE(set.collect(1));
    REQUIRE(set.set_transform(h, at(0.5f, 0, 0)));
    REQUIRE(set.set_transform(other, at(50.25f, 0, 0)));
    CHECK(set.status().growth == doctest::Approx(0.5 + 0.25));
    const std::vector<rtas::instance_record> before(set.records().begin(), set.records().end());
    const std::size_t dirty = set.dirty_records();
    const std::uint64_t events = set.stats().mesh_events;
    REQUIRE(set.on_blas_ready(1, 0x1000, tenfold));
    // Built as [-1,1]^3; now [-9.5,10.5] x [-10,10]^2, joined 20 + 20 + 20 = 60 against 6 at the build.
    CHECK(set.status().growth == doctest::Approx((60.0 - 6.0) + 0.25));
    CHECK(set.stats().mesh_events == events + 1);
    CHECK(set.dirty_records() == dirty);
    REQUIRE(set.records().size() == before.size());
    for (std::size_t s = 0; s < before.size(); ++s) CHECK(same(set.records()[s], before[s]));
    // The same box again is no event; the next move is measured with the new box, as the re-measure was.
    REQUIRE(set.on_blas_ready(1, 0x1000, tenfold));
    CHECK(set.stats().mesh_events == events + 1);
    REQUIRE(set.set_transform(h, at(0.5f, 0, 0.5f)));
    CHECK(set.status().growth == doctest::Approx((60.0 - 6.0) + 0.25)); // z: [-9.5,10.5], still 20
}

TEST_CASE("hole_address 0: holes are inactive, so any activity change rebuilds; with a hole BLAS it updates") {
    rtas::instance_set set; // hole_address 0
    REQUIRE(set.on_blas_ready(1, 0x1000));
    auto a = set.add({.mesh = 1});
    auto b = set.add({.mesh = 2, .transform = at(1, 0, 0)}); // not ready: inactive
    REQUIRE(set.collect(1));
    CHECK(set.records()[set.slot_of(*b)].blas_address == 0);
    REQUIRE(set.on_blas_ready(2, 0x2000)); // inactive -> active: illegal as an update (VUID-03663)
    CHECK(set.status().activity_flips == 1);
    CHECK(set.collect(2)->decision == rtas::build_decision{rtas::build_action::rebuild, rtas::build_reason::activity_changed});
    REQUIRE(set.remove(*a)); // active -> inactive (VUID-03664)
    CHECK(set.collect(3)->decision.reason == rtas::build_reason::activity_changed);
    set.set_hole_address(hole);
    auto c = set.add({.mesh = 3}); // a hole with the hole BLAS: active
    CHECK(set.records()[set.slot_of(*c)].blas_address == hole);
    REQUIRE(set.collect(4)->decision.action == rtas::build_action::rebuild); // count grew
    REQUIRE(set.on_blas_ready(3, 0x3000));
    CHECK(set.collect(5)->decision.action == rtas::build_action::update);
}

TEST_CASE("steady frames allocate nothing: moves, field changes, mesh events, collect and stage") {
    rtas::instance_set set({.initial_capacity = 20000, .hole_address = hole, .policy = {.max_growth = 1e9}});
    for (std::uint64_t m = 1; m <= 10; ++m) REQUIRE(set.on_blas_ready(m, m << 12));
    std::vector<rtas::instance_handle> hs;
    for (int i = 0; i < 20000; ++i)
        hs.push_back(*set.add({.mesh = std::uint64_t(i % 10 + 1), .transform = at(float(i % 200), float(i / 200), 0)}));
    std::vector<rtas::instance_record> staging(20000);
    std::uint64_t frame = 0;
    auto step = [&](int k) {
        for (int i = 0; i < 200; ++i)
            (void)set.set_transform(hs[std::size_t((i * 97 + k * 13) % 20000)], at(float(k), float(i), 1));
        (void)set.set_fields(hs[std::size_t(k % 20000)], {.mask = std::uint32_t(k % 255 + 1)});
        if (k % 7 == 0) (void)set.on_blas_ready(std::uint64_t(k % 10 + 1), std::uint64_t(k + 1) << 20);
        if (k % 11 == 0) set.on_blas_gone(std::uint64_t(k % 10 + 1));
        if (k % 5 == 0) { // churn: a remove and an add (taking the dead slot)
            const std::size_t j = std::size_t(k * 31 % 20000);
            (void)set.remove(hs[j]);
            hs[j] = *set.add({.mesh = 3, .transform = at(0, 0, float(k))});
        }
        auto p = set.collect(++frame);
        REQUIRE(p);
        (void)set.stage(staging);
    };
    for (int k = 0; k < 20; ++k) step(k); // warm-up: scratch reaches its peak
    const std::size_t before = test::allocations;
    for (int k = 20; k < 120; ++k) step(k);
    CHECK(test::allocations == before);
    CHECK(set.stats().updates > 50);
}

#if defined(__SANITIZE_ADDRESS__)
constexpr bool sanitized_build = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr bool sanitized_build = true;
#else
constexpr bool sanitized_build = false;
#endif
#else
constexpr bool sanitized_build = false;
#endif

TEST_CASE("model: 10^5 random operations against a naive reference, checked after every frame") {
    struct ref_instance {
        std::uint64_t mesh;
        rtas::transform3x4 transform;
        rtas::instance_fields fields;
    };
    struct ref_mesh {
        bool ready = false;
        std::uint64_t address = 0;
    };
    for (const std::uint64_t hole_address : {hole, std::uint64_t(0)}) {
        for (const std::uint32_t F : {2u, 3u}) {
            CAPTURE(hole_address);
            CAPTURE(F);
            rtas::instance_set set({.hole_address = hole_address, .policy = {.max_hole_fraction = 0.2, .max_growth = 0.5}});
            gpu_sim gpu(F);
            plan_checker pc;
            std::map<std::uint64_t, ref_instance> ref; // live instances by packed handle
            std::vector<rtas::instance_handle> live_list; // the live handles, for picking
            std::vector<rtas::instance_handle> dead;
            std::map<std::uint64_t, ref_mesh> meshes;
            std::mt19937_64 rng(0x5EED + F + (hole_address ? 1 : 0));
            auto pick = [&](std::size_t n) { return std::size_t(rng() % n); };
            std::uniform_real_distribution<float> pos(-50, 50);
            auto key = [](rtas::instance_handle h) { return std::uint64_t(h.generation) << 32 | h.index; };
            (void)key;
            std::uint64_t frame = 0;
            std::size_t collects = 0, updates = 0, rebuilds = 0, nones = 0;
            // The reference's view of one frame: every live instance at the slot the set reports holds its expected
            // record, every other slot a hole; then the simulated GPU compares its buffer against this frame's records.
            std::size_t bad_slots = 0; // the reference and the set disagree (checked once at the end)
            auto verify = [&] {
                const auto rec = set.records();
                std::vector<bool> owned(rec.size(), false);
                for (const auto& [k, ri] : ref) {
                    const std::uint32_t s = set.slot_of(rtas::instance_handle{std::uint32_t(k), std::uint32_t(k >> 32)});
                    if (s >= rec.size() || owned[s]) {
                        ++bad_slots;
                        continue;
                    }
                    owned[s] = true;
                    const ref_mesh& m = meshes[ri.mesh];
                    const bool ok = m.ready ? same(rec[s], active_record(ri.transform, ri.fields, m.address))
                                            : is_hole_record(rec[s], hole_address) &&
                                                  rec[s].transform.m[1][3] == ri.transform.m[1][3];
                    bad_slots += !ok;
                }
                for (std::size_t s = 0; s < rec.size(); ++s)
                    bad_slots += !owned[s] && !is_hole_record(rec[s], hole_address);
            };
            // 10^5 operations per configuration; under AddressSanitizer 10^5 over the four configurations together
            // (each operation there costs ~20x, and the suite must stay within its time).
            const int ops = sanitized_build ? 25000 : 100000;
            for (int op = 0; op < ops; ++op) {
                const std::size_t kind = pick(100);
                if (kind < 22 || ref.size() < 8) { // add
                    const std::uint64_t m = 1 + pick(12);
                    ref_instance ri{m, at(pos(rng), pos(rng), pos(rng)),
                                    {.mask = std::uint32_t(1 + pick(255)), .custom_index = std::uint32_t(pick(1u << 24))}};
                    rtas::result<rtas::instance_handle> h = rtas::instance_handle{};
                    if (pick(4) == 0) { // with the mesh's state, as the manager adds: mostly what the set knows
                        std::uint64_t address = meshes[m].ready ? meshes[m].address : 0;
                        if (pick(4) == 0) address = pick(2) ? (m << 24) + (1 + pick(1000)) * 256 : 0; // or news
                        h = set.add({.mesh = m, .transform = ri.transform, .fields = ri.fields},
                                    {.address = address, .bounds = rtas::aabb{{-1, -1, -1}, {1, 1, 1}}});
                        meshes[m] = {address != 0, address};
                    } else {
                        h = set.add({.mesh = m, .transform = ri.transform, .fields = ri.fields});
                    }
                    REQUIRE(h);
                    ref[key(*h)] = ri;
                    live_list.push_back(*h);
                } else if (kind < 42) { // remove
                    const std::size_t i = pick(live_list.size());
                    const auto h = live_list[i];
                    live_list[i] = live_list.back();
                    live_list.pop_back();
                    REQUIRE(set.remove(h));
                    ref.erase(key(h));
                    dead.push_back(h);
                } else if (kind < 68) { // move (turned too: a waiting instance must keep its whole transform)
                    auto h = live_list[pick(live_list.size())];
                    auto& ri = ref[key(h)];
                    const std::size_t how = pick(4);
                    ri.transform = how == 0   ? ri.transform
                                   : how == 1 ? turned(pos(rng), pos(rng), pos(rng), pos(rng) / 10.0f)
                                              : at(pos(rng), pos(rng), pos(rng));
                    REQUIRE(set.set_transform(h, ri.transform));
                } else if (kind < 69) { // move many at once: set_transforms, often all (the slot-order route)
                    std::vector<rtas::instance_handle> hs;
                    std::vector<rtas::transform3x4> ts;
                    const bool everything = pick(2) == 0;
                    for (auto h : live_list)
                        if (everything || pick(20) == 0) hs.push_back(h);
                    std::shuffle(hs.begin(), hs.end(), rng);
                    if (!hs.empty()) hs.push_back(hs[pick(hs.size())]); // a handle twice: its last transform wins
                    for (auto h : hs) {
                        auto& ri = ref.at(key(h));
                        if (pick(3) == 0) ri.transform = turned(ri.transform.m[0][3] + pos(rng) / 100.0f,
                                                                ri.transform.m[1][3], ri.transform.m[2][3],
                                                                pos(rng) / 100.0f);
                        ts.push_back(ri.transform);
                    }
                    REQUIRE(set.set_transforms(hs, ts));
                } else if (kind < 70) { // move many at once: set_all_transforms by handle index
                    const auto handles = set.handles();
                    std::vector<rtas::transform3x4> ts(handles.size());
                    for (std::size_t i = 0; i < handles.size(); ++i) {
                        if (!handles[i].valid()) {
                            ts[i] = at(1e6f, 1e6f, 1e6f); // no live instance there: ignored
                            continue;
                        }
                        auto& ri = ref.at(key(handles[i]));
                        // A third of them move a little (a whole scene in motion, refit quality mostly holding).
                        if (pick(3) == 0) ri.transform.m[0][3] += pos(rng) / 100.0f;
                        ts[i] = ri.transform;
                    }
                    REQUIRE(set.set_all_transforms(ts));
                } else if (kind < 76) { // fields
                    auto h = live_list[pick(live_list.size())];
                    auto& ri = ref[key(h)];
                    ri.fields = {.mask = std::uint32_t(pick(256)), .flags = std::uint32_t(pick(16)),
                                 .custom_index = std::uint32_t(pick(1u << 24)), .sbt_offset = std::uint32_t(pick(64))};
                    REQUIRE(set.set_fields(h, ri.fields));
                } else if (kind < 84) { // BLAS ready or moved
                    const std::uint64_t m = 1 + pick(12);
                    const std::uint64_t address = (m << 24) + (1 + pick(1000)) * 256;
                    REQUIRE(set.on_blas_ready(m, address, rtas::aabb{{-1, -1, -1}, {1, 1, 1}}));
                    meshes[m] = {true, address};
                } else if (kind < 88) { // BLAS gone
                    const std::uint64_t m = 1 + pick(12);
                    set.on_blas_gone(m);
                    meshes[m] = {};
                } else if (kind < 92 && !dead.empty()) { // stale handles are errors and change nothing
                    auto h = dead[pick(dead.size())];
                    const std::size_t dirty = set.dirty_records();
                    REQUIRE(set.set_transform(h, at(0, 0, 0)).code() == rtas::errc::stale_handle);
                    REQUIRE(set.remove(h).code() == rtas::errc::stale_handle);
                    REQUIRE(set.dirty_records() == dirty);
                } else { // end of frame
                    auto p = set.collect(++frame);
                    REQUIRE(p);
                    pc.check(set, *p);
                    verify();
                    gpu.submit(frame, set, *p);
                    ++collects;
                    updates += p->decision.action == rtas::build_action::update;
                    rebuilds += p->decision.action == rtas::build_action::rebuild;
                    if (pick(100) == 0) { // the engine drops this frame's command buffer
                        gpu.drop_newest();
                        set.abandon();
                        pc.has_build = false; // the next collect must rebuild: checked below
                        REQUIRE(set.next_decision().action == rtas::build_action::rebuild);
                    }
                    if (pick(8) == 0) { // a frame where nothing changes
                        auto q = set.collect(++frame);
                        REQUIRE(q);
                        pc.check(set, *q);
                        if (q->decision.action == rtas::build_action::none) ++nones;
                        gpu.submit(frame, set, *q);
                        ++collects;
                    }
                }
            }
            gpu.drain();
            CHECK(bad_slots == 0);
            CHECK(pc.flips == 0);
            CHECK(gpu.mismatches == 0);
            CHECK(collects > std::size_t(ops) / 20);
            if (hole_address != 0) CHECK(updates > collects / 4); // most frames refit
            CHECK(rebuilds > 10);          // and the rules do fire
            CHECK(nones > std::size_t(ops) / 1000);
            CHECK(set.size() == ref.size());
        }
    }
}

TEST_CASE("set_transforms: the same as one set_transform per pair; a bad pair changes nothing") {
    rtas::instance_set one({.hole_address = hole}), many({.hole_address = hole});
    std::vector<rtas::instance_handle> h1, h2;
    for (auto* s : {&one, &many}) REQUIRE(s->on_blas_ready(1, 0x1000));
    for (int i = 0; i < 100; ++i) {
        h1.push_back(*one.add({.mesh = 1, .transform = at(float(i), 0, 0)}));
        h2.push_back(*many.add({.mesh = 1, .transform = at(float(i), 0, 0)}));
    }
    REQUIRE(one.collect(1));
    REQUIRE(many.collect(1));
    std::vector<rtas::instance_handle> hs;
    std::vector<rtas::transform3x4> ts;
    for (int i = 0; i < 100; i += 3) {
        REQUIRE(one.set_transform(h1[std::size_t(i)], at(float(i), 1, 2)));
        hs.push_back(h2[std::size_t(i)]);
        ts.push_back(at(float(i), 1, 2));
    }
    REQUIRE(many.set_transforms(hs, ts));
    REQUIRE(one.dirty_records() == many.dirty_records());
    for (std::size_t s = 0; s < one.slots(); ++s) CHECK(same(one.records()[s], many.records()[s]));
    REQUIRE(many.collect(2));
    // A stale handle or a NaN anywhere: an error, nothing applied.
    REQUIRE(many.remove(h2[5]));
    hs = {h2[0], h2[1], h2[5]};
    ts = {at(7, 7, 7), at(7, 7, 7), at(7, 7, 7)};
    CHECK(many.set_transforms(hs, ts).code() == rtas::errc::stale_handle);
    ts[2].m[0][0] = std::numeric_limits<float>::infinity();
    hs[2] = h2[2];
    CHECK(many.set_transforms(hs, ts).code() == rtas::errc::non_finite_transform);
    CHECK(many.set_transforms(hs, std::span(ts).first(2)).code() == rtas::errc::invalid_argument);
    CHECK(many.dirty_records() == 1); // only the remove
    CHECK(many.get(h2[0])->transform.m[0][3] == 0.0f);
}

TEST_CASE("set_all_transforms: by handle index, the same as one set_transform each; bad input changes nothing") {
    rtas::instance_set one({.hole_address = hole}), all({.hole_address = hole});
    std::vector<rtas::instance_handle> h1, h2;
    // Removed instances leave invalid handles at their indices; the span keeps its size (the peak).
    fill_twins(one, all, h1, h2, 200, rtas::aabb{{-1, -1, -1}, {1, 1, 1}}, rtas::aabb{{0, 0, 0}, {1, 2, 3}}, [](int i) {
        return rtas::placement{.mesh = std::uint64_t(1 + i % 2), .transform = at(float(i), 0, 0)};
    });
    const auto handles = all.handles();
    REQUIRE(handles.size() == 200);
    for (std::size_t i = 0; i < handles.size(); ++i) {
        CHECK(handles[i].valid() == (i % 7 != 0));
        if (handles[i].valid()) CHECK(handles[i] == h2[i]);
    }
    // Every third instance moves (a rotation for some); the others get the transform they have.
    std::vector<rtas::transform3x4> ts(handles.size());
    for (std::size_t i = 0; i < ts.size(); ++i) {
        ts[i] = at(float(i), 0, 0);
        if (i % 3 == 0) ts[i] = i % 2 ? rtas::transform3x4{{{0, -1, 0, float(i)}, {1, 0, 0, 1}, {0, 0, 1, 2}}} : at(float(i), 1, 2);
        if (i % 7 == 0) ts[i].m[0][0] = std::numeric_limits<float>::quiet_NaN(); // dead index: not read
        else if (i % 3 == 0) REQUIRE(one.set_transform(h1[i], ts[i]));
    }
    REQUIRE(all.set_all_transforms(ts));
    CHECK(all.dirty_records() == one.dirty_records());
    CHECK(all.status().growth == doctest::Approx(one.status().growth));
    CHECK(all.status().growth > 0);
    for (std::uint32_t s = 0; s < one.slots(); ++s) CHECK(same(one.records()[s], all.records()[s]));
    for (std::size_t i = 0; i < ts.size(); ++i)
        if (i % 7 != 0) CHECK(std::memcmp(&all.get(h2[i])->transform, &ts[i], sizeof ts[i]) == 0);
    CHECK(all.collect(2)->records == one.collect(2)->records);
    // The same transforms again: nothing changes.
    REQUIRE(all.set_all_transforms(ts));
    CHECK(all.dirty_records() == 0);

    // Bad input: an error that names the problem, and nothing applied.
    std::vector<rtas::transform3x4> moved(ts);
    for (std::size_t i = 0; i < moved.size(); ++i)
        if (i % 7 != 0) moved[i] = at(float(i), 5, 5);
    auto short_span = all.set_all_transforms(std::span(moved).first(199));
    CHECK(short_span.code() == rtas::errc::invalid_argument);
    CHECK(short_span.error().message.find("199 transforms for 200") != std::string::npos);
    moved[10].m[2][1] = std::numeric_limits<float>::infinity(); // a live index
    auto bad = all.set_all_transforms(moved);
    CHECK(bad.code() == rtas::errc::non_finite_transform);
    CHECK(bad.error().message.find("transform 10") != std::string::npos);
    CHECK(all.dirty_records() == 0);
    CHECK(all.get(h2[1])->transform.m[1][3] == 0.0f);
    // A stale handle at an index is simply not there: the index a later add reuses gets the new instance's entry.
    auto fresh = all.add({.mesh = 1, .transform = at(0, 9, 9)});
    REQUIRE(fresh);
    CHECK(fresh->index % 7 == 0);
    CHECK(all.handles()[fresh->index] == *fresh);
    CHECK(all.handles().size() == 200);
}

TEST_CASE("add with the mesh's state: all or nothing") {
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    rtas::instance_set set({.hole_address = hole});
    rtas::transform3x4 nan = at(0, 0, 0);
    nan.m[0][3] = std::numeric_limits<float>::quiet_NaN();
    // A failed add of an unknown mesh leaves no entry: the mesh is not ready, and has no box.
    CHECK(set.add({.mesh = 5, .transform = nan}, {.address = 0x5000, .bounds = unit}).code() ==
          rtas::errc::non_finite_transform);
    CHECK_FALSE(set.mesh_ready(5));
    CHECK(set.mesh_instances(5) == 0);
    CHECK(set.add({.mesh = 5, .fields = {.mask = 999}}, {.address = 0x5000, .bounds = unit}).code() ==
          rtas::errc::out_of_range);
    CHECK_FALSE(set.mesh_ready(5));
    CHECK(set.size() == 0);
    CHECK(set.stats().mesh_events == 0);
    // A failed add of a known, ready mesh told "not ready" does not turn its instances into holes.
    auto a = set.add({.mesh = 6, .transform = at(1, 0, 0)}, {.address = 0x6000, .bounds = unit});
    REQUIRE(a);
    CHECK(set.mesh_ready(6));
    CHECK(same(set.records()[set.slot_of(*a)], active_record(at(1, 0, 0), {}, 0x6000)));
    REQUIRE(set.collect(1));
    CHECK(set.add({.mesh = 6, .transform = nan}, {.address = 0, .bounds = {}}).code() == rtas::errc::non_finite_transform);
    CHECK(set.mesh_ready(6));
    CHECK(set.dirty_records() == 0);
    CHECK(set.collect(2)->decision.action == rtas::build_action::none);
    // A successful add with a new address rewrites the mesh's other instances too (one mesh event), and the box it
    // brings measures the next move.
    auto b = set.add({.mesh = 6, .transform = at(4, 0, 0)}, {.address = 0x6100, .bounds = rtas::aabb{{0, 0, 0}, {2, 2, 2}}});
    REQUIRE(b);
    CHECK(set.records()[set.slot_of(*a)].blas_address == 0x6100);
    CHECK(set.records()[set.slot_of(*b)].blas_address == 0x6100);
    CHECK(set.stats().mesh_events == 2);
    // Told "not ready": both become holes, as on_blas_gone would make them.
    auto c = set.add({.mesh = 6, .transform = at(8, 0, 0)}, {.address = 0});
    REQUIRE(c);
    for (auto h : {*a, *b, *c}) CHECK(is_hole_record(set.records()[set.slot_of(h)], hole));
    CHECK_FALSE(set.mesh_ready(6));
}

TEST_CASE("a waiting instance keeps its whole transform through moves, rebuilds and mesh events") {
    // Mesh 1 is ready, mesh 2 waits (its records are points); every transform is turned, so a lost 3x3 part shows.
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    rtas::instance_set set({.hole_address = hole});
    REQUIRE(set.on_blas_ready(1, 0x1000, unit));
    set.set_mesh_bounds(2, unit);
    std::vector<rtas::instance_handle> hs;
    std::map<std::uint32_t, rtas::transform3x4> want; // by handle index
    for (int i = 0; i < 300; ++i) {
        const rtas::transform3x4 t = turned(float(i % 20), float(i / 20), 0, 0.1f * float(i));
        hs.push_back(*set.add({.mesh = std::uint64_t(1 + i % 2), .transform = t, .fields = {.custom_index = std::uint32_t(i)}}));
        want[hs.back().index] = t;
    }
    auto check_all = [&](bool ready1, bool ready2, std::uint64_t address1, std::uint64_t address2) {
        for (std::size_t i = 0; i < hs.size(); ++i) {
            if (!set.contains(hs[i])) continue;
            const rtas::transform3x4& t = want.at(hs[i].index);
            CHECK(same(set.get(hs[i])->transform, t));
            const rtas::instance_record& r = set.records()[set.slot_of(hs[i])];
            const bool ready = i % 2 == 0 ? ready1 : ready2;
            if (ready) {
                CHECK(same(r, active_record(t, {.custom_index = std::uint32_t(i)}, i % 2 == 0 ? address1 : address2)));
            } else {
                CHECK(is_hole_record(r, hole));
                CHECK(r.transform.m[0][3] == t.m[0][3]);
            }
        }
    };
    REQUIRE(set.collect(1));
    check_all(true, false, 0x1000, 0);
    // Every instance moves, by handle index and by a large batch; a few by a small one.
    std::vector<rtas::transform3x4> ts(set.handles().size());
    for (std::size_t i = 0; i < ts.size(); ++i) ts[i] = want[std::uint32_t(i)] = turned(float(i), 1, 2, -0.2f * float(i));
    REQUIRE(set.set_all_transforms(ts));
    check_all(true, false, 0x1000, 0);
    std::vector<rtas::transform3x4> batch;
    for (auto h : hs) batch.push_back(want[h.index] = turned(float(h.index), 3, 4, 0.3f * float(h.index)));
    REQUIRE(set.set_transforms(hs, batch));
    check_all(true, false, 0x1000, 0);
    REQUIRE(set.set_transforms(std::span(hs).first(3), std::span(batch).first(3)));
    // A rebuild moves the slots: the transforms follow their instances.
    for (std::size_t i = 0; i < hs.size(); i += 5) REQUIRE(set.remove(hs[i]));
    set.request_rebuild();
    REQUIRE(set.collect(2)->decision.action == rtas::build_action::rebuild);
    check_all(true, false, 0x1000, 0);
    // Mesh 2 arrives: its records take the whole transforms its nodes kept.
    REQUIRE(set.on_blas_ready(2, 0x2000));
    check_all(true, true, 0x1000, 0x2000);
    // Mesh 1 goes: its transforms move into the nodes; moved while waiting, then back at a new address.
    set.on_blas_gone(1);
    check_all(false, true, 0, 0x2000);
    for (std::size_t i = 0; i < ts.size(); ++i) ts[i] = want[std::uint32_t(i)] = turned(float(i), 5, 6, 0.7f * float(i));
    REQUIRE(set.set_all_transforms(ts));
    check_all(false, true, 0, 0x2000);
    REQUIRE(set.on_blas_ready(1, 0x1100));
    check_all(true, true, 0x1100, 0x2000);
    // An address change of a ready mesh (compaction) keeps them too, and so does a new hole BLAS.
    REQUIRE(set.on_blas_ready(2, 0x2200));
    set.set_hole_address(hole);
    check_all(true, true, 0x1100, 0x2200);
    REQUIRE(set.collect(3));
}

TEST_CASE("set_transforms: a large batch (slot order) matches pair by pair, with holes, waiting meshes and duplicates") {
    const rtas::aabb unit{{-1, -1, -1}, {1, 1, 1}};
    rtas::instance_set one({.hole_address = hole}), many({.hole_address = hole});
    std::vector<rtas::instance_handle> h1, h2;
    fill_twins(one, many, h1, h2, 400, unit, unit, [](int i) {
        return rtas::placement{.mesh = std::uint64_t(1 + i % 3 % 2), .transform = at(float(i % 20), float(i / 20), 0)};
    });
    std::mt19937 rng(11);
    // Pairs: every live instance, shuffled, and some twice (the later transform wins; both differ from the old).
    std::vector<std::size_t> picks;
    for (std::size_t i = 0; i < 400; ++i)
        if (i % 7 != 0) picks.push_back(i);
    for (std::size_t i = 1; i < 400; i += 50)
        if (i % 7 != 0) picks.push_back(i);
    std::shuffle(picks.begin(), picks.end(), rng);
    std::vector<rtas::instance_handle> hs;
    std::vector<rtas::transform3x4> ts;
    for (std::size_t k = 0; k < picks.size(); ++k) {
        const std::size_t i = picks[k];
        const rtas::transform3x4 t = turned(float(i % 20) + 0.01f * float(k), float(i / 20), 1, 0.01f * float(k));
        REQUIRE(one.set_transform(h1[i], t));
        hs.push_back(h2[i]);
        ts.push_back(t);
    }
    REQUIRE(hs.size() * 8 >= many.slots()); // the slot-order route
    REQUIRE(many.set_transforms(hs, ts));
    auto agree = [&] {
        REQUIRE(one.slots() == many.slots());
        CHECK(one.dirty_records() == many.dirty_records());
        CHECK(one.status().growth == doctest::Approx(many.status().growth));
        for (std::uint32_t s = 0; s < one.slots(); ++s) CHECK(same(one.records()[s], many.records()[s]));
        for (std::size_t i = 0; i < 400; ++i)
            if (i % 7 != 0) CHECK(same(one.get(h1[i])->transform, many.get(h2[i])->transform));
    };
    agree();
    CHECK(many.status().growth > 0);
    REQUIRE(one.collect(2));
    REQUIRE(many.collect(2));
    // A large batch with a stale handle or a NaN in its last pair: an error, nothing applied, nothing left staged.
    std::vector<rtas::transform3x4> far(hs.size(), at(500, 500, 500));
    std::vector<rtas::instance_handle> bad_hs(hs);
    bad_hs.back() = h2[7];
    CHECK(many.set_transforms(bad_hs, far).code() == rtas::errc::stale_handle);
    far.back().m[1][1] = std::numeric_limits<float>::quiet_NaN();
    CHECK(many.set_transforms(hs, far).code() == rtas::errc::non_finite_transform);
    CHECK(many.dirty_records() == 0);
    agree();
    // The next large batch moves only its own pairs (a pair staged by the failed ones would move too).
    hs.clear();
    ts.clear();
    for (std::size_t i = 1; i < 400; i += 3) {
        if (i % 7 == 0) continue;
        const rtas::transform3x4 t = at(float(i), 9, 9);
        REQUIRE(one.set_transform(h1[i], t));
        hs.push_back(h2[i]);
        ts.push_back(t);
    }
    REQUIRE(hs.size() * 8 >= many.slots());
    REQUIRE(many.set_transforms(hs, ts));
    agree();
    // Mesh 2 arrives: the waiting instances' records take the transforms the batches gave them.
    REQUIRE(one.on_blas_ready(2, 0x2000, unit));
    REQUIRE(many.on_blas_ready(2, 0x2000, unit));
    agree();
}

TEST_CASE("growth_at and all_finite: known values (random inputs against the scalar form: the next case)") {
    // A box that contains its instance has not grown; one moved by d along x has grown by d.
    const rtas::detail::centred_box unit{{0, 0, 0}, {1, 1, 1}};
    CHECK(rtas::detail::growth_at(at(0, 0, 0), unit, unit) == 0.0f);
    CHECK(rtas::detail::growth_at(at(0.5f, 0, 0), unit, unit) == doctest::Approx(0.5));
    // all_finite: a NaN or an infinity at any of the 12 values of any transform is found; none is no error.
    std::vector<rtas::transform3x4> ts(5, at(1, 2, 3));
    CHECK(rtas::detail::all_finite(ts));
    CHECK(rtas::detail::all_finite(std::span<const rtas::transform3x4>{}));
    for (std::size_t i = 0; i < ts.size(); ++i)
        for (int j = 0; j < 12; ++j)
            for (const float bad : {std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
                                    std::numeric_limits<float>::quiet_NaN()}) {
                std::vector<rtas::transform3x4> b(ts);
                b[i].m[j / 4][j % 4] = bad;
                CHECK_FALSE(rtas::detail::all_finite(b));
                CHECK_FALSE(rtas::detail::finite(b[i]));
            }
    ts[2].m[0][0] = std::numeric_limits<float>::max(); // large, finite
    CHECK(rtas::detail::all_finite(ts));
}

TEST_CASE("growth_at equals box_growth of transform_box bit for bit (the same operations in the same order)") {
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> v(-100, 100), pos(0.01f, 30);
    std::size_t mismatches = 0;
    for (int n = 0; n < 20000; ++n) {
        rtas::transform3x4 t;
        for (auto& row : t.m)
            for (float& x : row) x = v(rng);
        const rtas::detail::centred_box local{{v(rng), v(rng), v(rng)}, {pos(rng), pos(rng), pos(rng)}};
        const rtas::detail::centred_box built{{v(rng), v(rng), v(rng)}, {pos(rng), pos(rng), pos(rng)}};
        const float scalar = rtas::detail::box_growth(built, rtas::detail::transform_box(t, local));
        const float vector = rtas::detail::growth_at(t, local, built);
        mismatches += std::memcmp(&scalar, &vector, sizeof scalar) != 0;
    }
    CHECK(mismatches == 0);
}

TEST_CASE("all_finite over many transforms: one non-finite value is found whatever the finite values beside it") {
    // Bit patterns around the exponent boundary, both signs: the largest finite magnitudes (low halves that read
    // negative as 16-bit integers), the infinities, NaNs with payloads in either half.
    const std::uint32_t finite_bits[] = {0x00000000u, 0x80000000u, 0x7f7fffffu, 0xff7fffffu, 0x7f7f0000u,
                                         0x0000ffffu, 0x3f800000u, 0x00800000u, 0x807fffffu};
    const std::uint32_t bad_bits[] = {0x7f800000u, 0xff800000u, 0x7fc00000u, 0x7f800001u, 0xffffffffu, 0x7fff0000u};
    const auto from_bits = [](std::uint32_t b) { return std::bit_cast<float>(b); };
    for (const std::uint32_t fb : finite_bits) {
        std::vector<rtas::transform3x4> ts(7);
        for (auto& t : ts)
            for (auto& row : t.m)
                for (float& x : row) x = from_bits(fb);
        CHECK(rtas::detail::all_finite(ts));
        for (const std::uint32_t bb : bad_bits)
            for (std::size_t i = 0; i < ts.size(); i += 3)
                for (int j = 0; j < 12; ++j) {
                    std::vector<rtas::transform3x4> b(ts);
                    b[i].m[j / 4][j % 4] = from_bits(bb);
                    CHECK_FALSE(rtas::detail::all_finite(b));
                    CHECK_FALSE(rtas::detail::finite(b[i]));
                    CHECK(rtas::detail::all_finite(std::span<const rtas::transform3x4>(b).first(i)));
                }
    }
}
