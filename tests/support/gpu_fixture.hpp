// GPU test fixture: one Vulkan 1.3 instance with VK_LAYER_KHRONOS_validation (synchronization validation on) and a
// device with acceleration structures, buffer device address, synchronization2 and ray query and/or the ray-tracing
// pipeline (lavapipe has both; the NVIDIA H100/H200 of the device machine has only the pipeline). Any
// validation warning or error fails the running test (and the process, if it comes outside a test), unless an
// expect_validation scope is waiting for it. The fixture submits and waits; the library under test never does.
#pragma once

#include <volk.h>

#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <vector>

#include <rtas/vulkan/dispatch.hpp>
#include <rtas/vulkan/features.hpp>
#include <rtas_support/vk_support.hpp>

namespace rtas_test {

// The fixture's device (rtas_support's: handles, queue, pool, rtas's table `d`, the feature report, memory
// properties) plus what the tests ask of it.
struct gpu_context : rtas_support::device_context {
    rtas_support::instance inst;
    std::string device_name;
    VkDriverId driver_id{};            // VK_DRIVER_ID_MESA_LLVMPIPE, VK_DRIVER_ID_NVIDIA_PROPRIETARY, ...
    bool ray_query = false;            // VK_KHR_ray_query enabled (lavapipe)
    bool ray_tracing_pipeline = false; // VK_KHR_ray_tracing_pipeline enabled (lavapipe, NVIDIA)
    // The tracer's path: ray queries in a compute shader when the device has them, else a ray-tracing pipeline.
    // RTAS_TEST_TRACE=pipeline forces the pipeline where both exist (how lavapipe checks the NVIDIA path).
    bool trace_with_pipeline = false;
    VkPhysicalDeviceRayTracingPipelinePropertiesKHR rt_properties{
        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_PROPERTIES_KHR};
};

// The process-wide context, created on first use. Without a ray-tracing device: exits 77 (ctest: skipped), or
// fails when CI=true.
gpu_context& gpu();

// For a test that needs VK_KHR_ray_query itself (its own ray-query shaders, e.g. the shadow include): true when the
// device has it; otherwise prints "rtas_test: SKIP-CASE (needs VK_KHR_ray_query): <what>" and returns false, and
// the test returns early. Tests that only trace rays use `tracer`, which runs on either path, and never skip. Under
// RTAS_EXPECT_NVSIM=1 (ray query hidden by tests/nvsim on purpose) the tag "[nvsim] " follows "SKIP-CASE ".
bool require_ray_query(const char* what);

// For a test that needs a queue family besides the fixture's, with compute (two-queue builds): true when the device
// has one; otherwise prints "rtas_test: SKIP-CASE [one-queue-family] (needs a second queue family with compute):
// <what>" and returns false. The bracketed tag marks the one skip scripts/test accepts under CI: lavapipe has a
// single queue family, so no CI machine can run these cases (scripts/device-test runs them on the NVIDIA machine).
bool require_second_compute_family(const char* what);

// Validation messages seen so far (warnings and errors), in this process.
int validation_message_count();

// While alive, validation messages whose text contains `needle` are counted here instead of failing the test.
class expect_validation {
public:
    explicit expect_validation(std::string needle);
    ~expect_validation();
    expect_validation(const expect_validation&) = delete;
    expect_validation& operator=(const expect_validation&) = delete;
    int matched() const;

private:
    std::string needle_;
};

// While alive, validation messages still fail the running test (that is the point), but count as deliberate: for a
// test marked doctest::should_fail that proves the messenger fails tests. They are not reported as unexpected.
class deliberate_validation_failure {
public:
    deliberate_validation_failure();
    ~deliberate_validation_failure();
    deliberate_validation_failure(const deliberate_validation_failure&) = delete;
    deliberate_validation_failure& operator=(const deliberate_validation_failure&) = delete;
    int count() const; // messages seen in this scope
};

// The first memory type of the fixture's physical device in `bits` with all of `want` (exits if none).
std::uint32_t find_memory_type(std::uint32_t bits, VkMemoryPropertyFlags want);

using buffer = rtas_support::buffer;

// A buffer with its own memory and a device address. host_visible: HOST_VISIBLE|HOST_COHERENT, mapped.
buffer make_buffer(VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible = true);
void destroy(buffer& b);
// usage for vertex/index input of AS builds
inline constexpr VkBufferUsageFlags geometry_usage =
    VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR | VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT |
    VK_BUFFER_USAGE_STORAGE_BUFFER_BIT;

// One primary command buffer, begun (ONE_TIME_SUBMIT).
VkCommandBuffer begin_commands();
// Ends, submits, waits on a fence, frees the command buffer. Test-side only.
void submit_and_wait(VkCommandBuffer cmd);

// A full memory barrier from everything to everything (test-side convenience between unrelated phases).
void full_barrier(VkCommandBuffer cmd);

struct ray {
    float origin[3];
    float tmin;
    float dir[3];
    float tmax;
};

struct hit {
    float t;
    std::int32_t custom_index;
    std::int32_t instance_id;
    std::int32_t primitive_id;
    std::int32_t geometry_index;
    std::uint32_t committed;
    std::uint32_t candidates;
    std::uint32_t front_face;
};
static_assert(sizeof(hit) == 32);

struct trace_options {
    std::uint32_t ray_flags = 0;     // gl_RayFlags*: 1 = Opaque, 4 = TerminateOnFirstHit, ...
    std::uint32_t cull_mask = 0xFF;
    bool confirm_candidates = false; // confirm non-opaque candidates (an alpha test that passes)
    // Pipeline path only: record a barrier AS build -> ray-tracing shader before tracing. Tests order their TLAS
    // builds before the COMPUTE stage (the ray-query path); this carries that order over to the ray-tracing stage.
    // A test that checks a library's own reader barrier (reader_stages including the ray-tracing stage) sets false.
    bool rt_stage_barrier = true;
};

// Traces rays against a TLAS: with ray queries in a compute pipeline (tests/support/trace.comp) when the device has
// them, else with a minimal ray-tracing pipeline (trace.rgen, .rmiss, .rchit, .rahit; SBT laid out from
// VkPhysicalDeviceRayTracingPipelinePropertiesKHR). Both write the same `hit` records: t, instance custom index,
// instance id, geometry index, primitive index, front face, and the number of non-opaque candidates (ray query:
// candidate triangle intersections; pipeline: any-hit invocations). Instances must use SBT record offset 0.
class tracer {
public:
    explicit tracer(std::uint32_t max_rays = 1u << 16);
    // Any compute shader of the same shape: TLAS at set 0 `tlas_binding`, a readonly SSBO of input items at
    // tlas_binding + 1, an SSBO of output items at tlas_binding + 2, 16 bytes of push constants, local size 64.
    // Always the compute path (the shaders use ray queries): guard such tests with require_ray_query().
    tracer(std::span<const std::uint32_t> spirv, std::uint32_t max_items, std::size_t in_stride, std::size_t out_stride,
           std::uint32_t tlas_binding);
    ~tracer();
    tracer(const tracer&) = delete;
    tracer& operator=(const tracer&) = delete;

