#ifndef RTAS_TESTS_CPU_INSTANCE_MOVE_CHECKS_HPP
#define RTAS_TESTS_CPU_INSTANCE_MOVE_CHECKS_HPP

// The instance set's moves (set_transform, set_transforms pair by pair and in slot order, set_all_transforms)
// checked against a naive recomputation after every frame: each record, each frame's upload (exactly the slots
// whose bytes changed) and the summed refit growth that the update-versus-rebuild rule reads (the scalar
// box_growth of every built slot's box now against its box at the last rebuild). Included by three executables,
// one per form of the move: test_instance_set.cpp (on x86-64 with GCC or Clang, the AVX2-compiled pass where the
// CPU has AVX2), test_instance_set_sse2.cpp (RTAS_DETAIL_NO_AVX2) and test_instance_set_portable.cpp
// (RTAS_DETAIL_NO_SSE2).

#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "rtas/aabb.hpp"
#include "rtas/instance_set.hpp"

namespace move_checks {

inline rtas::transform3x4 placed(float x, float y, float z, float angle, float scale) {
    const float c = scale * std::cos(angle), s = scale * std::sin(angle);
    return rtas::transform3x4{{{c, -s, 0, x}, {s, c, 0, y}, {0, 0, scale, z}}};
}
// Mesh m's object-space box: a different size and centre per mesh.
inline rtas::aabb mesh_box(std::uint64_t m) {
    const float h = 0.25f + 0.125f * float(m), o = 0.1f * float(m);
    return rtas::aabb{{o - h, -h, -2 * h}, {o + h, h, 2 * h}};
}

} // namespace move_checks

