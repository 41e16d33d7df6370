// rtas/vulkan/descriptors.hpp: the TLAS layout binding and descriptor write, checked field by field, used for a real
// vkUpdateDescriptorSets under validation, and used by compute shaders that read the TLAS at set 0 binding 1 (the
// seed's binding) and at binding 4, tracing a TLAS made by rtas::vk::basic_tlas_builder against the CPU.
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp" // counting_dispatch, counts
#include "support/tlas_test_util.hpp"

#include "gpu_test_descriptors_shaders.hpp"

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/descriptors.hpp>
#include <rtas/vulkan/tlas_builder.hpp>

using namespace rtas_test;
using builder_t = rtas::vk::basic_tlas_builder<simple_allocator>;
using retire_ring = rtas::basic_deferred_delete<rtas::vk::garbage, rtas::vk::garbage_deleter<simple_allocator>>;

TEST_CASE("tlas_layout_binding: the seed's defaults and a custom binding") {
    const VkDescriptorSetLayoutBinding lb = rtas::vk::tlas_layout_binding();
    CHECK(lb.binding == 1);
    CHECK(lb.descriptorType == VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR);
    CHECK(lb.descriptorCount == 1);
    CHECK(lb.stageFlags == (VK_SHADER_STAGE_FRAGMENT_BIT | VK_SHADER_STAGE_COMPUTE_BIT));
    CHECK(lb.pImmutableSamplers == nullptr);
    CHECK(rtas::vk::tlas_binding{}.set == 0);

    const auto custom = rtas::vk::tlas_layout_binding({.set = 2, .binding = 7, .stages = VK_SHADER_STAGE_COMPUTE_BIT});
    CHECK(custom.binding == 7);
    CHECK(custom.stageFlags == VK_SHADER_STAGE_COMPUTE_BIT);
    CHECK(custom.descriptorType == VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR);
}

TEST_CASE("tlas_write: the pNext chain points at its own acceleration-structure info, also after a copy") {
    auto fake = reinterpret_cast<VkAccelerationStructureKHR>(std::uintptr_t{0x1234});
    auto set = reinterpret_cast<VkDescriptorSet>(std::uintptr_t{0x5678});
    rtas::vk::tlas_write w(set, fake, 1, 0);
    auto check_write = [&](const rtas::vk::tlas_write& x) {
        const VkWriteDescriptorSet& g = x.get();
        CHECK(g.sType == VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET);
        CHECK(g.dstSet == set);
        CHECK(g.dstBinding == 1);
        CHECK(g.dstArrayElement == 0);
        CHECK(g.descriptorCount == 1);
        CHECK(g.descriptorType == VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR);
        CHECK(g.pBufferInfo == nullptr);
        CHECK(g.pImageInfo == nullptr);
        CHECK(g.pTexelBufferView == nullptr);
        REQUIRE(g.pNext == &x.as_info);
        const auto* as = static_cast<const VkWriteDescriptorSetAccelerationStructureKHR*>(g.pNext);
        CHECK(as->sType == VK_STRUCTURE_TYPE_WRITE_DESCRIPTOR_SET_ACCELERATION_STRUCTURE_KHR);
        CHECK(as->pNext == nullptr);
        CHECK(as->accelerationStructureCount == 1);
        REQUIRE(as->pAccelerationStructures == &x.tlas);
        CHECK(*as->pAccelerationStructures == fake);
    };
    check_write(w);
    const rtas::vk::tlas_write copy = w;
    check_write(copy);
    rtas::vk::tlas_write assigned(VK_NULL_HANDLE, VK_NULL_HANDLE, 9);
    assigned = w;
    check_write(assigned);
}

namespace {
struct builder_scene {
    simple_allocator alloc{&gpu().d};
    retire_ring retire{{}, rtas::vk::garbage_deleter<simple_allocator>{&gpu().d, &alloc}};
    test_blas blas;
    std::vector<scene_instance> scene;
    builder_t b;
    rtas::vk::tlas_frame frame{};

    builder_scene() : b(make()) {
        for (std::uint32_t i = 0; i < 9; ++i) scene.push_back(grid_instance(i, 3));
        VkCommandBuffer cmd = begin_commands();
        auto v = b.instances(0, 9);
        REQUIRE(v);
        write_scene(blas, scene, v->records());
        auto r = b.record(cmd, 0, 9, blas_key(scene, blas), retire);
        REQUIRE(r);
        frame = *r;
        submit_and_wait(cmd);
    }
    builder_t make() {
        auto m = builder_t::create(gpu().d, alloc, {.frames_in_flight = 1, .options = {.initial_instance_capacity = 16}});
        REQUIRE(m);
        return std::move(*m);
    }
};
} // namespace

