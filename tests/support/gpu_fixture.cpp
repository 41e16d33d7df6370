#define DOCTEST_CONFIG_IMPLEMENT
#include "gpu_fixture.hpp"

#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <string>

#include "rtas_gpu_fixture_shaders.hpp"
#include <rtas/vulkan/descriptors.hpp>
#include <rtas/vulkan/device_limits.hpp>

namespace rtas_test {
namespace {

std::mutex g_mutex;
int g_messages = 0;
int g_outside_test = 0;
struct expectation { std::string needle; int matched = 0; };
std::vector<expectation*> g_expectations;
bool g_deliberate = false;
int g_deliberate_count = 0;
gpu_context* g_context = nullptr;

void check(VkResult r, const char* what) {
    if (r != VK_SUCCESS) {
        std::fprintf(stderr, "rtas_test: %s failed: VkResult %d\n", what, static_cast<int>(r));
        std::exit(1);
    }
}

void on_message(VkDebugUtilsMessageSeverityFlagBitsEXT severity, const char* text, void*) {
    std::lock_guard lock(g_mutex);
    for (auto* e : g_expectations) {
        if (std::strstr(text, e->needle.c_str()) != nullptr) {
            ++e->matched;
            return;
        }
    }
    if (g_deliberate) ++g_deliberate_count;
    else ++g_messages;
    std::fprintf(stderr, "%sVALIDATION %s: %s\n", g_deliberate ? "(deliberate) " : "",
                 severity >= VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT ? "ERROR" : "WARNING", text);
    if (doctest::is_running_in_test) FAIL_CHECK("validation message: " << std::string(text));
    else ++g_outside_test;
}

bool ci() {
    const char* v = std::getenv("CI");
    return v != nullptr && std::strcmp(v, "true") == 0;
}

[[noreturn]] void no_device(const std::string& why) {
    if (ci()) {
        std::fprintf(stderr, "rtas_test: FAIL: no ray-tracing device (%s); under CI=true GPU tests may not skip\n",
                     why.c_str());
        std::exit(1);
    }
    std::fprintf(stderr, "rtas_test: SKIP: no ray-tracing device (%s)\n", why.c_str());
    std::exit(77);
}

bool env_flag(const char* name) {
    const char* v = std::getenv(name);
    return v != nullptr && std::strcmp(v, "1") == 0;
}
std::uint32_t env_number(const char* name, std::uint32_t fallback) {
    const char* v = std::getenv(name);
    return v != nullptr ? static_cast<std::uint32_t>(std::strtoul(v, nullptr, 0)) : fallback;
}

bool g_nvsim_checked = false;

// RTAS_EXPECT_NVSIM=1 (the gpu.<test>.nvsim entries): the device must show every property tests/nvsim's layer fakes,
// with the values its NVSIM_* variables ask for. Lavapipe alone shows none of them (scratch alignment 8, shader group
// alignments 32/16, one memory type, ray query), so a layer that did not load fails here instead of passing as a
// plain rerun of the test. Runs before the device line is printed, so a failed check is no "ran" executable for
// scripts/test's count.
void check_nvsim(const gpu_context& c, const VkPhysicalDeviceAccelerationStructurePropertiesKHR& as) {
    std::string wrong;
    auto expect = [&](const char* what, std::uint32_t seen, std::uint32_t want) {
        if (seen != want)
            wrong += std::string(" ") + what + " " + std::to_string(seen) + " (want " + std::to_string(want) + ")";
    };
    const bool hide_ray_query = env_number("NVSIM_KEEP_RAY_QUERY", 0) == 0;
    if (hide_ray_query && (c.ray_query || !c.trace_with_pipeline)) wrong += " ray query still enabled";
    if (!c.ray_tracing_pipeline) wrong += " no ray-tracing pipeline";
    expect("scratch alignment", static_cast<std::uint32_t>(as.minAccelerationStructureScratchOffsetAlignment),
           env_number("NVSIM_SCRATCH_ALIGN", 128));
    expect("shader group base alignment", c.rt_properties.shaderGroupBaseAlignment, env_number("NVSIM_BASE_ALIGN", 64));
    expect("shader group handle alignment", c.rt_properties.shaderGroupHandleAlignment,
           env_number("NVSIM_HANDLE_ALIGN", 32));
    if (env_number("NVSIM_MEMTYPES", 0) != 0) {
        expect("memory types", c.memory.memoryTypeCount, 3);
        const VkMemoryPropertyFlags type0 = c.memory.memoryTypeCount > 0 ? c.memory.memoryTypes[0].propertyFlags : 0;
        if (type0 & VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT)
            wrong += " memory type 0 is host-visible";
    }
    if (!wrong.empty()) {
        std::fprintf(stderr, "rtas_test: FAIL: RTAS_EXPECT_NVSIM=1 but the device is not the simulated NVIDIA one:%s "
                     "(VK_LAYER_RTAS_nvsim not loaded below validation?)\n", wrong.c_str());
        std::exit(1);
    }
    g_nvsim_checked = true;
}

gpu_context* create_context() {
    if (volkInitialize() != VK_SUCCESS) no_device("no Vulkan loader");
    auto inst = rtas_support::create_instance({.get_instance_proc_addr = vkGetInstanceProcAddr,
                                               .application_name = "rtas-tests",
                                               .api_version = VK_API_VERSION_1_3,
                                               .validation = rtas_support::validation::required,
                                               .on_message = on_message});
    if (!inst) {
        if (inst.vk_result() == VK_ERROR_INCOMPATIBLE_DRIVER)
            no_device("no Vulkan driver (vkCreateInstance: VK_ERROR_INCOMPATIBLE_DRIVER)");
        std::fprintf(stderr, "rtas_test: FAIL: %s\n", inst.error().message.c_str());
        std::exit(1);
    }
    auto* c = new gpu_context{};
    c->inst = std::move(*inst);
    volkLoadInstanceOnly(c->inst.handle);

    // Ray query and the ray-tracing pipeline where both exist (lavapipe), else whichever one the device has (the
    // NVIDIA H100/H200 of the device machine: the pipeline only).
    const rtas::vk::feature_request wanted[] = {{.ray_query = true, .ray_tracing_pipeline = true},
                                                {.ray_query = true, .ray_tracing_pipeline = false},
                                                {.ray_query = false, .ray_tracing_pipeline = true}};
    auto candidates = rtas_support::list_devices(c->inst, wanted);
    if (!candidates) no_device(candidates.error().message);
    auto chosen = rtas_support::pick_device(*candidates);
    if (!chosen) no_device(chosen.error().message);

    VkPhysicalDeviceVulkan13Features v13{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_3_FEATURES};
    v13.synchronization2 = VK_TRUE;
    auto dev = rtas_support::create_device(c->inst, (*candidates)[*chosen], {.extra_features = &v13});
    if (!dev) {
        std::fprintf(stderr, "rtas_test: %s\n", dev.error().message.c_str());
        std::exit(1);
    }
    static_cast<rtas_support::device_context&>(*c) = std::move(*dev);
    c->device_name = c->properties.deviceName;
    c->driver_id = c->driver.driverID;
    volkLoadDevice(c->device);

    c->ray_query = c->features.ray_query;
    c->ray_tracing_pipeline = c->features.ray_tracing_pipeline;
    const char* trace_env = std::getenv("RTAS_TEST_TRACE");
    c->trace_with_pipeline = !c->ray_query || (c->ray_tracing_pipeline && trace_env != nullptr &&
                                               std::strcmp(trace_env, "pipeline") == 0);
    VkPhysicalDeviceAccelerationStructurePropertiesKHR as_properties{
        VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR};
    VkPhysicalDeviceProperties2 p2{VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2};
    p2.pNext = &as_properties;
    if (c->ray_tracing_pipeline) as_properties.pNext = &c->rt_properties;
    vkGetPhysicalDeviceProperties2(c->physical_device, &p2);
    c->rt_properties.pNext = nullptr;
    if (env_flag("RTAS_EXPECT_NVSIM")) check_nvsim(*c, as_properties);
    std::fprintf(stderr, "rtas_test: device '%s', Vulkan %u.%u, validation + synchronization validation on, "
                 "rays traced by %s, scratch alignment %u\n", c->device_name.c_str(),
                 VK_API_VERSION_MAJOR(c->properties.apiVersion), VK_API_VERSION_MINOR(c->properties.apiVersion),
                 c->trace_with_pipeline ? "ray-tracing pipeline" : "ray query",
                 as_properties.minAccelerationStructureScratchOffsetAlignment);
    if (g_nvsim_checked)
        std::fprintf(stderr, "rtas_test: nvsim active: ray query %s, scratch alignment %u, shader group alignment "
                     "%u/%u, %u memory types\n", c->ray_query ? "kept" : "hidden",
                     static_cast<std::uint32_t>(as_properties.minAccelerationStructureScratchOffsetAlignment),
                     c->rt_properties.shaderGroupBaseAlignment, c->rt_properties.shaderGroupHandleAlignment,
                     c->memory.memoryTypeCount);
    return c;
}

void destroy_context() {
    if (g_context == nullptr) return;
    gpu_context* c = g_context;
    rtas_support::destroy(*c);
    rtas_support::destroy(c->inst);
    delete c;
    g_context = nullptr;
}

} // namespace

std::uint32_t find_memory_type(std::uint32_t bits, VkMemoryPropertyFlags want) {
    if (auto type = rtas_support::find_memory_type(gpu().memory, bits, want)) return *type;
    std::fprintf(stderr, "rtas_test: no memory type for flags %u\n", want);
    std::exit(1);
}

gpu_context& gpu() {
    if (g_context == nullptr) g_context = create_context();
    return *g_context;
}

deliberate_validation_failure::deliberate_validation_failure() {
    std::lock_guard lock(g_mutex);
    g_deliberate = true;
    g_deliberate_count = 0;
}
deliberate_validation_failure::~deliberate_validation_failure() {
    std::lock_guard lock(g_mutex);
    g_deliberate = false;
}
int deliberate_validation_failure::count() const {
    std::lock_guard lock(g_mutex);
    return g_deliberate_count;
}

bool require_ray_query(const char* what) {
    if (gpu().ray_query) return true;
    // Under the nvsim layer ray query is hidden on purpose, as on the NVIDIA machine; the same cases run in the
    // plain entries, so the tag tells scripts/test this skip is expected.
    std::fprintf(stderr, "rtas_test: SKIP-CASE %s(needs VK_KHR_ray_query): %s\n",
                 env_flag("RTAS_EXPECT_NVSIM") ? "[nvsim] " : "", what);
    // As a std::string: doctest prints a const char* as its address.
    MESSAGE("skipped on this device (no VK_KHR_ray_query): " << std::string(what));
    return false;
}

bool require_second_compute_family(const char* what) {
    auto& c = gpu();
    std::uint32_t n = 0;
    vkGetPhysicalDeviceQueueFamilyProperties(c.physical_device, &n, nullptr);
    std::vector<VkQueueFamilyProperties> families(n);
    vkGetPhysicalDeviceQueueFamilyProperties(c.physical_device, &n, families.data());
    for (std::uint32_t i = 0; i < n; ++i)
        if (i != c.queue_family && (families[i].queueFlags & VK_QUEUE_COMPUTE_BIT)) return true;
    std::fprintf(stderr, "rtas_test: SKIP-CASE [one-queue-family] (needs a second queue family with compute): %s\n", what);
    MESSAGE("skipped on this device (one queue family): " << std::string(what));
    return false;
}

int validation_message_count() {
    std::lock_guard lock(g_mutex);
    return g_messages;
}

expect_validation::expect_validation(std::string needle) : needle_(std::move(needle)) {
    std::lock_guard lock(g_mutex);
    g_expectations.push_back(new expectation{needle_, 0});
}
expect_validation::~expect_validation() {
    std::lock_guard lock(g_mutex);
    for (auto it = g_expectations.begin(); it != g_expectations.end(); ++it)
        if ((*it)->needle == needle_) { delete *it; g_expectations.erase(it); break; }
}
int expect_validation::matched() const {
    std::lock_guard lock(g_mutex);
    for (auto* e : g_expectations)
        if (e->needle == needle_) return e->matched;
    return 0;
}

buffer make_buffer(VkDeviceSize size, VkBufferUsageFlags usage, bool host_visible) {
    auto b = rtas_support::make_buffer(gpu(), size, usage,
                                       host_visible ? rtas_support::memory_kind::host_visible
                                                    : rtas_support::memory_kind::device_local);
    if (!b) {
        std::fprintf(stderr, "rtas_test: make_buffer: %s\n", b.error().message.c_str());
        std::exit(1);
    }
    return *b;
}

void destroy(buffer& b) { rtas_support::destroy(gpu(), b); }

VkCommandBuffer begin_commands() {
    auto& c = gpu();
    auto cmd = rtas_support::allocate_commands(c);
    if (!cmd) {
        std::fprintf(stderr, "rtas_test: %s\n", cmd.error().message.c_str());
        std::exit(1);
    }
    if (auto r = rtas_support::begin_commands(c, *cmd); !r) {
        std::fprintf(stderr, "rtas_test: %s\n", r.error().message.c_str());
        std::exit(1);
    }
    return *cmd;
}

void submit_and_wait(VkCommandBuffer cmd) {
    auto& c = gpu();
    if (auto r = rtas_support::submit_and_wait(c, cmd); !r) {
        std::fprintf(stderr, "rtas_test: %s\n", r.error().message.c_str());
        std::exit(1);
    }
    vkFreeCommandBuffers(c.device, c.pool, 1, &cmd);
}

void full_barrier(VkCommandBuffer cmd) {
    VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    mb.srcAccessMask = VK_ACCESS_MEMORY_WRITE_BIT | VK_ACCESS_MEMORY_READ_BIT;
    mb.dstAccessMask = VK_ACCESS_MEMORY_WRITE_BIT | VK_ACCESS_MEMORY_READ_BIT;
    vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, 0, 1, &mb, 0,
                         nullptr, 0, nullptr);
}

