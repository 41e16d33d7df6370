// bench_gpu section 4: trace throughput on Morton-ordered vs shuffled instances, by ray query (trace.comp) and by
// the ray-tracing pipeline (trace.rgen/.rmiss/.rchit), each where the device has it.
#include "bench_gpu.hpp"

#include "bench_trace_rchit_spv.h"
#include "bench_trace_rgen_spv.h"
#include "bench_trace_rmiss_spv.h"
#include "bench_trace_spv.h"

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 4. tracing

struct tracer {
    bool rt = false; // traced by the ray-tracing pipeline (else a compute shader with ray queries)
    VkShaderStageFlags stages = VK_SHADER_STAGE_COMPUTE_BIT;
    VkStridedDeviceAddressRegionKHR raygen{}, miss{}, hit{}, callable{};
    raw_buffer sbt;
    VkDescriptorSetLayout set_layout = VK_NULL_HANDLE;
    VkPipelineLayout layout = VK_NULL_HANDLE;
    VkPipeline pipeline = VK_NULL_HANDLE;
    VkDescriptorPool pool = VK_NULL_HANDLE;
    VkDescriptorSet set = VK_NULL_HANDLE;
    raw_buffer hits;
};

VkShaderModule make_module(context& c, const std::uint32_t* code, std::size_t bytes) {
    auto smci = make_info<VkShaderModuleCreateInfo>(VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO);
    smci.codeSize = bytes;
    smci.pCode = code;
    VkShaderModule module = VK_NULL_HANDLE;
    check(vkCreateShaderModule(c.device, &smci, nullptr, &module), "vkCreateShaderModule");
    return module;
}

// Raygen (group 0), miss (group 1), one triangles hit group with the closest-hit shader (group 2); the SBT's layout
// is rtas_support's (one region per group, each at shaderGroupBaseAlignment).
void make_rt_pipeline(context& c, tracer& t) {
    VkShaderModule modules[3] = {make_module(c, bench_trace_rgen_spv, sizeof bench_trace_rgen_spv),
                                 make_module(c, bench_trace_rmiss_spv, sizeof bench_trace_rmiss_spv),
                                 make_module(c, bench_trace_rchit_spv, sizeof bench_trace_rchit_spv)};
    const VkShaderStageFlagBits bits[3] = {VK_SHADER_STAGE_RAYGEN_BIT_KHR, VK_SHADER_STAGE_MISS_BIT_KHR,
                                           VK_SHADER_STAGE_CLOSEST_HIT_BIT_KHR};
    VkPipelineShaderStageCreateInfo st[3];
    VkRayTracingShaderGroupCreateInfoKHR groups[3];
    for (int i = 0; i < 3; ++i) {
        st[i] = make_info<VkPipelineShaderStageCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO);
        st[i].stage = bits[i];
        st[i].module = modules[i];
        st[i].pName = "main";
        groups[i] = make_info<VkRayTracingShaderGroupCreateInfoKHR>(VK_STRUCTURE_TYPE_RAY_TRACING_SHADER_GROUP_CREATE_INFO_KHR);
        groups[i].type = VK_RAY_TRACING_SHADER_GROUP_TYPE_GENERAL_KHR;
        groups[i].generalShader = groups[i].closestHitShader = groups[i].anyHitShader = groups[i].intersectionShader =
            VK_SHADER_UNUSED_KHR;
    }
    groups[0].generalShader = 0;
    groups[1].generalShader = 1;
    groups[2].type = VK_RAY_TRACING_SHADER_GROUP_TYPE_TRIANGLES_HIT_GROUP_KHR;
    groups[2].closestHitShader = 2;
    auto rci = make_info<VkRayTracingPipelineCreateInfoKHR>(VK_STRUCTURE_TYPE_RAY_TRACING_PIPELINE_CREATE_INFO_KHR);
    rci.stageCount = 3;
    rci.pStages = st;
    rci.groupCount = 3;
    rci.pGroups = groups;
    rci.maxPipelineRayRecursionDepth = 1;
    rci.layout = t.layout;
    check(vkCreateRayTracingPipelinesKHR(c.device, VK_NULL_HANDLE, VK_NULL_HANDLE, 1, &rci, nullptr, &t.pipeline),
          "vkCreateRayTracingPipelinesKHR");
    for (auto m : modules) vkDestroyShaderModule(c.device, m, nullptr);

    const auto layout = rtas_support::sbt_layout_for(c.rt_properties, 3);
    std::vector<std::uint8_t> handles(3 * layout.handle_size);
    check(vkGetRayTracingShaderGroupHandlesKHR(c.device, t.pipeline, 0, 3, handles.size(), handles.data()),
          "vkGetRayTracingShaderGroupHandlesKHR");
    t.sbt = make_buffer(c, layout.buffer_size, VK_BUFFER_USAGE_SHADER_BINDING_TABLE_BIT_KHR, true);
    const auto regions = rtas_support::write_raygen_miss_hit_sbt(layout, handles, t.sbt.mapped, t.sbt.address);
    t.raygen = regions.raygen;
    t.miss = regions.miss;
    t.hit = regions.hit;
}

