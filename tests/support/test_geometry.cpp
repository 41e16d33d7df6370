#include "support/test_geometry.hpp"

#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <tuple>
#include <type_traits>
#include <unordered_map>
#include <unordered_set>
#include <utility>

namespace rtas_test {

surface_data quad_grid(float x0, float y0, float x1, float y1, float z, int n, rtas::index_type index, bool opaque) {
    surface_data s;
    s.index = index;
    s.opaque = opaque;
    auto p = [&](int i, int j) {
        return vec3{x0 + (x1 - x0) * float(i) / float(n), y0 + (y1 - y0) * float(j) / float(n), z};
    };
    if (index == rtas::index_type::none) {
        static constexpr std::pair<int, int> corners[] = {{0, 0}, {1, 0}, {1, 1}, {0, 0}, {1, 1}, {0, 1}};
        for (int j = 0; j < n; ++j)
            for (int i = 0; i < n; ++i)
                for (const auto& [a, b] : corners) s.positions.push_back(p(i + a, j + b));
        return s;
    }
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i) s.positions.push_back(p(i, j));
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            const auto a = std::uint32_t(j * (n + 1) + i), b = a + 1, c = a + std::uint32_t(n + 1), d = c + 1;
            for (std::uint32_t idx : {a, b, d, a, d, c}) s.indices.push_back(idx);
        }
    return s;
}

static std::uint32_t triangle_count(const surface_data& s) {
    return static_cast<std::uint32_t>((s.index == rtas::index_type::none ? s.positions.size() : s.indices.size()) / 3);
}

static void write_positions(uploaded_mesh& m, std::span<const surface_data> surfaces) {
    auto* base = static_cast<unsigned char*>(m.vertices.mapped);
    for (std::size_t s = 0; s < surfaces.size(); ++s)
        for (std::size_t v = 0; v < surfaces[s].positions.size(); ++v)
            std::memcpy(base + (m.first_vertex[s] + v) * m.stride + m.offset, &surfaces[s].positions[v], sizeof(vec3));
}

uploaded_mesh upload_mesh(std::span<const surface_data> surfaces, std::uint64_t stride, std::uint64_t offset) {
    uploaded_mesh m;
    m.stride = stride;
    m.offset = offset;
    std::uint64_t vertices = 0, index_bytes = 0;
    std::vector<std::uint64_t> index_offset;
    for (const auto& s : surfaces) {
        m.first_vertex.push_back(vertices);
        vertices += s.positions.size();
        index_offset.push_back(index_bytes);
        index_bytes += s.indices.size() * rtas::index_size(s.index);
        index_bytes = (index_bytes + 3) & ~std::uint64_t(3);
    }
    m.vertices = make_buffer(std::max<std::uint64_t>(vertices * stride, 16), geometry_usage);
    std::memset(m.vertices.mapped, 0xCD, m.vertices.size); // garbage around the positions
    m.indices = make_buffer(std::max<std::uint64_t>(index_bytes, 16), geometry_usage);
    write_positions(m, surfaces);
    auto* ib = static_cast<unsigned char*>(m.indices.mapped);
    for (std::size_t s = 0; s < surfaces.size(); ++s) {
        const auto& sd = surfaces[s];
        for (std::size_t k = 0; k < sd.indices.size(); ++k) {
            if (sd.index == rtas::index_type::u16) {
                const auto v = static_cast<std::uint16_t>(sd.indices[k]);
                std::memcpy(ib + index_offset[s] + 2 * k, &v, 2);
            } else if (sd.index == rtas::index_type::u32) {
                std::memcpy(ib + index_offset[s] + 4 * k, &sd.indices[k], 4);
            }
        }
        rtas::surface_desc d{};
        d.vertex_address = m.vertices.address + m.first_vertex[s] * stride + offset;
        d.vertex_format = VK_FORMAT_R32G32B32_SFLOAT;
        d.vertex_stride = stride;
        d.max_vertex = sd.positions.empty() ? 0 : static_cast<std::uint32_t>(sd.positions.size() - 1);
        d.index = sd.index;
        d.index_address = sd.index == rtas::index_type::none ? 0 : m.indices.address + index_offset[s];
        d.triangle_count = triangle_count(sd);
        d.opaque = sd.opaque;
        m.surfaces.push_back(d);
    }
    return m;
}