// ---- tracer ----

tracer::tracer(std::uint32_t max_rays) : max_rays_(max_rays) {
    if (gpu().trace_with_pipeline) init_pipeline();
    else init(std::span<const std::uint32_t>(trace_comp, sizeof(trace_comp) / 4), sizeof(ray), sizeof(hit));
}

tracer::tracer(std::span<const std::uint32_t> spirv, std::uint32_t max_items, std::size_t in_stride,
               std::size_t out_stride, std::uint32_t tlas_binding)
    : max_rays_(max_items), tlas_binding_(tlas_binding) {
    init(spirv, in_stride, out_stride);
}

namespace {
VkShaderModule make_module(std::span<const std::uint32_t> spirv) {
    VkShaderModuleCreateInfo smci{VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO};
    smci.codeSize = spirv.size_bytes();
    smci.pCode = spirv.data();
    VkShaderModule module = VK_NULL_HANDLE;
    check(vkCreateShaderModule(gpu().device, &smci, nullptr, &module), "vkCreateShaderModule");
    return module;
}
template <std::size_t N>
std::span<const std::uint32_t> words(const std::uint32_t (&a)[N]) { return {a, N}; }
} // namespace

void tracer::init(std::span<const std::uint32_t> spirv, std::size_t in_stride, std::size_t out_stride) {
    auto& c = gpu();
    init_descriptors(VK_SHADER_STAGE_COMPUTE_BIT, in_stride, out_stride);
    VkShaderModule module = make_module(spirv);
    VkComputePipelineCreateInfo cpci{VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO};
    cpci.stage = {VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, nullptr, 0, VK_SHADER_STAGE_COMPUTE_BIT, module,
                  "main", nullptr};
    cpci.layout = layout_;
    check(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cpci, nullptr, &pipeline_), "vkCreateComputePipelines");
    vkDestroyShaderModule(c.device, module, nullptr);
}