tracer make_tracer(context& c, std::uint32_t rays, bool pipeline) {
    tracer t;
    t.rt = pipeline;
    t.stages = pipeline ? VkShaderStageFlags{VK_SHADER_STAGE_RAYGEN_BIT_KHR} : VkShaderStageFlags{VK_SHADER_STAGE_COMPUTE_BIT};
    VkDescriptorSetLayoutBinding b[2] = {
        {0, VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1, t.stages, nullptr},
        {1, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, t.stages, nullptr},
    };
    auto lci = make_info<VkDescriptorSetLayoutCreateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO);
    lci.bindingCount = 2;
    lci.pBindings = b;
    check(vkCreateDescriptorSetLayout(c.device, &lci, nullptr, &t.set_layout), "vkCreateDescriptorSetLayout");
    VkPushConstantRange pcr{t.stages, 0, 16};
    auto plci = make_info<VkPipelineLayoutCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO);
    plci.setLayoutCount = 1;
    plci.pSetLayouts = &t.set_layout;
    plci.pushConstantRangeCount = 1;
    plci.pPushConstantRanges = &pcr;
    check(vkCreatePipelineLayout(c.device, &plci, nullptr, &t.layout), "vkCreatePipelineLayout");
    if (pipeline) {
        make_rt_pipeline(c, t);
    } else {
        auto cpci = make_info<VkComputePipelineCreateInfo>(VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO);
        cpci.stage = make_info<VkPipelineShaderStageCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO);
        cpci.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
        cpci.stage.module = make_module(c, bench_trace_spv, sizeof bench_trace_spv);
        cpci.stage.pName = "main";
        cpci.layout = t.layout;
        check(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cpci, nullptr, &t.pipeline), "vkCreateComputePipelines");
        vkDestroyShaderModule(c.device, cpci.stage.module, nullptr);
    }
    VkDescriptorPoolSize sizes[2] = {{VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1}, {VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1}};
    auto dpci = make_info<VkDescriptorPoolCreateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO);
    dpci.maxSets = 1;
    dpci.poolSizeCount = 2;
    dpci.pPoolSizes = sizes;
    check(vkCreateDescriptorPool(c.device, &dpci, nullptr, &t.pool), "vkCreateDescriptorPool");
    auto dsai = make_info<VkDescriptorSetAllocateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO);
    dsai.descriptorPool = t.pool;
    dsai.descriptorSetCount = 1;
    dsai.pSetLayouts = &t.set_layout;
    check(vkAllocateDescriptorSets(c.device, &dsai, &t.set), "vkAllocateDescriptorSets");
    t.hits = make_buffer(c, VkDeviceSize{rays} * 4, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true);
    return t;
}

void destroy_tracer(context& c, tracer& t) {
    destroy(c, t.hits);
    if (t.sbt.handle) destroy(c, t.sbt);
    vkDestroyDescriptorPool(c.device, t.pool, nullptr);
    vkDestroyPipeline(c.device, t.pipeline, nullptr);
    vkDestroyPipelineLayout(c.device, t.layout, nullptr);
    vkDestroyDescriptorSetLayout(c.device, t.set_layout, nullptr);
}

