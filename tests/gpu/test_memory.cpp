// rtas::vk::block_allocator on lavapipe: alignment and kinds, free-list reuse with coalescing, the empty-block
// policy, dedicated blocks, an injected vkAllocateMemory failure, and 1,000 BLAS built through it with a handful
// of device allocations (counted by a trampoline in the dispatch table; real Vulkan underneath).
#include <doctest/doctest.h>

#include "support/gpu_fixture.hpp"
#include "support/test_geometry.hpp"

#include <rtas/deferred_delete.hpp>
#include <rtas/vulkan/blas_builder.hpp>
#include <rtas/vulkan/memory.hpp>

#include <chrono>
#include <cstring>
#include <vector>

using namespace rtas_test;
namespace rv = rtas::vk;
using rtas::errc;

namespace {
rv::block_allocator make(const rv::block_allocator_create_info& ci = {}, const rv::dispatch& d = counting_dispatch()) {
    auto a = rv::block_allocator::create(d, ci);
    REQUIRE(a);
    return std::move(a).value();
}
constexpr VkDeviceSize KiB = 1024, MiB = 1024 * 1024;
using ring_t = rtas::basic_deferred_delete<rv::garbage, rv::garbage_deleter<rv::block_allocator>>;
// A BLAS builder on the counting dispatch that takes its memory from `a`.
rv::blas_builder make_builder(rv::block_allocator& a) {
    auto r = rv::blas_builder::create(counting_dispatch(), a);
    REQUIRE(r);
    return std::move(r).value();
}
} // namespace

static_assert(rv::allocator<rv::block_allocator>);
static_assert(!std::is_copy_constructible_v<rv::block_allocator>);
static_assert(std::is_nothrow_move_constructible_v<rv::block_allocator>);

TEST_CASE("create checks its parameters and allocates nothing up front") {
    auto& c = counts();
    const int before = c.allocate_memory;
    auto bad = rv::block_allocator::create(counting_dispatch(), {.acceleration_structure_block_size = 0});
    CHECK(bad.code() == errc::invalid_argument);
    auto a = make();
    CHECK(c.allocate_memory == before);
    CHECK(a.stats().device_memory_allocations == 0);
    CHECK(a.allocate({0, 1, rv::memory_kind::scratch}).code() == errc::invalid_argument);
    CHECK(a.allocate({64, 3, rv::memory_kind::scratch}).code() == errc::invalid_argument);
}