// Raygen (group 0), miss (group 1), one triangles hit group of closest hit + any hit (group 2); the SBT's layout is
// rtas_support's (one region per group, each at shaderGroupBaseAlignment).
void tracer::init_pipeline() {
    auto& c = gpu();
    const VkShaderStageFlags stages = VK_SHADER_STAGE_RAYGEN_BIT_KHR | VK_SHADER_STAGE_MISS_BIT_KHR |
                                      VK_SHADER_STAGE_CLOSEST_HIT_BIT_KHR | VK_SHADER_STAGE_ANY_HIT_BIT_KHR;
    init_descriptors(stages, sizeof(ray), sizeof(hit));
    VkShaderModule modules[4] = {make_module(words(trace_rgen)), make_module(words(trace_rmiss)),
                                 make_module(words(trace_rchit)), make_module(words(trace_rahit))};
    const VkShaderStageFlagBits stage_bits[4] = {VK_SHADER_STAGE_RAYGEN_BIT_KHR, VK_SHADER_STAGE_MISS_BIT_KHR,
                                                 VK_SHADER_STAGE_CLOSEST_HIT_BIT_KHR, VK_SHADER_STAGE_ANY_HIT_BIT_KHR};
    VkPipelineShaderStageCreateInfo st[4]{};
    for (int i = 0; i < 4; ++i)
        st[i] = {VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO, nullptr, 0, stage_bits[i], modules[i], "main", nullptr};
    VkRayTracingShaderGroupCreateInfoKHR groups[3]{};
    for (auto& g : groups) {
        g.sType = VK_STRUCTURE_TYPE_RAY_TRACING_SHADER_GROUP_CREATE_INFO_KHR;
        g.generalShader = g.closestHitShader = g.anyHitShader = g.intersectionShader = VK_SHADER_UNUSED_KHR;
    }
    groups[0].type = VK_RAY_TRACING_SHADER_GROUP_TYPE_GENERAL_KHR;
    groups[0].generalShader = 0;
    groups[1].type = VK_RAY_TRACING_SHADER_GROUP_TYPE_GENERAL_KHR;
    groups[1].generalShader = 1;
    groups[2].type = VK_RAY_TRACING_SHADER_GROUP_TYPE_TRIANGLES_HIT_GROUP_KHR;
    groups[2].closestHitShader = 2;
    groups[2].anyHitShader = 3;
    VkRayTracingPipelineCreateInfoKHR rci{VK_STRUCTURE_TYPE_RAY_TRACING_PIPELINE_CREATE_INFO_KHR};
    rci.stageCount = 4;
    rci.pStages = st;
    rci.groupCount = 3;
    rci.pGroups = groups;
    rci.maxPipelineRayRecursionDepth = 1;
    rci.layout = layout_;
    check(vkCreateRayTracingPipelinesKHR(c.device, VK_NULL_HANDLE, VK_NULL_HANDLE, 1, &rci, nullptr, &pipeline_),
          "vkCreateRayTracingPipelinesKHR");
    for (auto m : modules) vkDestroyShaderModule(c.device, m, nullptr);

    const auto layout = rtas_support::sbt_layout_for(c.rt_properties, 3);
    std::vector<std::uint8_t> handles(3 * layout.handle_size);
    check(vkGetRayTracingShaderGroupHandlesKHR(c.device, pipeline_, 0, 3, handles.size(), handles.data()),
          "vkGetRayTracingShaderGroupHandlesKHR");
    sbt_ = make_buffer(layout.buffer_size, VK_BUFFER_USAGE_SHADER_BINDING_TABLE_BIT_KHR);
    const auto regions = rtas_support::write_raygen_miss_hit_sbt(layout, handles, sbt_.mapped, sbt_.address);
    raygen_region_ = regions.raygen;
    miss_region_ = regions.miss;
    hit_region_ = regions.hit;
    callable_region_ = regions.callable;
}