void rewrite_positions(uploaded_mesh& m, std::span<const surface_data> surfaces) { write_positions(m, surfaces); }

void destroy(uploaded_mesh& m) {
    destroy(m.vertices);
    destroy(m.indices);
    m.surfaces.clear();
}

std::vector<cpu_triangle> reference_triangles(std::span<const surface_data> surfaces) {
    std::vector<cpu_triangle> out;
    std::int32_t geometry = 0;
    for (const auto& s : surfaces) { // geometry index = surface index, an empty surface's too
        const std::uint32_t n = triangle_count(s);
        for (std::uint32_t p = 0; p < n; ++p) {
            auto v = [&](std::uint32_t i) {
                return s.index == rtas::index_type::none ? s.positions[p * 3 + i] : s.positions[s.indices[p * 3 + i]];
            };
            out.push_back({v(0), v(1), v(2), 0, 0, std::int32_t(p), geometry, s.opaque});
        }
        ++geometry;
    }
    return out;
}

void append_world(std::vector<cpu_triangle>& out, std::span<const cpu_triangle> local, const float m[12],
                  std::int32_t custom_index, std::int32_t instance_id) {
    for (cpu_triangle t : local) {
        t.a = transform_point(m, t.a);
        t.b = transform_point(m, t.b);
        t.c = transform_point(m, t.c);
        t.custom_index = custom_index;
        t.instance_id = instance_id;
        out.push_back(t);
    }
}

traced_tlas record_tlas(VkCommandBuffer cmd, std::span<const tlas_instance> instances) {
    std::vector<VkAccelerationStructureInstanceKHR> records(instances.size());
    for (std::size_t k = 0; k < instances.size(); ++k) {
        auto& r = records[k];
        std::memcpy(&r.transform, instances[k].transform, sizeof(r.transform));
        r.instanceCustomIndex = instances[k].custom_index & 0xFFFFFFu;
        r.mask = 0xFF;
        r.instanceShaderBindingTableRecordOffset = 0;
        r.flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;
        r.accelerationStructureReference = instances[k].blas;
    }
    return hand_tlas(cmd, records);
}

std::vector<ray> ray_grid(float x0, float y0, float x1, float y1, int nx, int ny, float z) {
    std::vector<ray> rays;
    for (int y = 0; y < ny; ++y)
        for (int x = 0; x < nx; ++x)
            rays.push_back({{x0 + (x1 - x0) * (float(x) + 0.5f) / float(nx), y0 + (y1 - y0) * (float(y) + 0.5f) / float(ny), z},
                            0.0f, {0.0f, 0.0f, -1.0f}, 100.0f});
    return rays;
}

int compare_hits(std::span<const hit> got, std::span<const ray> rays, std::span<const cpu_triangle> tris, bool confirm,
                 int* hits_out) {
    REQUIRE(got.size() == rays.size());
    int mismatches = 0, hits = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const hit ref = cpu_trace(tris, rays[i], confirm);
        const hit& g = got[i];
        const bool same = g.committed == ref.committed &&
                          (ref.committed == 0 ||
                           (std::fabs(g.t - ref.t) < 1e-4f && g.custom_index == ref.custom_index &&
                            (ref.instance_id < 0 || g.instance_id == ref.instance_id) && g.primitive_id == ref.primitive_id &&
                            g.geometry_index == ref.geometry_index));
        if (!same && ++mismatches <= 5)
            FAIL_CHECK("ray " << i << ": gpu committed=" << g.committed << " t=" << g.t << " ci=" << g.custom_index
                              << " inst=" << g.instance_id << " prim=" << g.primitive_id << " geom=" << g.geometry_index
                              << " vs cpu committed=" << ref.committed << " t=" << ref.t << " ci=" << ref.custom_index
                              << " inst=" << ref.instance_id << " prim=" << ref.primitive_id << " geom=" << ref.geometry_index);
        if (ref.committed) ++hits;
    }
    if (hits_out) *hits_out = hits;
    return mismatches;
}

