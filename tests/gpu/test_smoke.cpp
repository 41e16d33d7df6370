// Smoke test of the harness and the dispatch table: one BLAS and one TLAS built by hand through rtas::vk::dispatch
// (tests/support/gpu_fixture.cpp, hand_build),
// a grid of ray queries, every hit/miss, t, custom index, instance and primitive checked against the CPU.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp"

#include <cmath>
#include <cstring>
#include <vector>

using namespace rtas_test;

TEST_CASE("one BLAS and one TLAS built through the dispatch table trace like the CPU reference") {
    // A 6x6 grid of quads on z = 0 in [-1, 1]^2, every third quad left out so that some rays miss.
    std::vector<float> vertices;
    std::vector<std::uint32_t> indices;
    std::vector<vec3> local_tris;
    const int n = 6;
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i) {
            vertices.push_back(-1.0f + 2.0f * float(i) / n);
            vertices.push_back(-1.0f + 2.0f * float(j) / n);
            vertices.push_back(0.0f);
        }
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            if ((i + j * n) % 3 == 2) continue;
            const std::uint32_t a = std::uint32_t(j * (n + 1) + i), b = a + 1, cc = a + std::uint32_t(n + 1), dd = cc + 1;
            for (std::uint32_t idx : {a, b, dd, a, dd, cc}) indices.push_back(idx);
        }
    const auto tri_count = static_cast<std::uint32_t>(indices.size() / 3);

    // Three instances of it, side by side, with custom indices 10, 20, 30 and the middle one further away.
    const float tx[3] = {-2.5f, 0.0f, 2.5f}, tz[3] = {0.0f, -1.0f, 0.0f};
    std::vector<VkAccelerationStructureInstanceKHR> instances(3);
    VkCommandBuffer cmd = begin_commands();
    hand_as blas = hand_triangle_blas(cmd, vertices, indices);
    std::vector<cpu_triangle> world;
    for (std::uint32_t k = 0; k < 3; ++k) {
        auto& inst = instances[k];
        const float m[12] = {1, 0, 0, tx[k], 0, 1, 0, 0, 0, 0, 1, tz[k]};
        std::memcpy(&inst.transform, m, sizeof(m));
        inst.instanceCustomIndex = (10 * (k + 1)) & 0xFFFFFFu;
        inst.mask = 0xFF;
        inst.instanceShaderBindingTableRecordOffset = 0;
        inst.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
        inst.accelerationStructureReference = blas.address;
        for (std::uint32_t p = 0; p < tri_count; ++p) {
            auto v = [&](std::uint32_t i) {
                const std::uint32_t idx = indices[p * 3 + i];
                return transform_point(m, {vertices[idx * 3], vertices[idx * 3 + 1], vertices[idx * 3 + 2]});
            };
            world.push_back({v(0), v(1), v(2), std::int32_t(10 * (k + 1)), std::int32_t(k), std::int32_t(p), 0, true});
        }
    }
    // The BLAS build must complete before the TLAS build reads it.
    blas_to_tlas_barrier(cmd);
    hand_as tlas = hand_tlas(cmd, instances);
    submit_and_wait(cmd);

    // A 48 x 16 grid of rays straight down -z from z = 5, across all three instances and the gaps between them.
    const std::vector<ray> rays = ray_grid(-4.0f, -1.2f, 4.0f, 1.2f, 48, 16);
    tracer tr;
    auto hits = tr.trace(tlas.handle, rays);
    REQUIRE(hits.size() == rays.size());
    int n_hit = 0, n_miss = 0, mismatches = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const hit ref = cpu_trace(world, rays[i]);
        const hit& got = hits[i];
        // Rays within a hair of a triangle edge may go either way on the GPU; they are not in this grid.
        const bool same = got.committed == ref.committed &&
                          (ref.committed == 0 || (std::fabs(got.t - ref.t) < 1e-4f && got.custom_index == ref.custom_index &&
                                                  got.instance_id == ref.instance_id && got.primitive_id == ref.primitive_id &&
                                                  got.geometry_index == 0));
        if (!same && ++mismatches <= 5)
            FAIL_CHECK("ray " << i << ": gpu committed=" << got.committed << " t=" << got.t << " ci=" << got.custom_index
                              << " prim=" << got.primitive_id << " vs cpu committed=" << ref.committed << " t=" << ref.t
                              << " ci=" << ref.custom_index << " prim=" << ref.primitive_id);
        (ref.committed ? n_hit : n_miss)++;
    }
    CHECK(mismatches == 0);
    CHECK(n_hit > 100); // the grid really exercises hits and misses
    CHECK(n_miss > 100);

    destroy(tlas);
    destroy(blas);
}