void tracer::init_descriptors(VkShaderStageFlags stages, std::size_t in_stride, std::size_t out_stride) {
    auto& c = gpu();
    in_stride_ = in_stride;
    const std::uint32_t b = tlas_binding_;
    VkDescriptorSetLayoutBinding bindings[3] = {
        rtas::vk::tlas_layout_binding({.set = 0, .binding = b, .stages = stages}),
        {b + 1, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, stages, nullptr},
        {b + 2, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, stages, nullptr},
    };
    VkDescriptorSetLayoutCreateInfo lci{VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO};
    lci.bindingCount = 3;
    lci.pBindings = bindings;
    check(vkCreateDescriptorSetLayout(c.device, &lci, nullptr, &set_layout_), "vkCreateDescriptorSetLayout");
    VkPushConstantRange pcr{stages, 0, 16};
    VkPipelineLayoutCreateInfo plci{VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO};
    plci.setLayoutCount = 1;
    plci.pSetLayouts = &set_layout_;
    plci.pushConstantRangeCount = 1;
    plci.pPushConstantRanges = &pcr;
    check(vkCreatePipelineLayout(c.device, &plci, nullptr, &layout_), "vkCreatePipelineLayout");

    VkDescriptorPoolSize sizes[2] = {{VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1},
                                     {VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 2}};
    VkDescriptorPoolCreateInfo dpci{VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO};
    dpci.maxSets = 1;
    dpci.poolSizeCount = 2;
    dpci.pPoolSizes = sizes;
    check(vkCreateDescriptorPool(c.device, &dpci, nullptr, &pool_), "vkCreateDescriptorPool");
    VkDescriptorSetAllocateInfo dsai{VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO};
    dsai.descriptorPool = pool_;
    dsai.descriptorSetCount = 1;
    dsai.pSetLayouts = &set_layout_;
    check(vkAllocateDescriptorSets(c.device, &dsai, &set_), "vkAllocateDescriptorSets");
    rays_ = make_buffer(in_stride * max_rays_, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT);
    hits_ = make_buffer(out_stride * max_rays_, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT);
}