TEST_CASE("ranges of every kind: alignment, mapping, usage, statistics") {
    auto a = make();
    std::vector<rv::allocation> as;
    for (VkDeviceSize sz : {VkDeviceSize(100), VkDeviceSize(3000), VkDeviceSize(257), VkDeviceSize(64 * KiB)}) {
        auto r = a.allocate({sz, 1, rv::memory_kind::acceleration_structure});
        REQUIRE(r);
        CHECK(r->offset % 256 == 0);
        CHECK(r->size >= sz);
        CHECK(r->mapped == nullptr);
        CHECK(r->address != 0);
        as.push_back(*r);
    }
    for (std::size_t i = 1; i < as.size(); ++i) CHECK(as[i].buffer == as[0].buffer); // one block
    auto s = a.allocate({1000, 128, rv::memory_kind::scratch});
    REQUIRE(s);
    CHECK(s->address % 128 == 0);
    auto s2 = a.allocate({1000, 128, rv::memory_kind::scratch});
    REQUIRE(s2);
    CHECK(s2->address % 128 == 0);
    CHECK((s2->offset >= s->offset + s->size || s->offset >= s2->offset + s2->size));
    auto u = a.allocate({256, 16, rv::memory_kind::upload});
    REQUIRE(u);
    REQUIRE(u->mapped != nullptr);
    CHECK(u->address % 16 == 0);
    std::memset(u->mapped, 0xAB, 256);
    auto di = a.allocate({4096, 16, rv::memory_kind::device_instances});
    REQUIRE(di);
    CHECK(di->mapped == nullptr);

    // The upload range is host-visible memory of a transfer-source buffer and device_instances a transfer
    // destination: stage into it (as a TLAS builder would), and read the upload range back through a test buffer.
    auto readback = make_buffer(256, VK_BUFFER_USAGE_TRANSFER_DST_BIT);
    VkCommandBuffer cmd = begin_commands();
    const auto& d = gpu().d;
    VkBufferCopy c1{u->offset, di->offset, 256};
    d.CmdCopyBuffer(cmd, u->buffer, di->buffer, 1, &c1);
    full_barrier(cmd);
    VkBufferCopy c3{u->offset, 0, 256};
    d.CmdCopyBuffer(cmd, u->buffer, readback.handle, 1, &c3);
    submit_and_wait(cmd);
    CHECK(static_cast<unsigned char*>(readback.mapped)[255] == 0xAB);
    destroy(readback);

    const auto st = a.stats();
    CHECK(st.device_memory_allocations == 4); // one block per kind
    CHECK(st.live_ranges == 8);
    CHECK(st.bytes_reserved >= 32 * MiB + 32 * MiB + 8 * MiB + 8 * MiB);
    VkDeviceSize in_use = 0;
    for (auto& r : as) in_use += r.size;
    in_use += s->size + s2->size + u->size + di->size;
    CHECK(st.bytes_in_use == in_use);
    for (auto& r : as) a.free(r);
    for (auto* r : {&*s, &*s2, &*u, &*di}) a.free(*r);
    CHECK(a.stats().live_ranges == 0);
    CHECK(a.stats().bytes_in_use == 0);
    CHECK(a.stats().device_memory_allocations == 4); // empty blocks kept (empty_blocks_kept = 1 per kind)
}

TEST_CASE("freed ranges are reused, neighbours coalesce, empty blocks follow the policy") {
    auto& c = counts();
    auto a = make({.acceleration_structure_block_size = 1 * MiB, .dedicated_threshold = 512 * KiB, .empty_blocks_kept = 1});
    const int before = c.allocate_memory;
    auto get = [&](VkDeviceSize sz) {
        auto r = a.allocate({sz, 256, rv::memory_kind::acceleration_structure});
        REQUIRE(r);
        return *r;
    };
    auto x = get(4096), y = get(4096), z = get(4096);
    CHECK(y.offset == x.offset + 4096);
    a.free(y);
    auto y2 = get(4096);
    CHECK(y2.buffer == y.buffer);
    CHECK(y2.offset == y.offset); // the hole is reused
    a.free(x);
    a.free(y2);
    auto xy = get(8192); // x and y coalesced into one 8 KiB hole at x
    CHECK(xy.offset == x.offset);
    CHECK(c.allocate_memory - before == 1);

    // Fill several blocks, then free everything: one empty block is kept, the others are freed.
    std::vector<rv::allocation> many;
    for (int i = 0; i < 12; ++i) many.push_back(get(256 * KiB)); // 4 per 1 MiB block
    CHECK(a.stats().device_memory_allocations >= 3);
    a.free(xy);
    a.free(z);
    for (auto& m : many) a.free(m);
    CHECK(a.stats().live_ranges == 0);
    CHECK(a.stats().device_memory_allocations == 1);
    CHECK(a.trim() == 1);
    CHECK(a.stats().device_memory_allocations == 0);

    // Above the threshold: a dedicated block, freed with its range.
    auto big = get(700 * KiB);
    CHECK(a.stats().dedicated_allocations == 1);
    a.free(big);
    CHECK(a.stats().device_memory_allocations == 0);
}