    // Records the dispatch into `cmd` (no barrier of its own: the caller orders the TLAS build before it).
    // Results are valid after the command buffer completed: read them with results().
    void record(VkCommandBuffer cmd, VkAccelerationStructureKHR tlas, std::span<const ray> rays,
                const trace_options& opt = {});
    std::vector<hit> results() const;

    // The generic form: `count` input items of in_stride bytes, push constants as given.
    void record_items(VkCommandBuffer cmd, VkAccelerationStructureKHR tlas, const void* items, std::uint32_t count,
                      const std::uint32_t push[4]);
    // The output items of the last completed record_items, as T (sizeof(T) == out_stride).
    template <class T>
    std::vector<T> items() const {
        std::vector<T> out(count_);
        std::memcpy(out.data(), hits_.mapped, sizeof(T) * count_);
        return out;
    }

    // Convenience: own command buffer with a build->trace barrier, submit, wait, read back.
    std::vector<hit> trace(VkAccelerationStructureKHR tlas, std::span<const ray> rays, const trace_options& opt = {});

    bool uses_pipeline() const { return sbt_.handle != VK_NULL_HANDLE; }

private:
    void init(std::span<const std::uint32_t> spirv, std::size_t in_stride, std::size_t out_stride);
    void init_pipeline();
    void init_descriptors(VkShaderStageFlags stages, std::size_t in_stride, std::size_t out_stride);