tracer::~tracer() {
    auto& c = gpu();
    destroy(rays_);
    destroy(hits_);
    if (sbt_.handle) destroy(sbt_);
    vkDestroyDescriptorPool(c.device, pool_, nullptr);
    vkDestroyPipeline(c.device, pipeline_, nullptr);
    vkDestroyPipelineLayout(c.device, layout_, nullptr);
    vkDestroyDescriptorSetLayout(c.device, set_layout_, nullptr);
}

void tracer::record(VkCommandBuffer cmd, VkAccelerationStructureKHR tlas, std::span<const ray> rays,
                    const trace_options& opt) {
    const std::uint32_t push[4] = {static_cast<std::uint32_t>(rays.size()), opt.ray_flags, opt.cull_mask,
                                   opt.confirm_candidates ? 1u : 0u};
    rt_stage_barrier_ = opt.rt_stage_barrier;
    record_items(cmd, tlas, rays.data(), static_cast<std::uint32_t>(rays.size()), push);
}

void tracer::record_items(VkCommandBuffer cmd, VkAccelerationStructureKHR tlas, const void* items,
                          std::uint32_t count, const std::uint32_t push[4]) {
    auto& c = gpu();
    REQUIRE(count <= max_rays_);
    count_ = count;
    std::memcpy(rays_.mapped, items, in_stride_ * count);
    REQUIRE(rtas::vk::write_tlas_descriptor(c.d, set_, tlas, tlas_binding_));
    VkDescriptorBufferInfo rinfo{rays_.handle, 0, VK_WHOLE_SIZE};
    VkDescriptorBufferInfo hinfo{hits_.handle, 0, VK_WHOLE_SIZE};
    VkWriteDescriptorSet w[2]{};
    for (std::uint32_t i = 0; i < 2; ++i) {
        w[i].sType = VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET;
        w[i].dstSet = set_;
        w[i].dstBinding = tlas_binding_ + i + 1;
        w[i].descriptorCount = 1;
        w[i].descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_BUFFER;
    }
    w[0].pBufferInfo = &rinfo;
    w[1].pBufferInfo = &hinfo;
    vkUpdateDescriptorSets(c.device, 2, w, 0, nullptr);
    if (uses_pipeline()) {
        if (rt_stage_barrier_) {
            VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
            mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
            mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
            vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                                 VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR, 0, 1, &mb, 0, nullptr, 0, nullptr);
        }
        const VkShaderStageFlags stages = VK_SHADER_STAGE_RAYGEN_BIT_KHR | VK_SHADER_STAGE_MISS_BIT_KHR |
                                          VK_SHADER_STAGE_CLOSEST_HIT_BIT_KHR | VK_SHADER_STAGE_ANY_HIT_BIT_KHR;
        vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_RAY_TRACING_KHR, pipeline_);
        vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_RAY_TRACING_KHR, layout_, 0, 1, &set_, 0, nullptr);
        vkCmdPushConstants(cmd, layout_, stages, 0, 16, push);
        vkCmdTraceRaysKHR(cmd, &raygen_region_, &miss_region_, &hit_region_, &callable_region_, count_, 1, 1);
        VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb,
                             0, nullptr, 0, nullptr);
        return;
    }
    vkCmdBindPipeline(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, pipeline_);
    vkCmdBindDescriptorSets(cmd, VK_PIPELINE_BIND_POINT_COMPUTE, layout_, 0, 1, &set_, 0, nullptr);
    vkCmdPushConstants(cmd, layout_, VK_SHADER_STAGE_COMPUTE_BIT, 0, 16, push);
    vkCmdDispatch(cmd, (count_ + 63) / 64, 1, 1);
    // Make the shader's writes visible to the host read after the fence.
    VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
    mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
    vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0, nullptr,
                         0, nullptr);
}