// ---- counting dispatch: one trampoline per device function, counting and forwarding ----
namespace {
call_counts g_counts;
PFN_vkVoidFunction g_real[static_cast<std::size_t>(vk_fn::count_)] = {};
VkDevice g_device = VK_NULL_HANDLE;

// Live handles made through the table, per kind (memory with its size).
template <class H>
std::uint64_t bits(H h) {
    if constexpr (std::is_pointer_v<H>) return static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(h));
    else return static_cast<std::uint64_t>(h);
}
std::unordered_set<std::uint64_t> g_buffers, g_structures, g_query_pools;
std::unordered_map<std::uint64_t, VkDeviceSize> g_memory;

void made(std::unordered_set<std::uint64_t>& live, int& count, std::uint64_t h) {
    if (live.insert(h).second) ++count;
}
void gone(std::unordered_set<std::uint64_t>& live, int& count, std::uint64_t h) {
    if (h == 0) return; // destroying VK_NULL_HANDLE is legal and a no-op
    if (live.erase(h) == 1) --count;
    else ++g_counts.bad_destroys;
}

// The ordinal fault injection: whether this VkResult-returning call (vkAllocateMemory or not) fails, and with what.
bool inject(VkResult& out, bool allocate_memory) {
    ++g_counts.fallible_calls;
    if (g_counts.fail_nth <= 0) return false;
    const int n = g_counts.fallible_calls;
    if (n >= g_counts.fail_nth && (g_counts.fail_sticky || n < g_counts.fail_nth + std::max(g_counts.fail_count, 1))) {
        ++g_counts.injected;
        g_counts.injected_allocate_memory += allocate_memory;
        out = g_counts.fail_result;
        return true;
    }
    return false;
}

// Live-object bookkeeping after the real call succeeded (creations) or before it (destructions).
template <vk_fn Id, class... A>
void track(VkResult r, A... a) {
    const auto args = std::tuple<A...>(a...);
    if constexpr (Id == vk_fn::CreateBuffer) {
        if (r == VK_SUCCESS) made(g_buffers, g_counts.live_buffers, bits(*std::get<3>(args)));
    } else if constexpr (Id == vk_fn::DestroyBuffer) {
        gone(g_buffers, g_counts.live_buffers, bits(std::get<1>(args)));
    } else if constexpr (Id == vk_fn::CreateAccelerationStructureKHR) {
        if (r == VK_SUCCESS) made(g_structures, g_counts.live_structures, bits(*std::get<3>(args)));
    } else if constexpr (Id == vk_fn::DestroyAccelerationStructureKHR) {
        gone(g_structures, g_counts.live_structures, bits(std::get<1>(args)));
    } else if constexpr (Id == vk_fn::CreateQueryPool) {
        if (r == VK_SUCCESS) made(g_query_pools, g_counts.live_query_pools, bits(*std::get<3>(args)));
    } else if constexpr (Id == vk_fn::DestroyQueryPool) {
        gone(g_query_pools, g_counts.live_query_pools, bits(std::get<1>(args)));
    } else if constexpr (Id == vk_fn::AllocateMemory) {
        if (r == VK_SUCCESS && g_memory.emplace(bits(*std::get<3>(args)), std::get<1>(args)->allocationSize).second) {
            ++g_counts.live_memory;
            g_counts.live_memory_bytes += std::get<1>(args)->allocationSize;
        }
    } else if constexpr (Id == vk_fn::FreeMemory) {
        const std::uint64_t h = bits(std::get<1>(args));
        if (h == 0) return;
        if (auto it = g_memory.find(h); it != g_memory.end()) {
            --g_counts.live_memory;
            g_counts.live_memory_bytes -= it->second;
            g_memory.erase(it);
        } else {
            ++g_counts.bad_destroys;
        }
    }
}