// Median GPU ms (CPU wall ms where there are no timestamps) of tracing `rays` rays against `tlas`; the hit count.
std::pair<double, std::uint64_t> trace(context& c, tracer& t, VkAccelerationStructureKHR tlas, std::uint32_t rays,
                                       float extent, int reps) {
    auto asw = make_info<VkWriteDescriptorSetAccelerationStructureKHR>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET_ACCELERATION_STRUCTURE_KHR);
    asw.accelerationStructureCount = 1;
    asw.pAccelerationStructures = &tlas;
    VkDescriptorBufferInfo bi{t.hits.handle, 0, VK_WHOLE_SIZE};
    VkWriteDescriptorSet w[2] = {make_info<VkWriteDescriptorSet>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET),
                                 make_info<VkWriteDescriptorSet>(VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET)};
    w[0].pNext = &asw;
    w[0].dstSet = t.set;
    w[0].dstBinding = 0;
    w[0].descriptorCount = 1;
    w[0].descriptorType = VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR;
    w[1].dstSet = t.set;
    w[1].dstBinding = 1;
    w[1].descriptorCount = 1;
    w[1].descriptorType = VK_DESCRIPTOR_TYPE_STORAGE_BUFFER;
    w[1].pBufferInfo = &bi;
    vkUpdateDescriptorSets(c.device, 2, w, 0, nullptr);
    const std::uint32_t groups = (rays + 63) / 64;
    const std::uint32_t gx = std::min<std::uint32_t>(groups, 1024), gy = (groups + gx - 1) / gx;
    struct { std::uint32_t count, seed; float extent, tmax; } push{rays, 0x9e3779b9u, extent, extent * 2.0f};
    std::vector<double> times;
    std::uint64_t hit_count = 0;
    for (int rep = 0; rep < reps + 1; ++rep) {
        const auto t0 = clock_type::now();
        begin(c);
        // The previous dispatch's writes (and the host's reads of them) are done: the fence wait ordered them.
        ts_begin(c, 0);
        const VkPipelineBindPoint bind = t.rt ? VK_PIPELINE_BIND_POINT_RAY_TRACING_KHR : VK_PIPELINE_BIND_POINT_COMPUTE;
        vkCmdBindPipeline(c.cmd, bind, t.pipeline);
        vkCmdBindDescriptorSets(c.cmd, bind, t.layout, 0, 1, &t.set, 0, nullptr);
        vkCmdPushConstants(c.cmd, t.layout, t.stages, 0, sizeof push, &push);
        if (t.rt) {
            // width <= maxComputeWorkGroupCount[0] * maxComputeWorkGroupSize[0] (VUID-vkCmdTraceRaysKHR-width-03638,
            // both at least 65535 and 128); the raygen shader skips the tail past `count`.
            const std::uint32_t width = std::min<std::uint32_t>(rays, 4096), height = (rays + width - 1) / width;
            vkCmdTraceRaysKHR(c.cmd, &t.raygen, &t.miss, &t.hit, &t.callable, width, height, 1);
        } else {
            vkCmdDispatch(c.cmd, gx, gy, 1);
        }
        ts_end(c, 0);
        auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(c.cmd, t.rt ? VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR : VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT,
                             VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0, nullptr, 0, nullptr);
        submit_wait(c);
        const double cpu = ms_since(t0);
        const auto ts = ts_read(c, 1);
        if (rep == 0) {
            const float* h = static_cast<const float*>(t.hits.mapped);
            for (std::uint32_t i = 0; i < rays; ++i) hit_count += h[i] >= 0.0f;
            continue;
        }
        times.push_back(c.has_timestamps ? ticks_ms(c, ts[0], ts[1]) : cpu);
    }
    return {median(times), hit_count};
}

// Builds (or updates) `b`'s TLAS over `records` in one submit and waits for it.
template <class Builder>
rtas::vk::tlas_frame record_tlas(context& c, Builder& b, garbage_ring& ring, const instance_field& field, std::uint32_t n,
                                 std::uint64_t& frame) {
    ++frame;
    auto view = must(b.instances(frame, n), "tlas_builder::instances");
    std::memcpy(view.data, field.records.data(), std::size_t{n} * sizeof(VkAccelerationStructureInstanceKHR));
    begin(c);
    auto tf = must(b.record(c.cmd, frame, n, 0, ring), "tlas_builder::record");
    submit_wait(c);
    ring.collect(frame);
    return tf;
}