TEST_CASE("first fit over several blocks: a full block refuses at once, and takes requests again once freed") {
    auto& c = counts();
    auto a = make({.acceleration_structure_block_size = 1 * MiB, .dedicated_threshold = 1 * MiB, .empty_blocks_kept = 4});
    auto get = [&](VkDeviceSize sz) {
        auto r = a.allocate({sz, 256, rv::memory_kind::acceleration_structure});
        REQUIRE(r);
        return *r;
    };
    // Block 0: three 320 KiB ranges leave a 64 KiB tail; a 320 KiB request searches it once and opens block 1.
    std::vector<rv::allocation> first;
    for (int i = 0; i < 3; ++i) first.push_back(get(320 * KiB));
    const int before = c.allocate_memory;
    auto second = get(320 * KiB);
    CHECK(second.buffer != first[0].buffer);
    CHECK(c.allocate_memory - before == 1);
    // Block 0 is known full for 320 KiB now; the next one goes to block 1 too, but the small tail still serves.
    auto third = get(320 * KiB);
    CHECK(third.buffer == second.buffer);
    CHECK(third.offset == second.offset + 320 * KiB);
    auto tail = get(64 * KiB);
    CHECK(tail.buffer == first[0].buffer);
    CHECK(tail.offset == 3 * 320 * KiB);
    // Freeing a range of block 0 reopens it: first fit puts the next request back into the lowest block.
    a.free(first[1]);
    auto again = get(320 * KiB);
    CHECK(again.buffer == first[0].buffer);
    CHECK(again.offset == first[1].offset);
    // Two neighbours freed coalesce into a hole larger than either: it is found.
    a.free(first[0]);
    a.free(again);
    auto wide = get(640 * KiB - 256);
    CHECK(wide.buffer == first[0].buffer);
    CHECK(wide.offset == 0);
    CHECK(c.allocate_memory - before == 1);
    for (const auto& r : {first[2], second, third, tail, wide}) a.free(r);
    CHECK(a.stats().live_ranges == 0);
}

TEST_CASE("an injected vkAllocateMemory failure returns out_of_device_memory and leaves the allocator intact") {
    auto& c = counts();
    auto a = make({.scratch_block_size = 1 * MiB});
    auto first = a.allocate({512 * KiB, 256, rv::memory_kind::scratch});
    REQUIRE(first);
    const auto st = a.stats();
    // Every memory type the new block tries fails (one on lavapipe; NVIDIA has several, and a single failure is
    // absorbed by the fallback to the next type).
    const int failed_before = c.failed_allocate_memory;
    c.fail_allocate_memory_all_types();
    auto fail = a.allocate({768 * KiB, 256, rv::memory_kind::scratch}); // needs a new block
    const int injected = c.failed_allocate_memory - failed_before;
    CHECK(c.failing_all_memory_types); // no type was tried twice: no empty block to trim, no retry
    c.failing_all_memory_types = false;
    CHECK(injected >= 1);
    REQUIRE_FALSE(fail);
    CHECK(fail.code() == errc::out_of_device_memory);
    CHECK(fail.vk_result() == VK_ERROR_OUT_OF_DEVICE_MEMORY);
    CHECK(fail.error().message.find("vkAllocateMemory") != std::string::npos);
    const auto st2 = a.stats();
    CHECK(st2.device_memory_allocations == st.device_memory_allocations);
    CHECK(st2.live_ranges == st.live_ranges);
    CHECK(st2.bytes_in_use == st.bytes_in_use);
    CHECK(st2.bytes_reserved == st.bytes_reserved);
    CHECK(st2.failed_allocate_memory_calls - st.failed_allocate_memory_calls == std::uint64_t(injected));
    // Still works: a range in the existing block, then the new block.
    auto small = a.allocate({1024, 256, rv::memory_kind::scratch});
    REQUIRE(small);
    CHECK(small->buffer == first->buffer);
    auto again = a.allocate({768 * KiB, 256, rv::memory_kind::scratch});
    REQUIRE(again);
    CHECK(again->buffer != first->buffer);
    // Where the block could use several memory types (NVIDIA; lavapipe has one), one failure is absorbed by the
    // fallback to the next type: the allocation succeeds, the failed call counted.
    MESSAGE("a scratch block tries " << injected << " memory type(s)");
    if (injected > 1) {
        const auto before_one = a.stats().failed_allocate_memory_calls;
        c.fail_allocate_memory = 1;
        auto absorbed = a.allocate({768 * KiB, 256, rv::memory_kind::scratch});
        CHECK(c.fail_allocate_memory == 0);
        REQUIRE(absorbed);
        CHECK(a.stats().failed_allocate_memory_calls == before_one + 1);
        a.free(*absorbed);
    }
    a.free(*first);
    a.free(*small);
    a.free(*again);
    CHECK(a.stats().live_ranges == 0);

    // Through the BLAS builder: every input fails with the same code, nothing is recorded, the next batch works.
    auto b = make();
    auto builder = make_builder(b);
    ring_t ring({}, {&counting_dispatch(), &b});
    std::vector<surface_data> s{quad_grid(0, 0, 1, 1, 0, 2, rtas::index_type::u32)};
    auto mesh = upload_mesh(s);
    std::vector<rv::blas_build_input> inputs(3, rv::blas_build_input{mesh.surfaces});
    VkCommandBuffer cmd = begin_commands();
    const int builds = c.cmd_build;
    c.fail_allocate_memory = 100;
    auto res = builder.record_builds(cmd, inputs, 1, ring);
    c.fail_allocate_memory = 0;
    CHECK(c.cmd_build == builds);
    for (auto& r : res) CHECK(r.code() == errc::out_of_device_memory);
    CHECK(b.stats().live_ranges == 0);
    auto res2 = builder.record_builds(cmd, inputs, 1, ring);
    for (auto& r : res2) CHECK(r.has_value());
    submit_and_wait(cmd);
    for (auto& r : res2) builder.retire(*r, 1, ring);
    ring.flush();
    destroy(mesh);
}