    std::uint32_t max_rays_;
    std::uint32_t count_ = 0;
    std::uint32_t tlas_binding_ = 0;
    std::size_t in_stride_ = 0;
    bool rt_stage_barrier_ = true;
    VkDescriptorSetLayout set_layout_ = VK_NULL_HANDLE;
    VkPipelineLayout layout_ = VK_NULL_HANDLE;
    VkPipeline pipeline_ = VK_NULL_HANDLE;
    VkDescriptorPool pool_ = VK_NULL_HANDLE;
    VkDescriptorSet set_ = VK_NULL_HANDLE;
    buffer rays_{};
    buffer hits_{};
    // Ray-tracing pipeline path: the shader binding table (raygen, miss, hit group regions) and its regions.
    buffer sbt_{};
    VkStridedDeviceAddressRegionKHR raygen_region_{}, miss_region_{}, hit_region_{}, callable_region_{};
};

// ---- acceleration structures built by hand (test-side reference path, straight through the dispatch table) ----
struct hand_as {
    buffer storage;
    buffer scratch;
    buffer input; // instance data of a TLAS, or vertex+index data of a BLAS made by hand_triangle_blas
    VkAccelerationStructureKHR handle = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
};
// Records one build of one geometry into cmd (own storage and scratch). The caller orders BLAS before TLAS builds.
hand_as hand_build(VkCommandBuffer cmd, VkAccelerationStructureTypeKHR type, const VkAccelerationStructureGeometryKHR& geom,
                   std::uint32_t primitives);
// A BLAS of one triangle geometry (opaque unless told otherwise) from xyz float vertices and u32 indices.
hand_as hand_triangle_blas(VkCommandBuffer cmd, std::span<const float> xyz, std::span<const std::uint32_t> indices,
                           bool opaque = true);
// A TLAS over instances (copied into its own host-visible buffer).
hand_as hand_tlas(VkCommandBuffer cmd, std::span<const VkAccelerationStructureInstanceKHR> instances);
// AS build write -> AS build read, for a BLAS build followed by a TLAS build in one command buffer.
void blas_to_tlas_barrier(VkCommandBuffer cmd);
void destroy(hand_as& a);

// ---- CPU reference geometry ----
struct vec3 { float x, y, z; };

// Möller–Trumbore: distance along dir (not normalised) to the triangle, or a negative value on a miss.
float intersect_triangle(const vec3& o, const vec3& d, const vec3& a, const vec3& b, const vec3& c);

// Applies a row-major 3x4 transform to a point.
vec3 transform_point(const float m[12], const vec3& p);

struct cpu_triangle {
    vec3 a, b, c;
    std::int32_t custom_index;
    std::int32_t instance_id;
    std::int32_t primitive_id;
    std::int32_t geometry_index;
    bool opaque = true;
};

// Closest hit among world-space triangles within [tmin, tmax]; committed = 0 on a miss. Non-opaque triangles
// count as hits (candidates confirmed) when `confirm` is true, and are ignored otherwise.
hit cpu_trace(std::span<const cpu_triangle> tris, const ray& r, bool confirm = true);

} // namespace rtas_test