std::vector<hit> tracer::results() const {
    std::vector<hit> out(count_);
    std::memcpy(out.data(), hits_.mapped, sizeof(hit) * count_);
    return out;
}

std::vector<hit> tracer::trace(VkAccelerationStructureKHR tlas, std::span<const ray> rays, const trace_options& opt) {
    VkCommandBuffer cmd = begin_commands();
    VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR | VK_ACCESS_SHADER_READ_BIT;
    vkCmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                         VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, 0, 1, &mb, 0, nullptr, 0, nullptr);
    record(cmd, tlas, rays, opt);
    submit_and_wait(cmd);
    return results();
}

// ---- hand-built acceleration structures ----

hand_as hand_build(VkCommandBuffer cmd, VkAccelerationStructureTypeKHR type, const VkAccelerationStructureGeometryKHR& geom,
                   std::uint32_t primitives) {
    const auto& d = gpu().d;
    VkAccelerationStructureBuildGeometryInfoKHR info{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_GEOMETRY_INFO_KHR};
    info.type = type;
    info.flags = VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR;
    info.mode = VK_BUILD_ACCELERATION_STRUCTURE_MODE_BUILD_KHR;
    info.geometryCount = 1;
    info.pGeometries = &geom;
    VkAccelerationStructureBuildSizesInfoKHR sizes{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR};
    d.GetAccelerationStructureBuildSizesKHR(d.device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &info,
                                            &primitives, &sizes);
    hand_as out;
    out.storage = make_buffer(sizes.accelerationStructureSize, VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_STORAGE_BIT_KHR, false);
    VkAccelerationStructureCreateInfoKHR ci{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_CREATE_INFO_KHR};
    ci.buffer = out.storage.handle;
    ci.size = sizes.accelerationStructureSize;
    ci.type = type;
    check(d.CreateAccelerationStructureKHR(d.device, &ci, nullptr, &out.handle), "vkCreateAccelerationStructureKHR");
    // The scratch address must be a multiple of minAccelerationStructureScratchOffsetAlignment (VUID-...-03710);
    // a buffer's own address need not be, so the buffer is padded and the address rounded up.
    static const VkDeviceSize scratch_align = std::max<VkDeviceSize>(
        1, rtas::vk::query_acceleration_structure_properties(d).minAccelerationStructureScratchOffsetAlignment);
    out.scratch = make_buffer(std::max<VkDeviceSize>(sizes.buildScratchSize, 16) + scratch_align - 1,
                              VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, false);
    info.dstAccelerationStructure = out.handle;
    info.scratchData.deviceAddress = (out.scratch.address + scratch_align - 1) / scratch_align * scratch_align;
    VkAccelerationStructureBuildRangeInfoKHR range{primitives, 0, 0, 0};
    const VkAccelerationStructureBuildRangeInfoKHR* ranges = &range;
    d.CmdBuildAccelerationStructuresKHR(cmd, 1, &info, &ranges);
    VkAccelerationStructureDeviceAddressInfoKHR ai{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_DEVICE_ADDRESS_INFO_KHR};
    ai.accelerationStructure = out.handle;
    out.address = d.GetAccelerationStructureDeviceAddressKHR(d.device, &ai);
    return out;
}

