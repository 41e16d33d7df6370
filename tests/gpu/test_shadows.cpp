// shaders/rtas/shadows.glsl on lavapipe: the three shadow modes and punctual lights against an analytic CPU
// reference, the TLAS bound at the seed's set 0, binding 1, and the ulp-scaled bias that keeps large worlds from
// self-shadowing. The include is ray-query GLSL: on a device without VK_KHR_ray_query (the NVIDIA
// machine) every case says so by name and skips (require_ray_query).
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "gpu_test_shadows_shaders.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <vector>

using namespace rtas_test;

namespace {
struct item {
    float p[3], mode;
    float n[3], cascade;
    float l[3], split;
    float map_visibility, cascade_mask, cull_mask, pad;
};
struct out {
    float visibility, bias, tmin, ndotl;
};
static_assert(sizeof(item) == 64 && sizeof(out) == 16);

constexpr float occluder_y = 2.0f; // the occluder quad covers x, z in [-1, 1] at this height
constexpr float far_offset = 100000.0f; // a second floor this far out along x, where ulp(p) = 2^-7

float ulp(float x) {
    const float a = std::fabs(x);
    return std::nextafter(a, INFINITY) - a;
}
float ulp3(const float p[3]) { return ulp(std::max({std::fabs(p[0]), std::fabs(p[1]), std::fabs(p[2])})); }

// Analytic occlusion of a floor point by the occluder along unit l (l.y > 0): +1 surely occluded, -1 surely not,
// 0 too close to an edge to call. only_first_triangle: only the occluder's primitive 0 (the half z < x) is solid.
int occluded(const float p[3], const float l[3], float tmax, bool only_first_triangle = false) {
    const float t = (occluder_y - p[1]) / l[1];
    if (t > tmax) return -1;
    const float x = p[0] + l[0] * t, z = p[2] + l[2] * t;
    const float m = std::max(std::fabs(x), std::fabs(z));
    if (m > 1.02f) return -1;
    if (m > 0.98f) return 0;
    if (!only_first_triangle) return 1;
    if (std::fabs(x - z) < 0.03f) return 0;
    return z < x ? 1 : -1;
}

void normalize(float v[3]) {
    const float len = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    for (int i = 0; i < 3; ++i) v[i] /= len;
}

// The direction towards the light, normalised; high_sun (N.L >= 0.25 on the floor) is the one most cases use.
std::array<float, 3> towards_light(float x, float y, float z) {
    float v[3] = {x, y, z};
    normalize(v);
    return {v[0], v[1], v[2]};
}
const std::array<float, 3> high_sun = towards_light(0.5f, 1.0f, 0.2f);

struct scene {
    hand_as floor, occluder, far_floor, tlas;
    explicit scene(bool alpha_tested_occluder = false) {
        const float floor_xyz[] = {-50, 0, -50, 50, 0, -50, 50, 0, 50, -50, 0, 50};
        const float occ_xyz[] = {-1, occluder_y, -1, 1, occluder_y, -1, 1, occluder_y, 1, -1, occluder_y, 1};
        const float far_xyz[] = {far_offset - 10, 0, -10, far_offset + 10, 0, -10, far_offset + 10, 0, 10,
                                 far_offset - 10, 0, 10};
        const std::uint32_t quad[] = {0, 1, 2, 0, 2, 3};
        VkCommandBuffer cmd = begin_commands();
        floor = hand_triangle_blas(cmd, floor_xyz, quad);
        occluder = hand_triangle_blas(cmd, occ_xyz, quad, /*opaque=*/!alpha_tested_occluder);
        far_floor = hand_triangle_blas(cmd, far_xyz, quad);
        std::vector<VkAccelerationStructureInstanceKHR> inst(3);
        const VkDeviceAddress blas[3] = {floor.address, occluder.address, far_floor.address};
        for (std::uint32_t i = 0; i < 3; ++i) {
            inst[i] = {};
            inst[i].transform.matrix[0][0] = inst[i].transform.matrix[1][1] = inst[i].transform.matrix[2][2] = 1.0f;
            inst[i].mask = i == 1 ? 0x02 : 0x01; // the occluder alone answers to cull mask bit 1
            inst[i].flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
            inst[i].accelerationStructureReference = blas[i];
        }
        blas_to_tlas_barrier(cmd);
        tlas = hand_tlas(cmd, inst);
        submit_and_wait(cmd);
    }
    ~scene() {
        for (hand_as* a : {&tlas, &floor, &occluder, &far_floor}) destroy(*a);
    }
};

std::vector<out> run(scene& s, const std::vector<item>& items, bool alpha_hook = false) {
    const auto spirv = alpha_hook ? std::span<const std::uint32_t>(test_shadows_alpha_comp, sizeof(test_shadows_alpha_comp) / 4)
                                  : std::span<const std::uint32_t>(test_shadows_comp, sizeof(test_shadows_comp) / 4);
    tracer t(spirv, 4096, sizeof(item), sizeof(out), /*tlas_binding=*/1);
    VkCommandBuffer cmd = begin_commands();
    const std::uint32_t push[4] = {static_cast<std::uint32_t>(items.size()), 0, 0, 0};
    t.record_items(cmd, s.tlas.handle, items.data(), static_cast<std::uint32_t>(items.size()), push);
    submit_and_wait(cmd);
    return t.items<out>();
}

// A grid of floor points around the occluder with normal +y.
std::vector<item> floor_grid(float mode, const float l[3], float split, float map_vis, std::uint32_t mask) {
    std::vector<item> v;
    for (int j = 0; j < 24; ++j)
        for (int i = 0; i < 40; ++i) {
            item it{};
            it.p[0] = -14.0f + 18.0f * (float(i) + 0.37f) / 40.0f;
            it.p[1] = 0.0f;
            it.p[2] = -3.0f + 6.0f * (float(j) + 0.41f) / 24.0f;
            it.mode = mode;
            it.n[1] = 1.0f;
            it.cascade = float((i + j) % 4);
            std::memcpy(it.l, l, sizeof(it.l));
            it.split = split;
            it.map_visibility = map_vis;
            it.cascade_mask = float(mask);
            it.cull_mask = 255.0f;
            v.push_back(it);
        }
    return v;
}
// Traces `items` and checks that every point comes back with visibility v.
void check_visibility(scene& s, const std::vector<item>& items, float v) {
    const auto res = run(s, items);
    for (std::size_t i = 0; i < items.size(); ++i) CHECK_MESSAGE(res[i].visibility == v, "point " << i);
}
} // namespace