// Records the scratch range each build of one vkCmdBuildAccelerationStructuresKHR really uses.
void capture_scratch(std::uint32_t count, const VkAccelerationStructureBuildGeometryInfoKHR* infos,
                     const VkAccelerationStructureBuildRangeInfoKHR* const* ranges) {
    auto sizes_fn = reinterpret_cast<PFN_vkGetAccelerationStructureBuildSizesKHR>(
        g_real[static_cast<std::size_t>(vk_fn::GetAccelerationStructureBuildSizesKHR)]);
    g_counts.last_build_scratch.clear();
    for (std::uint32_t i = 0; i < count; ++i) {
        std::vector<std::uint32_t> prims(infos[i].geometryCount);
        for (std::uint32_t g = 0; g < infos[i].geometryCount; ++g) prims[g] = ranges[i][g].primitiveCount;
        VkAccelerationStructureBuildSizesInfoKHR sz{VK_STRUCTURE_TYPE_ACCELERATION_STRUCTURE_BUILD_SIZES_INFO_KHR};
        sizes_fn(g_device, VK_ACCELERATION_STRUCTURE_BUILD_TYPE_DEVICE_KHR, &infos[i], prims.data(), &sz);
        const bool update = infos[i].mode == VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR;
        g_counts.last_build_scratch.push_back({infos[i].scratchData.deviceAddress,
                                               update ? sz.updateScratchSize : sz.buildScratchSize});
    }
}

template <vk_fn Id, class R, class... A>
R forward(A... a) {
    return reinterpret_cast<R(VKAPI_PTR*)(A...)>(g_real[static_cast<std::size_t>(Id)])(a...);
}

template <vk_fn Id, class PFN>
struct trampoline;
template <vk_fn Id, class R, class... A>
struct trampoline<Id, R(VKAPI_PTR*)(A...)> {
    static R VKAPI_CALL call(A... a) {
        if (g_counts.counting) ++g_counts.calls[static_cast<std::size_t>(Id)];
        if constexpr (std::is_same_v<R, VkResult>) {
            if (VkResult injected = VK_SUCCESS; inject(injected, Id == vk_fn::AllocateMemory)) return injected;
        }
        if constexpr (Id == vk_fn::DestroyBuffer || Id == vk_fn::DestroyAccelerationStructureKHR ||
                      Id == vk_fn::DestroyQueryPool || Id == vk_fn::FreeMemory)
            track<Id>(VK_SUCCESS, a...);
        if constexpr (Id == vk_fn::AllocateMemory) {
            if (g_counts.fail_allocate_memory > 0) {
                --g_counts.fail_allocate_memory;
                ++g_counts.failed_allocate_memory;
                return VK_ERROR_OUT_OF_DEVICE_MEMORY;
            }
            if (g_counts.failing_all_memory_types) {
                const std::uint32_t type = std::get<1>(std::tuple<A...>(a...))->memoryTypeIndex;
                const std::uint32_t bit = type < 32 ? 1u << type : 0u;
                if ((g_counts.failed_memory_types & bit) == 0) {
                    g_counts.failed_memory_types |= bit;
                    ++g_counts.failed_allocate_memory;
                    return VK_ERROR_OUT_OF_DEVICE_MEMORY;
                }
                g_counts.failing_all_memory_types = false; // a type tried again: the next allocation's turn
                g_counts.failed_memory_types = 0;
            }
            const VkResult r = forward<Id, R>(a...);
            if (r == VK_SUCCESS) ++g_counts.allocate_memory;
            track<Id>(r, a...);
            return r;
        } else if constexpr (Id == vk_fn::CreateBuffer || Id == vk_fn::CreateAccelerationStructureKHR ||
                             Id == vk_fn::CreateQueryPool) {
            if constexpr (Id == vk_fn::CreateBuffer) ++g_counts.create_buffer;
            if constexpr (Id == vk_fn::CreateQueryPool) ++g_counts.create_query_pool;
            if constexpr (Id == vk_fn::CreateAccelerationStructureKHR) ++g_counts.create_acceleration_structure;
            const VkResult r = forward<Id, R>(a...);
            track<Id>(r, a...);
            return r;
        } else {
            if constexpr (Id == vk_fn::CmdPipelineBarrier) ++g_counts.cmd_barrier;
            if constexpr (Id == vk_fn::CmdBuildAccelerationStructuresKHR) {
                ++g_counts.cmd_build;
                const auto args = std::tuple<A...>(a...);
                g_counts.cmd_build_infos += static_cast<int>(std::get<1>(args));
                capture_scratch(std::get<1>(args), std::get<2>(args), std::get<3>(args));
            }
            return forward<Id, R>(a...);
        }
    }
};
} // namespace

