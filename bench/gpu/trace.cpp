// bench_gpu section 4: ray-query throughput on Morton-ordered vs shuffled instances.
#include "bench_gpu.hpp"

#include "bench_trace_spv.h"

namespace bench_gpu {

// ------------------------------------------------------------------------------------------------- 4. ray query

struct tracer {
    VkDescriptorSetLayout set_layout{};
    VkPipelineLayout layout{};
    VkPipeline pipeline{};
    VkDescriptorPool pool{};
    VkDescriptorSet set{};
    raw_buffer hits;
};

tracer make_tracer(context& c, std::uint32_t rays) {
    tracer t;
    VkDescriptorSetLayoutBinding b[2] = {
        {0, VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1, VK_SHADER_STAGE_COMPUTE_BIT, nullptr},
        {1, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, VK_SHADER_STAGE_COMPUTE_BIT, nullptr},
    };
    auto lci = make_info<VkDescriptorSetLayoutCreateInfo>(VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO);
    lci.bindingCount = 2;
    lci.pBindings = b;
    check(vkCreateDescriptorSetLayout(c.device, &lci, nullptr, &t.set_layout), "vkCreateDescriptorSetLayout");
    VkPushConstantRange pcr{VK_SHADER_STAGE_COMPUTE_BIT, 0, 16};
    auto plci = make_info<VkPipelineLayoutCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO);
    plci.setLayoutCount = 1;
    plci.pSetLayouts = &t.set_layout;
    plci.pushConstantRangeCount = 1;
    plci.pPushConstantRanges = &pcr;
    check(vkCreatePipelineLayout(c.device, &plci, nullptr, &t.layout), "vkCreatePipelineLayout");
    auto smci = make_info<VkShaderModuleCreateInfo>(VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO);
    smci.codeSize = sizeof(bench_trace_spv);
    smci.pCode = bench_trace_spv;
    VkShaderModule module = VK_NULL_HANDLE;
    check(vkCreateShaderModule(c.device, &smci, nullptr, &module), "vkCreateShaderModule");
    auto cpci = make_info<VkComputePipelineCreateInfo>(VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO);
    cpci.stage = make_info<VkPipelineShaderStageCreateInfo>(VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO);
    cpci.stage.stage = VK_SHADER_STAGE_COMPUTE_BIT;
    cpci.stage.module = module;
    cpci.stage.pName = "main";
    cpci.layout = t.layout;
    check(vkCreateComputePipelines(c.device, VK_NULL_HANDLE, 1, &cpci, nullptr, &t.pipeline), "vkCreateComputePipelines");
    vkDestroyShaderModule(c.device, module, nullptr);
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
        vkCmdBindPipeline(c.cmd, VK_PIPELINE_BIND_POINT_COMPUTE, t.pipeline);
        vkCmdBindDescriptorSets(c.cmd, VK_PIPELINE_BIND_POINT_COMPUTE, t.layout, 0, 1, &t.set, 0, nullptr);
        vkCmdPushConstants(c.cmd, t.layout, VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof push, &push);
        vkCmdDispatch(c.cmd, gx, gy, 1);
        ts_end(c, 0);
        auto mb = make_info<VkMemoryBarrier>(VK_STRUCTURE_TYPE_MEMORY_BARRIER);
        mb.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
        mb.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
        vkCmdPipelineBarrier(c.cmd, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &mb, 0, nullptr, 0, nullptr);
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

void bench_trace(context& c, const options& opt, rtas::vk::block_allocator& alloc, garbage_ring& ring,
                 const std::vector<VkDeviceAddress>& blas, std::uint32_t n, std::uint64_t& frame) {
    instance_field field = make_instances(n, blas);
    tracer t = make_tracer(c, opt.rays);
    double ms[2] = {0, 0};
    std::uint64_t hits[2] = {0, 0};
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
                                          .reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT}}),
                         "tlas_builder::create");
        ++frame;
        auto view = must(tlas.instances(frame, n), "tlas_builder::instances");
        std::memcpy(view.data, field.records.data(), std::size_t{n} * sizeof(VkAccelerationStructureInstanceKHR));
        begin(c);
        auto tf = must(tlas.record(c.cmd, frame, n, 0, ring), "tlas_builder::record");
        submit_wait(c);
        ring.collect(frame);
        std::tie(ms[order], hits[order]) = trace(c, t, tf.tlas, opt.rays, field.extent, opt.reps);
    }
    destroy_tracer(c, t);
    const double mr0 = opt.rays / (ms[0] * 1e-3) * 1e-6, mr1 = opt.rays / (ms[1] * 1e-3) * 1e-6;
    std::printf("\n[4] Ray-query throughput: %u rays (incoherent, closest hit) into a TLAS of %u instances x %u BLAS, median of %d (%s)\n",
                opt.rays, n, static_cast<unsigned>(blas.size()), opt.reps, c.has_timestamps ? "GPU timestamps" : "CPU wall");
    std::printf("  Morton-ordered instances  %10s ms  %10.4g Mrays/s  hits %" PRIu64 "\n", fmt_ms(ms[0]).c_str(), mr0, hits[0]);
    std::printf("  shuffled instances        %10s ms  %10.4g Mrays/s  hits %" PRIu64 "\n", fmt_ms(ms[1]).c_str(), mr1, hits[1]);
    std::printf("  shuffled / Morton time    %10s\n", fmt_x(ms[1] / ms[0]).c_str());
    section s("ray_query_" + std::to_string(n));
    s.w.num("instances", n);
    s.w.num("rays", opt.rays);
    s.w.num("morton_ms", ms[0]);
    s.w.num("shuffled_ms", ms[1]);
    s.w.num("morton_mrays_per_s", mr0);
    s.w.num("shuffled_mrays_per_s", mr1);
    s.w.num("shuffled_over_morton", ms[1] / ms[0]);
    s.w.num("morton_hits", double(hits[0]));
    s.w.num("shuffled_hits", double(hits[1]));
}

} // namespace bench_gpu