void bench_trace(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                 const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame) {
    instance_field field = make_instances(n, blas);
    // Each way of tracing the device has: [0] ray query, [1] the ray-tracing pipeline.
    const bool has[2] = {c.ray_query, c.ray_tracing_pipeline};
    tracer t[2];
    VkPipelineStageFlags readers = 0;
    for (int m = 0; m < 2; ++m)
        if (has[m]) {
            t[m] = make_tracer(c, opt.rays, m == 1);
            readers |= m == 1 ? VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR : VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
        }
    double ms[2][2] = {{0, 0}, {0, 0}};           // [method][order]
    std::uint64_t hits[2][2] = {{0, 0}, {0, 0}};
    for (int order = 0; order < 2; ++order) { // 0: Morton, 1: shuffled
        if (order == 1) {
            // Fisher-Yates with splitmix64 (std::mt19937 would pull libstdc++'s random.o and with it arc4random,
            // i.e. GLIBC_2.36, into the portable binary).
            std::uint64_t state = 12345;
            auto next = [&state]() {
                std::uint64_t z = (state += 0x9e3779b97f4a7c15ull);
                z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
                z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
                return z ^ (z >> 31);
            };
            for (std::size_t i = field.records.size(); i > 1; --i) std::swap(field.records[i - 1], field.records[next() % i]);
        }
        auto tlas = must(rtas::vk::basic_tlas_builder<rtas::vk::block_allocator>::create(
                             c.d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = n, .allow_update = false,
                                          .reader_stages = readers}}),
                         "tlas_builder::create");
        const auto tf = record_tlas(c, tlas, ring, field, n, frame);
        for (int m = 0; m < 2; ++m)
            if (has[m]) std::tie(ms[m][order], hits[m][order]) = trace(c, t[m], tf.tlas, opt.rays, field.extent, opt.reps);
    }
    for (int m = 0; m < 2; ++m)
        if (has[m]) destroy_tracer(c, t[m]);
    std::printf("\n[4] Trace throughput: %u rays (incoherent, opaque, closest hit) into a TLAS of %u instances x %u BLAS, median of %d (%s)\n",
                opt.rays, n, static_cast<unsigned>(blas.size()), opt.reps, c.has_timestamps ? "GPU timestamps" : "CPU wall");
    const char* names[2] = {"ray query", "ray-tracing pipeline"};
    const char* keys[2] = {"ray_query_", "rt_pipeline_"};
    for (int m = 0; m < 2; ++m) {
        if (!has[m]) {
            std::printf("  %-21s skipped (the device does not have it)\n", names[m]);
            continue;
        }
        const double mr0 = opt.rays / (ms[m][0] * 1e-3) * 1e-6, mr1 = opt.rays / (ms[m][1] * 1e-3) * 1e-6;
        std::printf("  %-21s Morton-ordered %10s ms %10.4g Mrays/s hits %" PRIu64 "\n", names[m], fmt_ms(ms[m][0]).c_str(), mr0, hits[m][0]);
        std::printf("  %-21s shuffled       %10s ms %10.4g Mrays/s hits %" PRIu64 "\n", names[m], fmt_ms(ms[m][1]).c_str(), mr1, hits[m][1]);
        std::printf("  %-21s shuffled / Morton time %s\n", names[m], fmt_x(ms[m][1] / ms[m][0]).c_str());
        // The same rays against the same instances in another order: the hit counts must agree.
        if (hits[m][0] != hits[m][1]) std::printf("  WARNING: %s hit counts differ between the orders\n", names[m]);
        section s(keys[m] + std::to_string(n));
        s.w.num("instances", n);
        s.w.num("rays", opt.rays);
        s.w.num("morton_ms", ms[m][0]);
        s.w.num("shuffled_ms", ms[m][1]);
        s.w.num("morton_mrays_per_s", mr0);
        s.w.num("shuffled_mrays_per_s", mr1);
        s.w.num("shuffled_over_morton", ms[m][1] / ms[m][0]);
        s.w.num("morton_hits", double(hits[m][0]));
        s.w.num("shuffled_hits", double(hits[m][1]));
    }
    if (has[0] && has[1] && hits[0][0] != hits[1][0])
        std::printf("  WARNING: ray query and pipeline hit counts differ (%" PRIu64 " vs %" PRIu64 ")\n", hits[0][0], hits[1][0]);
}

