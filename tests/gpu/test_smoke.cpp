// Smoke test of the harness and the dispatch table: one BLAS and one TLAS built by hand through rtas::vk::dispatch,
// a grid of ray queries, every hit/miss, t, custom index, instance and primitive checked against the CPU.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"

#include <cmath>
#include <cstring>
#include <vector>

using namespace rtas_test;

namespace {
struct built_as {
    buffer storage;
    VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
};

built_as build(VkCommandBuffer cmd, VkAccelerationStructureTypeKHR type, const VkAccelerationStructureGeometryKHR& geom,
               std::uint32_t primitives, buffer& scratch) {
    auto& c = gpu();
    const auto& d = c.d;
    VkAccelerationStructureBuildGeometryInfoKHR info{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR};
    info.type = type;
    info.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
    info.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
    info.geometryCount = 1;
    info.pGeometries = &geom;
    VkAccelerationStructureBuildSizesInfoKHR sizes{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR};
    d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &info,
                                            &primitives, &sizes);
    built_as out;
    out.storage = make_buffer(sizes.accelerationStructureSize, VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR, false);
    VkAccelerationStructureCreateInfoKHR ci{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_CREATE_INFO_KHR};
    ci.buffer = out.storage.handle;
    ci.size = sizes.accelerationStructureSize;
    ci.type = type;
    REQUIRE(d.CreateAccelerationStructureKHR(d.device, &ci, nullptr, &out.handle) == VK_SUCCESS);
    scratch = make_buffer(sizes.buildScratchSize, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, false);
    info.dstAccelerationStructure = out.handle;
    info.scratchData.deviceAddress = scratch.address;
    VkAccelerationStructureBuildRangeInfoKHR range{primitives, 0, 0, 0};
    const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
    d.CmdBuildAccelerationStructuresKHR(cmd, 1, &info, &ranges);
    VkAccelerationStructureDeviceAddressInfoKHR ai{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_DEVICE_ADDRESS_INFO_KHR};
    ai.accelerationStructure = out.handle;
    out.address = d.GetAccelerationStructureDeviceAddressKHR(d.device, &ai);
    return out;
}
} // namespace

TEST_CASE("one BLAS and one TLAS built through the dispatch table trace like the CPU reference") {
    auto& c = gpu();
    const auto& d = c.d;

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
    auto vbuf = make_buffer(vertices.size() * sizeof(float), geometry_usage);
    auto ibuf = make_buffer(indices.size() * sizeof(std::uint32_t), geometry_usage);
    std::memcpy(vbuf.mapped, vertices.data(), vertices.size() * sizeof(float));
    std::memcpy(ibuf.mapped, indices.data(), indices.size() * sizeof(std::uint32_t));

    VkAccelerationStructureGeometryKHR tri_geom{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR};
    tri_geom.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
    tri_geom.flags = VK_GEOMETRY_OPAQUE_BIT_KHR;
    auto& tri = tri_geom.geometry.triangles;
    tri.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR;
    tri.vertexFormat = VK_FORMAT_R32G32B32_SFLOAT;
    tri.vertexData.deviceAddress = vbuf.address;
    tri.vertexStride = 3 * sizeof(float);
    tri.maxVertex = std::uint32_t((n + 1) * (n + 1) - 1);
    tri.indexType = VK_INDEX_TYPE_UINT32;
    tri.indexData.deviceAddress = ibuf.address;

    // Three instances of it, side by side, with custom indices 10, 20, 30 and the middle one further away.
    const float tx[3] = {-2.5f, 0.0f, 2.5f}, tz[3] = {0.0f, -1.0f, 0.0f};
    std::vector<VkAccelerationStructureInstanceKHR> instances(3);
    buffer blas_scratch, tlas_scratch;
    VkCommandBuffer cmd = begin_commands();
    built_as blas = build(cmd, VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR, tri_geom, tri_count, blas_scratch);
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
    auto ibuf_inst = make_buffer(sizeof(VkAccelerationStructureInstanceKHR) * instances.size(), geometry_usage);
    std::memcpy(ibuf_inst.mapped, instances.data(), sizeof(VkAccelerationStructureInstanceKHR) * instances.size());

    // The BLAS build must complete before the TLAS build reads it.
    VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
    d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &mb, 0, nullptr, 0, nullptr);
    VkAccelerationStructureGeometryKHR inst_geom{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR};
    inst_geom.geometryType = VK_GEOMETRY_TYPE_INSTANCES_KHR;
    inst_geom.geometry.instances.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_INSTANCES_DATA_KHR;
    inst_geom.geometry.instances.data.deviceAddress = ibuf_inst.address;
    built_as tlas = build(cmd, VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR, inst_geom, 3, tlas_scratch);
    submit_and_wait(cmd);

    // A 48 x 16 grid of rays straight down -z from z = 5, across all three instances and the gaps between them.
    std::vector<ray> rays;
    for (int y = 0; y < 16; ++y)
        for (int x = 0; x < 48; ++x)
            rays.push_back({{-4.0f + 8.0f * (float(x) + 0.5f) / 48.0f, -1.2f + 2.4f * (float(y) + 0.5f) / 16.0f, 5.0f},
                            0.0f, {0.0f, 0.0f, -1.0f}, 100.0f});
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

    d.DestroyAccelerationStructureKHR(d.device, tlas.handle, nullptr);
    d.DestroyAccelerationStructureKHR(d.device, blas.handle, nullptr);
    for (buffer* b : {&tlas.storage, &blas.storage, &blas_scratch, &tlas_scratch, &vbuf, &ibuf, &ibuf_inst}) destroy(*b);
}
