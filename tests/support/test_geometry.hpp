// Shared helpers of the memory and BLAS-builder GPU tests: meshes uploaded with any vertex layout and index type,
// a TLAS built by hand over given BLAS addresses (independent of rtas's TLAS builder), ray grids, a GPU-vs-CPU
// comparison, and a counting / fault-injecting copy of the dispatch table (real Vulkan underneath, no mocks).
#pragma once

#include "support/gpu_fixture.hpp"

#include <cstdint>
#include <span>
#include <vector>

#include <rtas/traits.hpp>
#include <rtas/vulkan/dispatch.hpp>

namespace rtas_test {

// One surface of a test mesh in object space. indices empty: non-indexed (3 vertices per triangle).
struct surface_data {
    std::vector<vec3> positions;
    std::vector<std::uint32_t> indices;
    rtas::index_type index = rtas::index_type::u32;
    bool opaque = true;
};

// An n x n grid of quads (2 n^2 triangles) on z in [x0, x1] x [y0, y1]; index none gives a non-indexed soup.
surface_data quad_grid(float x0, float y0, float x1, float y1, float z, int n, rtas::index_type index, bool opaque = true);

// A mesh in host-visible buffers: every surface's vertices in one vertex buffer with `stride` bytes per vertex and
// the position at byte `offset` of each vertex, indices (u16 or u32) in one index buffer.
struct uploaded_mesh {
    buffer vertices{};
    buffer indices{};
    std::uint64_t stride = 12;
    std::uint64_t offset = 0;
    std::vector<std::uint64_t> first_vertex; // per surface
    std::vector<rtas::surface_desc> surfaces;
};
uploaded_mesh upload_mesh(std::span<const surface_data> surfaces, std::uint64_t stride = 12, std::uint64_t offset = 0);
// Overwrites the positions in place (same counts as at upload), e.g. to deform a mesh before a refit.
void rewrite_positions(uploaded_mesh& m, std::span<const surface_data> surfaces);
void destroy(uploaded_mesh& m);

// Object-space reference triangles: primitive_id within its geometry, geometry_index = ordinal among surfaces with
// triangles (as the builder numbers geometries).
std::vector<cpu_triangle> reference_triangles(std::span<const surface_data> surfaces);
// World-space copies under a row-major 3x4 transform, with the instance's custom index and id.
void append_world(std::vector<cpu_triangle>& out, std::span<const cpu_triangle> local, const float m[12],
                  std::int32_t custom_index, std::int32_t instance_id);

struct tlas_instance {
    VkDeviceAddress blas = 0;
    float transform[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    std::uint32_t custom_index = 0;
};

// A TLAS built by hand (own buffers, PREFER_FAST_TRACE, CULL_DISABLE instances, mask 0xFF).
// A TLAS built by hand (the fixture's hand_tlas); destroy() it.
using traced_tlas = hand_as;
// Records the build into cmd; the caller ordered the BLAS writes before it (the BLAS builder's barrier does).
traced_tlas record_tlas(VkCommandBuffer cmd, std::span<const tlas_instance> instances);

// nx x ny rays straight down (-z) from height z over [x0, x1] x [y0, y1] (cell centres).
std::vector<ray> ray_grid(float x0, float y0, float x1, float y1, int nx, int ny, float z = 5.0f);

// Compares GPU hits with cpu_trace(tris, ray, confirm): committed, t, custom index, instance (unless the reference
// triangle's instance_id is -1: a packer that reorders instances), primitive and geometry index. FAIL_CHECKs the first few mismatches; returns the number of mismatches. hits_out counts CPU hits.
int compare_hits(std::span<const hit> got, std::span<const ray> rays, std::span<const cpu_triangle> tris, bool confirm,
                 int* hits_out = nullptr);

// Every device function of rtas::vk::dispatch, by name: vk_fn::AllocateMemory, vk_fn::QueueSubmit, ...
enum class vk_fn : std::size_t {
#define RTAS_TEST_FN_ID(name) name,
    RTAS_VK_DEVICE_FUNCTIONS(RTAS_TEST_FN_ID)
#undef RTAS_TEST_FN_ID
    count_
};

// Calls counted through counting_dispatch() (the real driver underneath), and fault injection.
struct call_counts {
    int calls[static_cast<std::size_t>(vk_fn::count_)] = {}; // per function, while `counting` is on
    bool counting = true;           // turn off around the test's own calls to count only the library's
    int allocate_memory = 0;        // successful vkAllocateMemory
    int failed_allocate_memory = 0; // injected failures
    int create_buffer = 0;
    int create_query_pool = 0;
    int create_acceleration_structure = 0;
    int cmd_build = 0;              // vkCmdBuildAccelerationStructuresKHR calls
    int cmd_build_infos = 0;        // infoCount summed
    int cmd_barrier = 0;            // vkCmdPipelineBarrier calls
    int fail_allocate_memory = 0;   // the next this-many vkAllocateMemory calls return VK_ERROR_OUT_OF_DEVICE_MEMORY
    // One allocation failing on every memory type it tries, armed by fail_allocate_memory_all_types(): each
    // vkAllocateMemory returns VK_ERROR_OUT_OF_DEVICE_MEMORY (counted in failed_allocate_memory) until one asks for
    // a memoryTypeIndex this streak already failed, which reaches the driver and ends the streak (the flag goes
    // false; set it false to end it by hand). The allocator falls back to the next suitable memory type on that
    // error (block_allocator.hpp), so on a device with several (NVIDIA) a single failure is absorbed; a streak fails
    // one allocation whatever the device's memory types, and its retry after trimming empty blocks (which starts
    // over at the first type) goes through.
    bool failing_all_memory_types = false;
    std::uint32_t failed_memory_types = 0; // the streak's memory types so far, one bit each
    void fail_allocate_memory_all_types() {
        failing_all_memory_types = true;
        failed_memory_types = 0;
    }
    // Fault injection by ordinal, over every VkResult-returning function of the table (create, allocate, bind, map,
    // flush, query results, ...): fallible_calls counts them (whether counting or not); fail_count of them from the
    // fail_nth-th (1-based; 0: off) return fail_result without reaching the driver, and so does every later one
    // while fail_sticky (VK_ERROR_DEVICE_LOST never goes away). injected counts the failures returned.
    int fail_nth = 0;
    int fail_count = 1;
    VkResult fail_result = VK_ERROR_OUT_OF_DEVICE_MEMORY;
    bool fail_sticky = false;
    int fallible_calls = 0;
    int injected = 0;
    int injected_allocate_memory = 0; // of `injected`, those returned by vkAllocateMemory
    // Objects made through the table and not yet destroyed (kept across reset()), and destroys of handles that were
    // not live: never made through the table, or destroyed already.
    int live_buffers = 0;
    int live_memory = 0;
    int live_structures = 0;
    int live_query_pools = 0;
    VkDeviceSize live_memory_bytes = 0;
    int bad_destroys = 0;
    // What the last vkCmdBuildAccelerationStructuresKHR really passed, one entry per pInfos[i]: the scratch
    // address and the scratch bytes the driver says that build needs (build or update size, by mode).
    struct scratch_use {
        VkDeviceAddress address = 0;
        VkDeviceSize size = 0;
    };
    std::vector<scratch_use> last_build_scratch;