TEST_CASE("moves: records, uploads and summed growth equal a naive recomputation on every route and frame") {
    using namespace move_checks;
    constexpr std::uint64_t hole_address = 0xF00D00ull;
    constexpr std::uint64_t meshes = 6; // mesh 6 has no BLAS until frame 60: its instances move as holes
    rtas::instance_set set({.hole_address = hole_address, .policy = {.max_hole_fraction = 1.0, .max_growth = 1e30}});
    for (std::uint64_t m = 1; m < meshes; ++m) REQUIRE(set.on_blas_ready(m, m << 20, mesh_box(m)));
    set.set_mesh_bounds(meshes, mesh_box(meshes));
    std::mt19937_64 rng(77);
    std::uniform_real_distribution<float> pos(-40, 40), small(-0.5f, 0.5f);
    const auto pick = [&](std::size_t n) { return std::size_t(rng() % n); };
    std::vector<rtas::instance_handle> hs;
    std::vector<rtas::transform3x4> want; // by handle index
    std::vector<std::uint64_t> mesh_of;    // by handle index
    for (int i = 0; i < 700; ++i) {
        const std::uint64_t m = 1 + pick(meshes);
        const rtas::transform3x4 t = placed(pos(rng), pos(rng), pos(rng), small(rng), 1.0f + small(rng));
        const auto h = set.add({.mesh = m, .transform = t});
        REQUIRE(h);
        hs.push_back(*h);
        want.resize(std::max<std::size_t>(want.size(), h->index + 1));
        mesh_of.resize(want.size());
        want[h->index] = t;
        mesh_of[h->index] = m;
    }
    std::vector<rtas::detail::centred_box> built; // per slot, the box at the last rebuild
    std::vector<rtas::instance_record> last;      // the records at the previous collect
    bool ready6 = false;
    std::size_t routes[4] = {}, mismatched_records = 0, wrong_uploads = 0, growth_checks = 0;
    for (std::uint64_t frame = 1; frame <= 120; ++frame) {
        if (frame == 60) {
            REQUIRE(set.on_blas_ready(meshes, meshes << 20, mesh_box(meshes)));
            ready6 = true;
        }
        if (frame > 1) {
            // This frame's motion: a fraction of the instances, some by a bit pattern only (-0.0 for 0.0: a
            // different record, uploaded), some to the transform they already have (no change).
            std::vector<rtas::instance_handle> mv;
            std::vector<rtas::transform3x4> mt;
            const std::size_t every = frame % 3 == 0 ? 1 : 1 + pick(10);
            for (const auto h : hs) {
                if (pick(every) != 0) continue;
                rtas::transform3x4 t = want[h.index];
                switch (pick(4)) {
                case 0: break; // unchanged
                case 1: t.m[0][2] = -t.m[0][2]; break; // 0.0 <-> -0.0
                default: t = placed(t.m[0][3] + small(rng), t.m[1][3] + small(rng), t.m[2][3], small(rng),
                                    1.0f + small(rng) / 4); break;
                }
                want[h.index] = t;
                mv.push_back(h);
                mt.push_back(t);
            }
            const std::size_t route = pick(4);
            ++routes[route];
            if (route == 0) {
                for (std::size_t i = 0; i < mv.size(); ++i) REQUIRE(set.set_transform(mv[i], mt[i]));
            } else if (route == 1 || mv.size() * 8 < set.slots()) {
                REQUIRE(set.set_transforms(mv, mt)); // pair by pair, or in slot order for a large batch
            } else {
                std::vector<rtas::transform3x4> all(set.handles().size(), rtas::identity_transform);
                for (const auto h : hs) all[h.index] = want[h.index];
                REQUIRE(set.set_all_transforms(all));
            }
        }
        // The summed growth the rule reads, against the scalar rule over every built slot.
        const auto rec = set.records();
        if (!built.empty()) {
            double naive = 0;
            for (const auto h : hs) {
                const std::uint32_t s = set.slot_of(h);
                if (s >= set.built_slots()) continue;
                const bool active = mesh_of[h.index] != meshes || ready6;
                if (active)
                    naive += rtas::detail::box_growth(
                        built[s], rtas::detail::transform_box(rec[s].transform, rtas::detail::centred(mesh_box(mesh_of[h.index]))));
            }
            CHECK(set.status().growth == doctest::Approx(naive).epsilon(1e-9));
            ++growth_checks;
        }
        auto plan = set.collect(frame);
        REQUIRE(plan);
        const auto now = set.records();
        // Every record is the instance's (a hole keeps the translation); exactly the changed bytes go up.
        for (const auto h : hs) {
            const std::uint32_t s = set.slot_of(h);
            const bool active = mesh_of[h.index] != meshes || ready6;
            const rtas::transform3x4 t = active ? want[h.index] : rtas::detail::hole_transform(want[h.index]);
            mismatched_records += std::memcmp(&now[s].transform, &t, sizeof t) != 0;
        }
        if (plan->decision.action == rtas::build_action::rebuild) {
            wrong_uploads += plan->records != now.size();
            built.assign(now.size(), {});
            for (const auto h : hs) {
                const std::uint32_t s = set.slot_of(h);
                const bool active = mesh_of[h.index] != meshes || ready6;
                built[s] = rtas::detail::transform_box(
                    now[s].transform, active ? rtas::detail::centred(mesh_box(mesh_of[h.index])) : rtas::detail::centred_box{});
            }
        } else if (frame != 60) { // frame 60's mesh event rewrote its instances' records besides the moves
            std::size_t changed = 0;
            for (std::size_t s = 0; s < now.size(); ++s) changed += std::memcmp(&now[s], &last[s], sizeof now[s]) != 0;
            std::size_t in_runs = 0;
            for (const auto& r : plan->ranges)
                for (std::uint32_t s = r.first; s < r.first + r.count; ++s)
                    in_runs += std::memcmp(&now[s], &last[s], sizeof now[s]) != 0;
            wrong_uploads += plan->records != changed || in_runs != changed;
        }
        last.assign(now.begin(), now.end());
        std::vector<rtas::instance_record> staged(plan->records);
        CHECK(set.stage(staged) == plan->records);
    }
    CHECK(mismatched_records == 0);
    CHECK(wrong_uploads == 0);
    CHECK(growth_checks == 119);
    for (const std::size_t r : routes) CHECK(r > 10); // every route taken
    CHECK(set.stats().rebuilds == 1);                 // the first frame only: every later one updated
}

#endif // RTAS_TESTS_CPU_INSTANCE_MOVE_CHECKS_HPP