TEST_CASE("a real vkUpdateDescriptorSets of a builder's TLAS into a set whose layout has it at binding 1") {
    auto& c = gpu();
    builder_scene s;
    VkDescriptorSetLayoutBinding bindings[2] = {
        {0, VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1, VK_SHADER_STAGE_COMPUTE_BIT, nullptr},
        rtas::vk::tlas_layout_binding({.set = 0, .binding = 1, .stages = VK_SHADER_STAGE_COMPUTE_BIT}),
    };
    VkDescriptorSetLayoutCreateInfo lci{VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO};
    lci.bindingCount = 2;
    lci.pBindings = bindings;
    VkDescriptorSetLayout layout = VK_NULL_HANDLE;
    REQUIRE(vkCreateDescriptorSetLayout(c.device, &lci, nullptr, &layout) == VK_SUCCESS);
    VkDescriptorPoolSize sizes[2] = {{VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR, 1}, {VK_DESCRIPTOR_TYPE_STORAGE_BUFFER, 1}};
    VkDescriptorPoolCreateInfo pci{VK_STRUCTURE_TYPE_DESCRIPTOR_POOL_CREATE_INFO};
    pci.maxSets = 1;
    pci.poolSizeCount = 2;
    pci.pPoolSizes = sizes;
    VkDescriptorPool pool = VK_NULL_HANDLE;
    REQUIRE(vkCreateDescriptorPool(c.device, &pci, nullptr, &pool) == VK_SUCCESS);
    VkDescriptorSetAllocateInfo ai{VK_STRUCTURE_TYPE_DESCRIPTOR_SET_ALLOCATE_INFO};
    ai.descriptorPool = pool;
    ai.descriptorSetCount = 1;
    ai.pSetLayouts = &layout;
    VkDescriptorSet set = VK_NULL_HANDLE;
    REQUIRE(vkAllocateDescriptorSets(c.device, &ai, &set) == VK_SUCCESS);

    const int before = validation_message_count();
    CHECK(rtas::vk::write_tlas_descriptor(c.d, set, s.frame.tlas, 1));
    CHECK(validation_message_count() == before);
    // A null TLAS (it would need nullDescriptor) or a null set: an error, nothing written.
    const int updates = counts()[vk_fn::UpdateDescriptorSets];
    auto null_tlas = rtas::vk::write_tlas_descriptor(counting_dispatch(), set, VK_NULL_HANDLE, 1);
    CHECK(null_tlas.code() == rtas::errc::invalid_argument);
    CHECK(rtas::vk::write_tlas_descriptor(counting_dispatch(), VK_NULL_HANDLE, s.frame.tlas, 1).code() ==
          rtas::errc::invalid_argument);
    CHECK(counts()[vk_fn::UpdateDescriptorSets] == updates);
    CHECK(validation_message_count() == before);

    vkDestroyDescriptorPool(c.device, pool, nullptr);
    vkDestroyDescriptorSetLayout(c.device, layout, nullptr);
}

TEST_CASE("compute shaders read the TLAS at set 0 binding 1 and at binding 4, and trace like the CPU") {
    if (!require_ray_query("test_descriptors: compute shaders at bindings 1 and 4")) return;
    builder_scene s;
    const auto rays = scene_rays(s.scene, [] {
        std::vector<scene_instance> more;
        for (std::uint32_t i = 0; i < 12; ++i) more.push_back(grid_instance(i, 3));
        return more;
    }());
    const auto world = world_triangles(s.blas, s.scene);
    struct shader { std::span<const std::uint32_t> spirv; std::uint32_t binding; };
    const shader shaders[] = {{test_descriptors_comp, 1}, {test_descriptors_binding4_comp, 4}};
    for (const auto& sh : shaders) {
        CAPTURE(sh.binding);
        // The tracer builds its layout with rtas::vk::tlas_layout_binding at sh.binding and writes the TLAS with
        // rtas::vk::write_tlas_descriptor at sh.binding.
        tracer tr(sh.spirv, 1024, sizeof(ray), sizeof(hit), sh.binding);
        auto hits = tr.trace(s.frame.tlas, rays);
        int n_hit = 0;
        CHECK(compare_hits(hits, world, rays, &n_hit) == 0);
        CHECK(n_hit == 18); // 9 instances, each hit by its own ray and by one of the 12 extra rays
    }
}