TEST_CASE("an allocation that fails out of memory frees the empty blocks kept and tries once more") {
    // Empty blocks are kept for reuse (empty_blocks_kept = 1 per kind); under memory pressure they must not make an
    // allocation of another kind fail, nor the build queue's retries of it.
    auto& c = counts();
    auto a = make({.acceleration_structure_block_size = 1 * MiB, .scratch_block_size = 1 * MiB});
    auto s = a.allocate({64 * KiB, 256, rv::memory_kind::scratch});
    REQUIRE(s);
    a.free(*s); // its block stays, empty
    REQUIRE(a.stats().device_memory_allocations == 1);
    const auto failed_before = a.stats().failed_allocate_memory_calls;
    const int injected_before = c.failed_allocate_memory;
    // The acceleration-structure block's first try fails on every memory type (a single failure would be absorbed
    // by the next type where the device has several).
    c.fail_allocate_memory_all_types();
    auto as = a.allocate({64 * KiB, 256, rv::memory_kind::acceleration_structure});
    const int injected = c.failed_allocate_memory - injected_before;
    CHECK_FALSE(c.failing_all_memory_types); // the retry started over at a type that had failed, and got it
    c.failing_all_memory_types = false;
    CHECK(injected >= 1);
    REQUIRE(as); // the empty scratch block was freed and the block made on the second try
    CHECK(a.stats().failed_allocate_memory_calls == failed_before + std::uint64_t(injected));
    CHECK(a.stats().device_memory_allocations == 1); // the new block only
    CHECK(a.stats().live_ranges == 1);
    a.free(*as);
    // With no empty block to free, the failure is the caller's (as in the case above).
    auto live = a.allocate({64 * KiB, 256, rv::memory_kind::acceleration_structure});
    REQUIRE(live);
    c.fail_allocate_memory_all_types();
    auto fail = a.allocate({64 * KiB, 256, rv::memory_kind::scratch});
    c.failing_all_memory_types = false;
    CHECK(fail.code() == errc::out_of_device_memory);
    a.free(*live);
}