// How refit quality decays: a TLAS updated every step while every instance random-walks (up to 0.3 per axis per
// step, the grid's spacing is 1.5), traced after 0, 8, 32 and 128 updates, against a TLAS built from scratch over the
// same records at each checkpoint. Both see the same rays and the same instances: their hit counts must agree.
void bench_refit_decay(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                       const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame) {
    instance_field field = make_instances(n, blas);
    const bool rt = c.ray_tracing_pipeline && !c.ray_query; // ray query where it exists (lavapipe's is faster)
    const VkPipelineStageFlags readers = rt ? VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR : VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT;
    tracer t = make_tracer(c, opt.rays, rt);
    using builder = rtas::vk::basic_tlas_builder<rtas::vk::block_allocator>;
    auto refit = must(builder::create(c.d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = n,
                                                   .allow_update = true,
                                                   .rebuild_every = 0, // no forced rebuilds: the decay itself
                                                   .reader_stages = readers}}),
                      "tlas_builder::create(refit)");
    auto fresh = must(builder::create(c.d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = n,
                                                   .allow_update = false, .reader_stages = readers}}),
                      "tlas_builder::create(fresh)");
    auto record = [&](builder& b) { return record_tlas(c, b, ring, field, n, frame); };
    std::uint64_t state = 777;
    auto jitter = [&state]() {
        std::uint64_t z = (state += 0x9e3779b97f4a7c15ull);
        z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
        z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
        z ^= z >> 31;
        return (static_cast<float>(z >> 40) / static_cast<float>(1ull << 24) - 0.5f) * 0.6f;
    };
    const int checkpoints[] = {0, 8, 32, 128};
    std::printf("\n[4b] Refit decay: %u instances random-walking, traced by %s after N updates vs a fresh build (%u rays)\n",
                n, rt ? "the ray-tracing pipeline" : "ray query", opt.rays);
    std::printf("  %8s %8s %12s %12s %10s %8s\n", "updates", "updated?", "refit ms", "fresh ms", "refit/fresh", "hits ok");
    section s("refit_decay_" + std::to_string(n));
    s.w.num("instances", n);
    s.w.num("rays", opt.rays);
    s.w.str("tracer", rt ? "pipeline" : "ray_query");
    int done = 0;
    rtas::vk::tlas_frame tr = record(refit); // the full build the updates start from
    for (int k : checkpoints) {
        bool all_updates = true;
        for (; done < k; ++done) {
            for (auto& r : field.records)
                for (int row = 0; row < 3; ++row) r.transform.matrix[row][3] += jitter();
            tr = record(refit);
            all_updates &= tr.updated;
        }
        const auto tf = record(fresh);
        const auto [ms_refit, hits_refit] = trace(c, t, tr.tlas, opt.rays, field.extent, opt.reps);
        const auto [ms_fresh, hits_fresh] = trace(c, t, tf.tlas, opt.rays, field.extent, opt.reps);
        std::printf("  %8d %8s %12s %12s %10s %8s\n", k, k == 0 ? "build" : all_updates ? "yes" : "NO",
                    fmt_ms(ms_refit).c_str(), fmt_ms(ms_fresh).c_str(), fmt_x(ms_refit / ms_fresh).c_str(),
                    hits_refit == hits_fresh ? "yes" : "NO");
        const std::string key = "after_" + std::to_string(k);
        s.w.num(key + "_refit_ms", ms_refit);
        s.w.num(key + "_fresh_ms", ms_fresh);
        s.w.num(key + "_refit_over_fresh", ms_refit / ms_fresh);
        s.w.num(key + "_hits_agree", hits_refit == hits_fresh ? 1 : 0);
        s.w.num(key + "_all_updates", all_updates ? 1 : 0);
    }
    destroy_tracer(c, t);
}

} // namespace bench_gpu