hand_as hand_triangle_blas(VkCommandBuffer cmd, std::span<const float> xyz, std::span<const std::uint32_t> indices,
                           bool opaque) {
    buffer input = make_buffer(xyz.size_bytes() + indices.size_bytes(), geometry_usage);
    std::memcpy(input.mapped, xyz.data(), xyz.size_bytes());
    std::memcpy(static_cast<char*>(input.mapped) + xyz.size_bytes(), indices.data(), indices.size_bytes());
    VkAccelerationStructureGeometryKHR g{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR};
    g.geometryType = VK_GEOMETRY_TYPE_TRIANGLES_KHR;
    g.flags = opaque ? VK_GEOMETRY_OPAQUE_BIT_KHR : 0;
    auto& t = g.geometry.triangles;
    t.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_TRIANGLES_DATA_KHR;
    t.vertexFormat = VK_FORMAT_R32G32B32_SFLOAT;
    t.vertexData.deviceAddress = input.address;
    t.vertexStride = 3 * sizeof(float);
    t.maxVertex = static_cast<std::uint32_t>(xyz.size() / 3 - 1);
    t.indexType = VK_INDEX_TYPE_UINT32;
    t.indexData.deviceAddress = input.address + xyz.size_bytes();
    hand_as out = hand_build(cmd, VK_ACCELERATION_STRUCTURE_TYPE_BOTTOM_LEVEL_KHR, g,
                             static_cast<std::uint32_t>(indices.size() / 3));
    out.input = input;
    return out;
}

hand_as hand_tlas(VkCommandBuffer cmd, std::span<const VkAccelerationStructureInstanceKHR> instances) {
    buffer input = make_buffer(std::max<std::size_t>(instances.size_bytes(), 64), geometry_usage);
    std::memcpy(input.mapped, instances.data(), instances.size_bytes());
    VkAccelerationStructureGeometryKHR g{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_KHR};
    g.geometryType = VK_GEOMETRY_TYPE_INSTANCES_KHR;
    g.geometry.instances.sType = VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_GEOMETRY_INSTANCES_DATA_KHR;
    g.geometry.instances.data.deviceAddress = input.address;
    hand_as out = hand_build(cmd, VK_ACCELERATION_STRUCTURE_TYPE_TOP_LEVEL_KHR, g,
                             static_cast<std::uint32_t>(instances.size()));
    out.input = input;
    return out;
}