    int operator[](vk_fn f) const { return calls[static_cast<std::size_t>(f)]; }
    int live_objects() const { return live_buffers + live_memory + live_structures + live_query_pools; }
    // Zeroes every counter (not the fault injection settings, not the live-object tracking).
    void reset();
    // Turns the ordinal fault injection off and zeroes fallible_calls, injected and injected_allocate_memory.
    void clear_faults();
};
call_counts& counts();
// Whether `handle` is an acceleration structure created through the counting table and not yet destroyed.
bool live_structure(VkAccelerationStructureKHR handle);
// A copy of `real` (by default gpu().d) whose every device function counts into counts() and forwards to the
// driver (the table has no synchronization2 entry: rtas records vkCmdPipelineBarrier only). One real table at a time.
rtas::vk::dispatch counting_dispatch(const rtas::vk::dispatch& real);
const rtas::vk::dispatch& counting_dispatch();

// A device with other acceleration-structure limits: a copy of `d` whose vkGetPhysicalDeviceProperties2 calls the
// driver, then passes VkPhysicalDeviceAccelerationStructurePropertiesKHR (when chained) to `edit`, e.g. to lower
// maxPrimitiveCount or maxInstanceCount. One edited table at a time (the real function and `edit` are process-wide).
using as_properties_edit = void (*)(VkPhysicalDeviceAccelerationStructurePropertiesKHR&);
rtas::vk::dispatch with_as_properties(rtas::vk::dispatch d, as_properties_edit edit);

// A copy of `d` whose vkCreateAccelerationStructureKHR returns `result` without reaching the driver while
// create_as_fails() is true (off until set; one such table at a time: the real function is process-wide).
rtas::vk::dispatch with_failing_create_as(rtas::vk::dispatch d, VkResult result);
bool& create_as_fails();

} // namespace rtas_test