TEST_CASE("record_builds into a kept vector: appended after what it holds, no reallocation, rollback in place") {
    auto& c = counts();
    // Scratch blocks of one byte: every scratch request is a dedicated block, so a batch that grows the scratch
    // makes exactly one vkAllocateMemory, which the test can fail (the structures' storage block is kept).
    auto b = make({.scratch_block_size = 1});
    auto builder = make_builder(b);
    ring_t ring({}, {&counting_dispatch(), &b});
    std::vector<surface_data> s{quad_grid(0, 0, 1, 1, 0, 2, rtas::index_type::u32)};
    auto mesh = upload_mesh(s);
    // The input in the middle has no surfaces: it fails alone, at its own place after the held results.
    const std::vector<rv::blas_build_input> inputs{{mesh.surfaces}, {{}}, {mesh.surfaces}};

    std::vector<rtas::result<rv::blas_object>> out;
    out.emplace_back(rtas::make_error(errc::invalid_argument, "held"));
    VkCommandBuffer cmd = begin_commands();
    builder.record_builds(cmd, inputs, 1, ring, out);
    REQUIRE(out.size() == 4);
    CHECK(out[0].error().message == "held");
    REQUIRE(out[1].has_value());
    REQUIRE(out[3].has_value());
    CHECK(out[1]->handle != out[3]->handle);
    CHECK(out[2].code() == errc::invalid_argument);
    CHECK(out[2].error().message.find("blas input 1") != std::string::npos);
    // The same batch by the returning overload: the same sizes.
    auto returned = builder.record_builds(cmd, inputs, 1, ring);
    REQUIRE(returned.size() == 3);
    REQUIRE(returned[0].has_value());
    CHECK(returned[0]->size == out[1]->size);
    CHECK(returned[0]->build_scratch_size == out[1]->build_scratch_size);
    CHECK(returned[1].code() == errc::invalid_argument);
    submit_and_wait(cmd);
    for (auto& r : returned)
        if (r) builder.retire(*r, 1, ring);
    std::vector<rv::blas_object> kept;
    for (auto& r : out)
        if (r) kept.push_back(*r);

    // Cleared and refilled by a batch no larger: the vector's storage is reused.
    out.clear();
    const auto* storage = out.data();
    cmd = begin_commands();
    builder.record_builds(cmd, inputs, 2, ring, out);
    CHECK(out.data() == storage);
    REQUIRE(out.size() == 3);
    CHECK((out[0].has_value() && out[2].has_value() && !out[1].has_value()));

    // A batch that must grow the scratch, which fails: only the appended results get the error, the structures
    // made for them are gone at once, the held results are untouched and nothing is recorded.
    const std::vector<rv::blas_build_input> wider(4, rv::blas_build_input{mesh.surfaces});
    const VkAccelerationStructureKHR held0 = out[0]->handle, held2 = out[2]->handle;
    const std::uint64_t live = b.stats().live_ranges;
    const int builds = c.cmd_build;
    const int injected_before = c.failed_allocate_memory;
    c.fail_allocate_memory_all_types(); // the scratch block fails on every memory type it tries
    builder.record_builds(cmd, wider, 2, ring, out);
    CHECK(c.failed_allocate_memory > injected_before);
    c.failing_all_memory_types = false;
    CHECK(c.cmd_build == builds);
    REQUIRE(out.size() == 7);
    for (std::size_t i = 3; i < 7; ++i) CHECK(out[i].code() == errc::out_of_device_memory);
    CHECK(out[0]->handle == held0);
    CHECK(out[2]->handle == held2);
    CHECK(b.stats().live_ranges == live);
    submit_and_wait(cmd);
    for (auto& r : out)
        if (r) builder.retire(*r, 2, ring);
    for (auto& o : kept) builder.retire(o, 2, ring);
    ring.flush();
    destroy(mesh);
}