void blas_to_tlas_barrier(VkCommandBuffer cmd) {
    VkMemoryBarrier mb{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    mb.srcAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_WRITE_BIT_KHR;
    mb.dstAccessMask = VK_ACCESS_ACCELERATION_STRUCTURE_READ_BIT_KHR;
    gpu().d.CmdPipelineBarrier(cmd, VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR,
                               VK_PIPELINE_STAGE_ACCELERATION_STRUCTURE_BUILD_BIT_KHR, 0, 1, &mb, 0, nullptr, 0, nullptr);
}

void destroy(hand_as& a) {
    if (a.handle) gpu().d.DestroyAccelerationStructureKHR(gpu().device, a.handle, nullptr);
    destroy(a.storage);
    destroy(a.scratch);
    destroy(a.input);
    a = {};
}

// ---- CPU reference ----

float intersect_triangle(const vec3& o, const vec3& d, const vec3& a, const vec3& b, const vec3& c) {
    auto sub = [](vec3 p, vec3 q) { return vec3{p.x - q.x, p.y - q.y, p.z - q.z}; };
    auto cross = [](vec3 p, vec3 q) { return vec3{p.y * q.z - p.z * q.y, p.z * q.x - p.x * q.z, p.x * q.y - p.y * q.x}; };
    auto dot = [](vec3 p, vec3 q) { return p.x * q.x + p.y * q.y + p.z * q.z; };
    const vec3 e1 = sub(b, a), e2 = sub(c, a);
    const vec3 p = cross(d, e2);
    const float det = dot(e1, p);
    if (std::fabs(det) < 1e-12f) return -1.0f;
    const float inv = 1.0f / det;
    const vec3 s = sub(o, a);
    const float u = dot(s, p) * inv;
    if (u < 0.0f || u > 1.0f) return -1.0f;
    const vec3 q = cross(s, e1);
    const float v = dot(d, q) * inv;
    if (v < 0.0f || u + v > 1.0f) return -1.0f;
    return dot(e2, q) * inv;
}

vec3 transform_point(const float m[12], const vec3& p) {
    return {m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3], m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
            m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]};
}

hit cpu_trace(std::span<const cpu_triangle> tris, const ray& r, bool confirm) {
    hit h{-1.0f, -1, -1, -1, -1, 0, 0, 0};
    const vec3 o{r.origin[0], r.origin[1], r.origin[2]};
    const vec3 d{r.dir[0], r.dir[1], r.dir[2]};
    float best = r.tmax;
    for (const auto& t : tris) {
        if (!t.opaque && !confirm) continue;
        const float dist = intersect_triangle(o, d, t.a, t.b, t.c);
        if (dist >= r.tmin && dist <= best) {
            best = dist;
            h = {dist, t.custom_index, t.instance_id, t.primitive_id, t.geometry_index, 1, 0, 0};
        }
    }
    return h;
}

} // namespace rtas_test

int main(int argc, char** argv) {
    doctest::Context ctx(argc, argv);
    int rc = ctx.run();
    rtas_test::destroy_context();
    // Under RTAS_EXPECT_NVSIM=1 the run only counts if the fixture's device was made, and so checked.
    if (rtas_test::env_flag("RTAS_EXPECT_NVSIM") && !rtas_test::g_nvsim_checked && !ctx.shouldExit()) {
        std::fprintf(stderr, "rtas_test: FAIL: RTAS_EXPECT_NVSIM=1 but no test made the fixture's device\n");
        if (rc == 0) rc = 1;
    }
    if (rtas_test::g_outside_test > 0) {
        std::fprintf(stderr, "rtas_test: %d validation message(s) outside any test case\n", rtas_test::g_outside_test);
        if (rc == 0) rc = 1;
    }
    if (rc == 0 && rtas_test::g_messages == 0) {
        if (rtas_test::g_deliberate_count > 0)
            std::fprintf(stderr, "rtas_test: zero validation messages (besides %d provoked on purpose)\n",
                         rtas_test::g_deliberate_count);
        else
            std::fprintf(stderr, "rtas_test: zero validation messages\n");
    }
    return rc;
}