TEST_CASE("ray-query-only shadows match the analytic occluder shadow") {
    if (!require_ray_query("test_shadows: ray-query-only shadows match the analytic occluder shadow"))
        return;
    scene s;
    const float* l = high_sun.data();
    auto items = floor_grid(2.0f, l, 1000.0f, 1.0f, 0);
    auto res = run(s, items);
    int lit = 0, dark = 0;
    for (std::size_t i = 0; i < items.size(); ++i) {
        const int ref = occluded(items[i].p, l, 1000.0f);
        if (ref == 0) continue;
        CHECK_MESSAGE(res[i].visibility == (ref > 0 ? 0.0f : 1.0f), "point " << i);
        (ref > 0 ? dark : lit)++;
    }
    CHECK(dark > 20);
    CHECK(lit > 200);
}

TEST_CASE("ray-query-only rays stop at the farthest cascade split") {
    if (!require_ray_query("test_shadows: ray-query-only rays stop at the farthest cascade split"))
        return;
    scene s;
    check_visibility(s, floor_grid(2.0f, high_sun.data(), 1.5f, 1.0f, 0), 1.0f); // the occluder is > 2 units away
}

TEST_CASE("shadow-map mode passes the map through and traces nothing") {
    if (!require_ray_query("test_shadows: shadow-map mode passes the map through and traces nothing"))
        return;
    scene s;
    check_visibility(s, floor_grid(0.0f, high_sun.data(), 1000.0f, 0.625f, 0xE), 0.625f);
}

TEST_CASE("hybrid mode traces only masked cascades at grazing angles, and a hit darkens") {
    if (!require_ray_query("test_shadows: hybrid mode traces only masked cascades at grazing angles, and a hit darkens"))
        return;
    scene s;
    SUBCASE("grazing sun: N.L < 0.25") {
        const auto grazing = towards_light(1.0f, 0.2f, 0.1f);
        const float* l = grazing.data();
        REQUIRE(l[1] < 0.25f);
        auto items = floor_grid(1.0f, l, 1000.0f, 0.75f, 0xE); // the seed's default mask 0b1110
        auto res = run(s, items);
        int darkened = 0, kept_by_mask = 0;
        for (std::size_t i = 0; i < items.size(); ++i) {
            const int ref = occluded(items[i].p, l, 1000.0f);
            if (ref == 0) continue;
            const bool assisted = ((0xEu >> unsigned(items[i].cascade)) & 1u) != 0;
            const float expect = (assisted && ref > 0) ? 0.0f : 0.75f;
            CHECK_MESSAGE(res[i].visibility == expect, "point " << i << " cascade " << items[i].cascade);
            if (expect == 0.0f) ++darkened;
            if (!assisted && ref > 0) ++kept_by_mask;
            CHECK(res[i].ndotl == doctest::Approx(l[1]));
        }
        CHECK(darkened > 10);
        CHECK(kept_by_mask > 3); // cascade 0 is not in the mask: occluded points keep the map's answer
    }
    SUBCASE("high sun: N.L >= 0.25, no ray is traced") {
        check_visibility(s, floor_grid(1.0f, high_sun.data(), 1000.0f, 0.75f, 0xF), 0.75f);
    }
}