TEST_CASE("1,000 BLAS through block_allocator: a few device allocations, ranges reused after retirement") {
    auto& c = counts();
    // Keep emptied blocks (the default keeps one per kind) so the second thousand can reuse the first's ranges.
    auto a = make({.empty_blocks_kept = 8});
    auto builder = make_builder(a);
    ring_t ring({}, {&counting_dispatch(), &a});

    // One mesh of 968 triangles (22 x 22 quads, u16) shared by all 1,000 BLAS, about 100 MB of BLAS storage in all,
    // so several blocks are needed; instance k sits at grid cell k.
    std::vector<surface_data> s{quad_grid(0, 0, 0.8f, 0.8f, 0, 22, rtas::index_type::u16)};
    auto mesh = upload_mesh(s, 64, 16);
    constexpr int count = 1000, side = 40;
    std::vector<rv::blas_build_input> inputs(count, rv::blas_build_input{mesh.surfaces});

    const int before = c.allocate_memory;
    const auto t0 = std::chrono::steady_clock::now();
    VkCommandBuffer cmd = begin_commands();
    std::vector<rv::blas_object> objs;
    for (int batch = 0; batch < 4; ++batch) {
        auto res = builder.record_builds(cmd, std::span(inputs).subspan(std::size_t(batch) * 250, 250), 1, ring);
        for (auto& r : res) {
            REQUIRE(r);
            objs.push_back(*r);
        }
    }
    std::vector<tlas_instance> inst;
    for (int k = 0; k < count; ++k) {
        tlas_instance t;
        t.blas = objs[std::size_t(k)].address;
        t.transform[3] = float(k % side);
        t.transform[7] = float(k / side);
        t.custom_index = std::uint32_t(k);
        inst.push_back(t);
    }
    traced_tlas tlas = record_tlas(cmd, inst);
    submit_and_wait(cmd);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    const int allocations = c.allocate_memory - before;
    const auto st = a.stats();
    MESSAGE("1,000 BLAS: " << allocations << " vkAllocateMemory calls, " << st.device_memory_allocations << " blocks, "
                           << st.bytes_in_use << " bytes in use of " << st.bytes_reserved << " reserved, "
                           << objs[0].size << " bytes per BLAS, " << ms << " ms recorded+executed");
    CHECK(allocations <= 32);
    CHECK(st.device_memory_allocations >= 3); // more than one block's worth: the block growth path ran
    CHECK(st.live_ranges == count + 1); // + the scratch

    // One ray per cell centre hits its own instance.
    std::vector<ray> rays;
    for (int k = 0; k < count; ++k)
        rays.push_back({{float(k % side) + 0.4f, float(k / side) + 0.37f, 5.0f}, 0.0f, {0, 0, -1}, 100.0f});
    tracer tr;
    auto hits = tr.trace(tlas.handle, rays);
    int wrong = 0;
    for (int k = 0; k < count; ++k)
        if (!hits[std::size_t(k)].committed || hits[std::size_t(k)].custom_index != k) ++wrong;
    CHECK(wrong == 0);

    // Retire all of them (frame 1 completed): their ranges are reused by the next 1,000 with no new allocation.
    for (auto& o : objs) builder.retire(o, 1, ring);
    ring.collect(1);
    CHECK(a.stats().live_ranges == 1);
    const int before2 = c.allocate_memory;
    cmd = begin_commands();
    for (int batch = 0; batch < 4; ++batch) {
        auto res = builder.record_builds(cmd, std::span(inputs).subspan(std::size_t(batch) * 250, 250), 2, ring);
        for (auto& r : res) {
            REQUIRE(r);
            builder.retire(*r, 2, ring);
        }
    }
    submit_and_wait(cmd);
    CHECK(c.allocate_memory == before2);
    ring.flush();
    destroy(tlas);
    destroy(mesh);
}

namespace {
// Memory types as lavapipe reports them but without HOST_COHERENT (lavapipe has no non-coherent type), and every
// flush recorded before it goes to the driver (flushing coherent memory is legal, and validation checks the ranges).
std::vector<VkMappedMemoryRange> g_flushed;
VKAPI_ATTR void VKAPI_CALL strip_coherent(VkPhysicalDevice pd, VkPhysicalDeviceMemoryProperties* p) {
    gpu().d.GetPhysicalDeviceMemoryProperties(pd, p);
    for (std::uint32_t i = 0; i < p->memoryTypeCount; ++i)
        p->memoryTypes[i].propertyFlags &= ~VkMemoryPropertyFlags(VK_MEMORY_PROPERTY_HOST_COHERENT_BIT);
}
VKAPI_ATTR VkResult VKAPI_CALL record_flush(VkDevice dev, std::uint32_t n, const VkMappedMemoryRange* r) {
    g_flushed.insert(g_flushed.end(), r, r + n);
    return gpu().d.FlushMappedMemoryRanges(dev, n, r);
}
} // namespace