void call_counts::reset() {
    const call_counts keep = *this;
    *this = call_counts{};
    fail_allocate_memory = keep.fail_allocate_memory;
    failing_all_memory_types = keep.failing_all_memory_types;
    failed_memory_types = keep.failed_memory_types;
    counting = keep.counting;
    fail_nth = keep.fail_nth;
    fail_result = keep.fail_result;
    fail_sticky = keep.fail_sticky;
    fail_count = keep.fail_count;
    fallible_calls = keep.fallible_calls;
    injected = keep.injected;
    injected_allocate_memory = keep.injected_allocate_memory;
    live_buffers = keep.live_buffers;
    live_memory = keep.live_memory;
    live_structures = keep.live_structures;
    live_query_pools = keep.live_query_pools;
    live_memory_bytes = keep.live_memory_bytes;
    bad_destroys = keep.bad_destroys;
}

void call_counts::clear_faults() {
    fail_nth = 0;
    fail_sticky = false;
    fail_count = 1;
    fallible_calls = 0;
    injected = 0;
    injected_allocate_memory = 0;
}

bool live_structure(VkAccelerationStructureKHR handle) { return g_structures.count(bits(handle)) == 1; }

call_counts& counts() { return g_counts; }

rtas::vk::dispatch counting_dispatch(const rtas::vk::dispatch& real) {
    rtas::vk::dispatch out = real;
    g_device = real.device;
#define RTAS_TEST_WRAP(name)                                                                                        \
    g_real[static_cast<std::size_t>(vk_fn::name)] = reinterpret_cast<PFN_vkVoidFunction>(real.name);                \
    out.name = &trampoline<vk_fn::name, PFN_vk##name>::call;
    RTAS_VK_DEVICE_FUNCTIONS(RTAS_TEST_WRAP)
#undef RTAS_TEST_WRAP
    return out;
}

const rtas::vk::dispatch& counting_dispatch() {
    static const rtas::vk::dispatch table = counting_dispatch(gpu().d);
    return table;
}

namespace {
PFN_vkGetPhysicalDeviceProperties2 g_real_properties2 = nullptr;
as_properties_edit g_as_edit = nullptr;
VKAPI_ATTR void VKAPI_CALL properties_edited(VkPhysicalDevice pd, VkPhysicalDeviceProperties2* p) {
    g_real_properties2(pd, p);
    for (auto* s = static_cast<VkBaseOutStructure*>(p->pNext); s != nullptr; s = s->pNext)
        if (s->sType == VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR)
            g_as_edit(*reinterpret_cast<VkPhysicalDeviceAccelerationStructurePropertiesKHR*>(s));
}
} // namespace

namespace {
PFN_vkCreateAccelerationStructureKHR g_real_create_as = nullptr;
VkResult g_create_as_result = VK_ERROR_OUT_OF_DEVICE_MEMORY;
bool g_create_as_fails = false;
VKAPI_ATTR VkResult VKAPI_CALL create_as_failing(VkDevice dev, const VkAccelerationStructureCreateInfoKHR* ci,
                                                 const VkAllocationCallbacks* cb, VkAccelerationStructureKHR* as) {
    if (g_create_as_fails) return g_create_as_result;
    return g_real_create_as(dev, ci, cb, as);
}
} // namespace

bool& create_as_fails() { return g_create_as_fails; }

rtas::vk::dispatch with_failing_create_as(rtas::vk::dispatch d, VkResult result) {
    const bool wrapped_already = d.CreateAccelerationStructureKHR == &create_as_failing;
    REQUIRE_FALSE(wrapped_already);
    g_real_create_as = d.CreateAccelerationStructureKHR;
    g_create_as_result = result;
    g_create_as_fails = false;
    d.CreateAccelerationStructureKHR = &create_as_failing;
    return d;
}

rtas::vk::dispatch with_as_properties(rtas::vk::dispatch d, as_properties_edit edit) {
    // Wrapping an edited table again would make properties_edited call itself.
    const bool edited_already = d.GetPhysicalDeviceProperties2 == &properties_edited;
    REQUIRE_FALSE(edited_already);
    g_real_properties2 = d.GetPhysicalDeviceProperties2;
    g_as_edit = edit;
    d.GetPhysicalDeviceProperties2 = &properties_edited;
    return d;
}

} // namespace rtas_test