TEST_CASE("punctual lights: the ray stops at the light, and the cull mask selects instances") {
    if (!require_ray_query("test_shadows: punctual lights: the ray stops at the light, and the cull mask selects instances"))
        return;
    scene s;
    std::vector<item> items;
    auto add = [&](float x, float z, float ly, float cull) {
        item it{};
        it.p[0] = x;
        it.p[2] = z;
        it.mode = 3.0f;
        it.n[1] = 1.0f;
        it.l[1] = ly; // light straight above the origin of the floor at height ly
        it.cull_mask = cull;
        items.push_back(it);
    };
    add(0.1f, 0.2f, 5.0f, 255.0f);  // light above the occluder: shadowed
    add(0.1f, 0.2f, 1.0f, 255.0f);  // light below the occluder: the ray ends at the light, lit
    add(0.1f, 0.2f, 5.0f, 1.0f);    // cull mask excludes the occluder instance (mask 0x02): lit
    add(8.0f, 0.0f, 5.0f, 255.0f);  // far from the occluder: lit
    auto res = run(s, items);
    // The light position is relative to the world origin, not to p: for the first three points it sits almost
    // straight above them.
    CHECK(res[0].visibility == 0.0f);
    CHECK(res[1].visibility == 1.0f);
    CHECK(res[2].visibility == 1.0f);
    CHECK(res[3].visibility == 1.0f);
}

TEST_CASE("the ray origin bias and tmin grow with the float spacing at p, so far floors do not self-shadow") {
    if (!require_ray_query("test_shadows: the ray origin bias and tmin grow with the float spacing at p, so far floors do not self-shadow"))
        return;
    scene s;
    std::vector<item> items;
    const float xs[] = {0.3f, 1000.3f, far_offset - 3.3f, far_offset + 4.7f};
    for (float x : xs) {
        item it{};
        it.p[0] = x;
        it.p[2] = 5.1f; // outside the occluder's shadow
        it.mode = 2.0f;
        it.n[1] = 1.0f;
        it.l[0] = 0.0f;
        it.l[1] = 1.0f;
        it.split = 1000.0f;
        it.cull_mask = 255.0f;
        items.push_back(it);
    }
    auto res = run(s, items);
    for (std::size_t i = 0; i < items.size(); ++i) {
        const float u = ulp3(items[i].p);
        CHECK(res[i].bias == doctest::Approx(std::max(0.01f, 8.0f * u)));
        CHECK(res[i].tmin == doctest::Approx(std::max(0.02f, 16.0f * u)));
        CHECK_MESSAGE(res[i].visibility == 1.0f, "self-shadowed at x = " << items[i].p[0]);
    }
    CHECK(res[2].bias > 0.05f); // at 1e5 the bias is 8 ulp = 0.0625, not the 0.01 floor
}

TEST_CASE("alpha-tested occluders: solid without a hook, cut out where the RTAS_SHADOW_ALPHA_TEST hook says so") {
    if (!require_ray_query("test_shadows: alpha-tested occluders: solid without a hook, cut out where the RTAS_SHADOW_ALPHA_TEST hook says so"))
        return;
    scene s(/*alpha_tested_occluder=*/true);
    const float* l = high_sun.data();
    auto items = floor_grid(2.0f, l, 1000.0f, 1.0f, 0);
    // Without a hook the shadow ray is opaque: the non-opaque occluder casts its full shadow.
    auto plain = run(s, items, false);
    // With the hook, only primitive 0 (the half z < x of the quad) is solid.
    auto cut = run(s, items, true);
    int full_dark = 0, cut_dark = 0, cut_lit_under = 0;
    for (std::size_t i = 0; i < items.size(); ++i) {
        const int whole = occluded(items[i].p, l, 1000.0f);
        const int half = occluded(items[i].p, l, 1000.0f, true);
        if (whole != 0) CHECK_MESSAGE(plain[i].visibility == (whole > 0 ? 0.0f : 1.0f), "no hook, point " << i);
        if (half != 0) CHECK_MESSAGE(cut[i].visibility == (half > 0 ? 0.0f : 1.0f), "hook, point " << i);
        full_dark += whole > 0;
        cut_dark += half > 0;
        cut_lit_under += whole > 0 && half < 0;
    }
    CHECK(cut_dark > 5);
    CHECK(cut_lit_under > 5); // under the quad, but where the cut-out half lets the sun through
    CHECK(full_dark > cut_dark);
}