TEST_CASE("flush: nothing for coherent memory; non-coherent ranges rounded out to nonCoherentAtomSize") {
    VkPhysicalDeviceProperties props{};
    vkGetPhysicalDeviceProperties(gpu().physical_device, &props);
    const VkDeviceSize atom = props.limits.nonCoherentAtomSize;
    g_flushed.clear();
    {
        rv::dispatch coherent = gpu().d;
        coherent.FlushMappedMemoryRanges = &record_flush;
        auto a = make({}, coherent);
        CHECK(a.non_coherent_atom_size() == atom);
        auto up = a.allocate({4 * KiB, 16, rv::memory_kind::upload});
        REQUIRE(up);
        CHECK(a.flush(*up, 0, 100));
        CHECK(g_flushed.empty());
        CHECK(a.flush(*up, 4 * KiB, 1).code() == errc::invalid_argument); // past the end
        auto dev = a.allocate({4 * KiB, 16, rv::memory_kind::scratch});
        REQUIRE(dev);
        CHECK(a.flush(*dev, 0, 16).code() == errc::invalid_argument); // not mapped
        a.free(*up);
        a.free(*dev);
    }
    rv::dispatch table = gpu().d;
    table.GetPhysicalDeviceMemoryProperties = &strip_coherent;
    table.FlushMappedMemoryRanges = &record_flush;
    auto a = make({}, table);
    auto pad = a.allocate({48, 16, rv::memory_kind::upload}); // the next range starts off an atom boundary
    auto up = a.allocate({4 * KiB, 16, rv::memory_kind::upload});
    REQUIRE(pad);
    REQUIRE(up);
    const int before = validation_message_count();
    REQUIRE(a.flush(*up, 8, 100));
    REQUIRE(g_flushed.size() == 1);
    const VkMappedMemoryRange& r = g_flushed[0];
    CHECK(r.offset % atom == 0);
    CHECK(r.offset <= up->offset + 8);
    REQUIRE(r.size != VK_WHOLE_SIZE);
    CHECK(r.size % atom == 0);
    CHECK(r.offset + r.size >= up->offset + 108);
    CHECK(a.flush_calls() == 1);
    CHECK(a.flush(*up, 0, 0)); // nothing to flush
    CHECK(g_flushed.size() == 1);
    CHECK(validation_message_count() == before);
    a.free(*pad);
    a.free(*up);
}

TEST_CASE("a move takes the whole allocator: blocks, live ranges and counters; the source is left empty") {
    auto a = make();
    auto r = a.allocate({1000, 16, rv::memory_kind::upload});
    REQUIRE(r);
    const auto before = a.stats();
    REQUIRE(before.live_ranges == 1);

    rv::block_allocator b(std::move(a));
    const auto moved = b.stats();
    CHECK(moved.live_ranges == 1);
    CHECK(moved.device_memory_allocations == before.device_memory_allocations);
    CHECK(moved.allocate_memory_calls == before.allocate_memory_calls);
    CHECK(moved.bytes_in_use == before.bytes_in_use);
    CHECK(b.create_info().upload_block_size == rv::block_allocator_create_info{}.upload_block_size);
    const auto empty = a.stats(); // NOLINT(bugprone-use-after-move): the moved-from state is specified
    CHECK(empty.live_ranges == 0);
    CHECK(empty.device_memory_allocations == 0);
    CHECK(empty.allocate_memory_calls == 0);
    CHECK(b.flush(*r, 0, 64)); // the range belongs to the moved-to allocator
    CHECK(!a.flush(*r, 0, 64));

    a = std::move(b);
    CHECK(a.stats().live_ranges == 1);
    a.free(*r);
    CHECK(a.stats().live_ranges == 0);
    CHECK(b.stats().device_memory_allocations == 0); // NOLINT(bugprone-use-after-move)
}
