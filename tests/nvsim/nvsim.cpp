// VK_LAYER_RTAS_nvsim: a Vulkan layer that makes lavapipe report the properties of the NVIDIA H100/H200 of the
// device machine where they change rtas's code paths, so that the GPU tests exercise those paths on every CI run
// (the gpu.<test>.nvsim ctest entries). It is a SIMULATION of properties, not of the NVIDIA driver: lavapipe still
// does all the work, so GPU timing and queue overlap, the real compaction ratios and NVIDIA's driver bugs are only
// seen by scripts/device-test on the machine itself (docs/DEVICES.md).
//
// It sits BELOW the validation layer (tests/nvsim/VkLayer_rtas_nvsim_meta.json.in orders them), so validation judges every call
// against the faked properties, as it would on the NVIDIA machine. What it fakes, and why that is faithful enough:
//  - No VK_KHR_ray_query: the extension (and VK_KHR_ray_tracing_position_fetch) is left out of
//    vkEnumerateDeviceExtensionProperties and rayQuery reads VK_FALSE; a vkCreateDevice that still asks for either
//    fails as a driver without them does. The fixture then traces through the ray-tracing pipeline, which lavapipe
//    runs for real.
//  - minAccelerationStructureScratchOffsetAlignment = NVSIM_SCRATCH_ALIGN (128; lavapipe: 8), shaderGroupBaseAlignment
//    = NVSIM_BASE_ALIGN (64; lavapipe: 32), shaderGroupHandleAlignment = NVSIM_HANDLE_ALIGN (32; lavapipe: 16). Larger
//    powers of two than lavapipe's, so anything aligned for them is aligned for lavapipe too: the driver is unaffected
//    and validation checks rtas's scratch sub-allocation and shader binding tables against the NVIDIA values.
//  - Compaction that shrinks: vkGetAccelerationStructureBuildSizesKHR reports accelerationStructureSize
//    NVSIM_AS_INFLATE percent (25) larger, rounded up to 256. vkCreateAccelerationStructureKHR given exactly such an
//    inflated size creates the structure at the driver's real size inside the app's larger buffer (valid: the buffer
//    only has to hold the structure), and lavapipe reports that real size as the compacted size, so compaction really
//    frees memory and the copy lands in a smaller structure. An unrelated create whose size happens to equal an
//    inflated size is shrunk as well, to a size the driver still accepts for the builds it was sized for.
//  - Several memory types (NVSIM_MEMTYPES=1): type 0 DEVICE_LOCAL in heap 0, types 1 HOST_VISIBLE|HOST_COHERENT and
//    2 HOST_VISIBLE|HOST_COHERENT|HOST_CACHED in heap 1, as NVIDIA lists them; every resource may use all three. All
//    three are lavapipe's one real type (host-visible device-local memory), so vkAllocateMemory allocates from it;
//    rtas's memory-type choice and the tests' mapped-memory paths then see a device-local type that is not mappable.
// Other knobs: NVSIM_KEEP_RAY_QUERY=1 leaves ray query visible. The layer prints one "nvsim:" line per process.
#include <vulkan/vk_layer.h>
#include <vulkan/vulkan.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <vector>

#define NVSIM_EXPORT extern "C" __attribute__((visibility("default")))

namespace {

constexpr const char* layer_name = "VK_LAYER_RTAS_nvsim";

std::uint32_t env(const char* name, std::uint32_t fallback) {
    const char* v = std::getenv(name);
    return v != nullptr ? static_cast<std::uint32_t>(std::strtoul(v, nullptr, 0)) : fallback;
}

// The knobs, read once per process.
struct config {
    std::uint32_t scratch_align = env("NVSIM_SCRATCH_ALIGN", 128);
    std::uint32_t base_align = env("NVSIM_BASE_ALIGN", 64);
    std::uint32_t handle_align = env("NVSIM_HANDLE_ALIGN", 32);
    std::uint32_t as_inflate_percent = env("NVSIM_AS_INFLATE", 25);
    bool hide_ray_query = env("NVSIM_KEEP_RAY_QUERY", 0) == 0;
    bool memory_types = env("NVSIM_MEMTYPES", 0) != 0;
};
const config& cfg() {
    static const config c;
    return c;
}

bool hidden(const char* extension) {
    return cfg().hide_ray_query && (std::strcmp(extension, VK_KHR_RAY_QUERY_EXTENSION_NAME) == 0 ||
                                    std::strcmp(extension, "VK_KHR_ray_tracing_position_fetch") == 0);
}

// The next layer's functions, per instance and per device (keyed by the dispatch pointer every handle starts with).
struct instance_data {
    PFN_vkGetInstanceProcAddr gipa = nullptr;
    PFN_vkDestroyInstance destroy = nullptr;
    PFN_vkEnumerateDeviceExtensionProperties enumerate_extensions = nullptr;
    PFN_vkGetPhysicalDeviceFeatures2 features2 = nullptr;
    PFN_vkGetPhysicalDeviceProperties2 properties2 = nullptr;
    PFN_vkGetPhysicalDeviceMemoryProperties memory = nullptr;
    PFN_vkGetPhysicalDeviceMemoryProperties2 memory2 = nullptr;
    PFN_vkCreateDevice create_device = nullptr;
};
struct device_data {
    PFN_vkGetDeviceProcAddr gdpa = nullptr;
    PFN_vkDestroyDevice destroy = nullptr;
    PFN_vkGetAccelerationStructureBuildSizesKHR build_sizes = nullptr;
    PFN_vkCreateAccelerationStructureKHR create_as = nullptr;
    PFN_vkGetBufferMemoryRequirements buffer_requirements = nullptr;
    PFN_vkGetBufferMemoryRequirements2 buffer_requirements2 = nullptr;
    PFN_vkGetImageMemoryRequirements image_requirements = nullptr;
    PFN_vkGetImageMemoryRequirements2 image_requirements2 = nullptr;
    PFN_vkGetDeviceBufferMemoryRequirements device_buffer_requirements = nullptr;
    PFN_vkGetDeviceImageMemoryRequirements device_image_requirements = nullptr;
    PFN_vkAllocateMemory allocate = nullptr;
};

// Leaked on purpose: the loader may call into the layer during static destruction.
std::mutex& g_mutex = *new std::mutex;
std::map<void*, instance_data>& g_instances = *new std::map<void*, instance_data>;
std::map<void*, device_data>& g_devices = *new std::map<void*, device_data>;
std::map<VkDeviceSize, VkDeviceSize>& g_real_size = *new std::map<VkDeviceSize, VkDeviceSize>; // inflated -> real

void* key(const void* dispatchable) { return *static_cast<void* const*>(dispatchable); }
instance_data inst(const void* h) {
    std::lock_guard lock(g_mutex);
    return g_instances.at(key(h));
}
device_data dev(const void* h) {
    std::lock_guard lock(g_mutex);
    return g_devices.at(key(h));
}
template <class Fn>
Fn load(PFN_vkGetInstanceProcAddr gipa, VkInstance i, const char* name) {
    return reinterpret_cast<Fn>(gipa(i, name));
}
template <class Fn>
Fn load(PFN_vkGetDeviceProcAddr gdpa, VkDevice d, const char* name) {
    return reinterpret_cast<Fn>(gdpa(d, name));
}
// The structure of `type` in a pNext chain, or null.
template <class Out>
Out* find_in_chain(void* chain, VkStructureType type) {
    for (auto* s = static_cast<VkBaseOutStructure*>(chain); s != nullptr; s = s->pNext)
        if (s->sType == type) return reinterpret_cast<Out*>(s);
    return nullptr;
}
template <class Out>
const Out* find_in_chain(const void* chain, VkStructureType type) {
    for (auto* s = static_cast<const VkBaseInStructure*>(chain); s != nullptr; s = s->pNext)
        if (s->sType == type) return reinterpret_cast<const Out*>(s);
    return nullptr;
}

// ---- instance ----

VKAPI_ATTR VkResult VKAPI_CALL CreateInstance(const VkInstanceCreateInfo* ci, const VkAllocationCallbacks* a,
                                              VkInstance* out) {
    auto* link = static_cast<VkLayerInstanceCreateInfo*>(const_cast<void*>(ci->pNext));
    while (link != nullptr &&
           !(link->sType == VK_STRUCTURE_TYPE_LOADER_INSTANCE_CREATE_INFO && link->function == VK_LAYER_LINK_INFO))
        link = static_cast<VkLayerInstanceCreateInfo*>(const_cast<void*>(link->pNext));
    if (link == nullptr) return VK_ERROR_INITIALIZATION_FAILED;
    const PFN_vkGetInstanceProcAddr gipa = link->u.pLayerInfo->pfnNextGetInstanceProcAddr;
    link->u.pLayerInfo = link->u.pLayerInfo->pNext;
    const auto create = load<PFN_vkCreateInstance>(gipa, VK_NULL_HANDLE, "vkCreateInstance");
    const VkResult r = create(ci, a, out);
    if (r != VK_SUCCESS) return r;
    const VkInstance i = *out;
    const instance_data d{
        .gipa = gipa,
        .destroy = load<PFN_vkDestroyInstance>(gipa, i, "vkDestroyInstance"),
        .enumerate_extensions = load<PFN_vkEnumerateDeviceExtensionProperties>(gipa, i, "vkEnumerateDeviceExtensionProperties"),
        .features2 = load<PFN_vkGetPhysicalDeviceFeatures2>(gipa, i, "vkGetPhysicalDeviceFeatures2"),
        .properties2 = load<PFN_vkGetPhysicalDeviceProperties2>(gipa, i, "vkGetPhysicalDeviceProperties2"),
        .memory = load<PFN_vkGetPhysicalDeviceMemoryProperties>(gipa, i, "vkGetPhysicalDeviceMemoryProperties"),
        .memory2 = load<PFN_vkGetPhysicalDeviceMemoryProperties2>(gipa, i, "vkGetPhysicalDeviceMemoryProperties2"),
        .create_device = load<PFN_vkCreateDevice>(gipa, i, "vkCreateDevice"),
    };
    std::lock_guard lock(g_mutex);
    g_instances[key(i)] = d;
    static bool announced = false;
    if (!announced) {
        announced = true;
        std::fprintf(stderr, "nvsim: scratch align %u, base align %u, handle align %u, AS size +%u%%, ray query %s, "
                     "memory types %s\n", cfg().scratch_align, cfg().base_align, cfg().handle_align,
                     cfg().as_inflate_percent, cfg().hide_ray_query ? "hidden" : "kept",
                     cfg().memory_types ? "split" : "lavapipe's");
    }
    return r;
}

VKAPI_ATTR void VKAPI_CALL DestroyInstance(VkInstance i, const VkAllocationCallbacks* a) {
    const instance_data d = inst(i);
    d.destroy(i, a);
    std::lock_guard lock(g_mutex);
    g_instances.erase(key(i));
}

VKAPI_ATTR VkResult VKAPI_CALL EnumerateDeviceExtensionProperties(VkPhysicalDevice pd, const char* layer,
                                                                  std::uint32_t* count, VkExtensionProperties* props) {
    if (layer != nullptr && std::strcmp(layer, layer_name) == 0) {
        *count = 0;
        return VK_SUCCESS;
    }
    const auto next = inst(pd).enumerate_extensions;
    if (layer != nullptr) return next(pd, layer, count, props);
    std::uint32_t n = 0;
    if (const VkResult r = next(pd, nullptr, &n, nullptr); r != VK_SUCCESS) return r;
    std::vector<VkExtensionProperties> all(n);
    if (const VkResult r = next(pd, nullptr, &n, all.data()); r != VK_SUCCESS) return r;
    std::vector<VkExtensionProperties> kept;
    for (const auto& e : all)
        if (!hidden(e.extensionName)) kept.push_back(e);
    const auto total = static_cast<std::uint32_t>(kept.size());
    if (props == nullptr) {
        *count = total;
        return VK_SUCCESS;
    }
    const std::uint32_t copied = *count < total ? *count : total;
    std::memcpy(props, kept.data(), copied * sizeof(VkExtensionProperties));
    *count = copied;
    return copied < total ? VK_INCOMPLETE : VK_SUCCESS;
}

VKAPI_ATTR void VKAPI_CALL GetPhysicalDeviceFeatures2(VkPhysicalDevice pd, VkPhysicalDeviceFeatures2* f) {
    inst(pd).features2(pd, f);
    if (!cfg().hide_ray_query) return;
    if (auto* rq = find_in_chain<VkPhysicalDeviceRayQueryFeaturesKHR>(
            f->pNext, VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR))
        rq->rayQuery = VK_FALSE;
}

VKAPI_ATTR void VKAPI_CALL GetPhysicalDeviceProperties2(VkPhysicalDevice pd, VkPhysicalDeviceProperties2* p) {
    inst(pd).properties2(pd, p);
    if (auto* as = find_in_chain<VkPhysicalDeviceAccelerationStructurePropertiesKHR>(
            p->pNext, VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_PROPERTIES_KHR))
        as->minAccelerationStructureScratchOffsetAlignment = cfg().scratch_align;
    if (auto* rt = find_in_chain<VkPhysicalDeviceRayTracingPipelinePropertiesKHR>(
            p->pNext, VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_PROPERTIES_KHR)) {
        rt->shaderGroupBaseAlignment = cfg().base_align;
        rt->shaderGroupHandleAlignment = cfg().handle_align;
    }
}

// The NVIDIA layout, over lavapipe's single memory type (heap 1 mirrors heap 0: the same system memory).
void split_memory_types(VkPhysicalDeviceMemoryProperties& m) {
    m.memoryHeapCount = 2;
    m.memoryHeaps[1] = m.memoryHeaps[0];
    m.memoryHeaps[1].flags = 0;
    m.memoryTypeCount = 3;
    m.memoryTypes[0] = {VK_MEMORY_PROPERTY_DEVICE_LOCAL_BIT, 0};
    m.memoryTypes[1] = {VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT, 1};
    m.memoryTypes[2] = {VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | VK_MEMORY_PROPERTY_HOST_COHERENT_BIT |
                            VK_MEMORY_PROPERTY_HOST_CACHED_BIT, 1};
}

VKAPI_ATTR void VKAPI_CALL GetPhysicalDeviceMemoryProperties(VkPhysicalDevice pd, VkPhysicalDeviceMemoryProperties* m) {
    inst(pd).memory(pd, m);
    if (m->memoryTypeCount == 1) split_memory_types(*m);
}

VKAPI_ATTR void VKAPI_CALL GetPhysicalDeviceMemoryProperties2(VkPhysicalDevice pd, VkPhysicalDeviceMemoryProperties2* m) {
    inst(pd).memory2(pd, m);
    if (m->memoryProperties.memoryTypeCount != 1) return;
    split_memory_types(m->memoryProperties);
    if (auto* b = find_in_chain<VkPhysicalDeviceMemoryBudgetPropertiesEXT>(
            m->pNext, VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MEMORY_BUDGET_PROPERTIES_EXT)) {
        b->heapBudget[1] = b->heapBudget[0];
        b->heapUsage[1] = b->heapUsage[0];
    }
}

VKAPI_ATTR VkResult VKAPI_CALL CreateDevice(VkPhysicalDevice pd, const VkDeviceCreateInfo* ci,
                                            const VkAllocationCallbacks* a, VkDevice* out) {
    for (std::uint32_t e = 0; e < ci->enabledExtensionCount; ++e)
        if (hidden(ci->ppEnabledExtensionNames[e])) {
            std::fprintf(stderr, "nvsim: vkCreateDevice asked for hidden %s: VK_ERROR_EXTENSION_NOT_PRESENT\n",
                         ci->ppEnabledExtensionNames[e]);
            return VK_ERROR_EXTENSION_NOT_PRESENT;
        }
    if (const auto* rq = find_in_chain<VkPhysicalDeviceRayQueryFeaturesKHR>(
            ci->pNext, VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR);
        rq != nullptr && rq->rayQuery && cfg().hide_ray_query) {
        std::fprintf(stderr, "nvsim: vkCreateDevice asked for rayQuery: VK_ERROR_FEATURE_NOT_PRESENT\n");
        return VK_ERROR_FEATURE_NOT_PRESENT;
    }
    auto* link = static_cast<VkLayerDeviceCreateInfo*>(const_cast<void*>(ci->pNext));
    while (link != nullptr &&
           !(link->sType == VK_STRUCTURE_TYPE_LOADER_DEVICE_CREATE_INFO && link->function == VK_LAYER_LINK_INFO))
        link = static_cast<VkLayerDeviceCreateInfo*>(const_cast<void*>(link->pNext));
    if (link == nullptr) return VK_ERROR_INITIALIZATION_FAILED;
    const PFN_vkGetDeviceProcAddr gdpa = link->u.pLayerInfo->pfnNextGetDeviceProcAddr;
    link->u.pLayerInfo = link->u.pLayerInfo->pNext;
    const VkResult r = inst(pd).create_device(pd, ci, a, out);
    if (r != VK_SUCCESS) return r;
    const VkDevice d = *out;
    const device_data data{
        .gdpa = gdpa,
        .destroy = load<PFN_vkDestroyDevice>(gdpa, d, "vkDestroyDevice"),
        .build_sizes = load<PFN_vkGetAccelerationStructureBuildSizesKHR>(gdpa, d, "vkGetAccelerationStructureBuildSizesKHR"),
        .create_as = load<PFN_vkCreateAccelerationStructureKHR>(gdpa, d, "vkCreateAccelerationStructureKHR"),
        .buffer_requirements = load<PFN_vkGetBufferMemoryRequirements>(gdpa, d, "vkGetBufferMemoryRequirements"),
        .buffer_requirements2 = load<PFN_vkGetBufferMemoryRequirements2>(gdpa, d, "vkGetBufferMemoryRequirements2"),
        .image_requirements = load<PFN_vkGetImageMemoryRequirements>(gdpa, d, "vkGetImageMemoryRequirements"),
        .image_requirements2 = load<PFN_vkGetImageMemoryRequirements2>(gdpa, d, "vkGetImageMemoryRequirements2"),
        .device_buffer_requirements = load<PFN_vkGetDeviceBufferMemoryRequirements>(gdpa, d, "vkGetDeviceBufferMemoryRequirements"),
        .device_image_requirements = load<PFN_vkGetDeviceImageMemoryRequirements>(gdpa, d, "vkGetDeviceImageMemoryRequirements"),
        .allocate = load<PFN_vkAllocateMemory>(gdpa, d, "vkAllocateMemory"),
    };
    std::lock_guard lock(g_mutex);
    g_devices[key(d)] = data;
    return r;
}

// ---- device ----

VKAPI_ATTR void VKAPI_CALL DestroyDevice(VkDevice d, const VkAllocationCallbacks* a) {
    const device_data data = dev(d);
    data.destroy(d, a);
    std::lock_guard lock(g_mutex);
    g_devices.erase(key(d));
}

VKAPI_ATTR void VKAPI_CALL GetAccelerationStructureBuildSizesKHR(VkDevice d, VkAccelerationStructureBuildTypeKHR type,
                                                                 const VkAccelerationStructureBuildGeometryInfoKHR* info,
                                                                 const std::uint32_t* counts,
                                                                 VkAccelerationStructureBuildSizesInfoKHR* sizes) {
    dev(d).build_sizes(d, type, info, counts, sizes);
    const std::uint32_t pct = cfg().as_inflate_percent;
    if (pct == 0) return;
    const VkDeviceSize real = sizes->accelerationStructureSize;
    const VkDeviceSize inflated = (real + real * pct / 100 + 255) / 256 * 256;
    std::lock_guard lock(g_mutex);
    VkDeviceSize& known = g_real_size[inflated]; // two real sizes may round to one inflated: keep the larger
    if (real > known) known = real;
    sizes->accelerationStructureSize = inflated;
}

VKAPI_ATTR VkResult VKAPI_CALL CreateAccelerationStructureKHR(VkDevice d, const VkAccelerationStructureCreateInfoKHR* ci,
                                                             const VkAllocationCallbacks* a,
                                                             VkAccelerationStructureKHR* out) {
    VkAccelerationStructureCreateInfoKHR real = *ci;
    {
        std::lock_guard lock(g_mutex);
        if (const auto it = g_real_size.find(ci->size); it != g_real_size.end()) real.size = it->second;
    }
    return dev(d).create_as(d, &real, a, out);
}

// Every resource may use all three faked types (lavapipe's bits are 0x1).
void widen(std::uint32_t& bits) {
    if (bits & 1u) bits = 0x7u;
}
VKAPI_ATTR void VKAPI_CALL GetBufferMemoryRequirements(VkDevice d, VkBuffer b, VkMemoryRequirements* r) {
    dev(d).buffer_requirements(d, b, r);
    widen(r->memoryTypeBits);
}
VKAPI_ATTR void VKAPI_CALL GetBufferMemoryRequirements2(VkDevice d, const VkBufferMemoryRequirementsInfo2* i,
                                                        VkMemoryRequirements2* r) {
    dev(d).buffer_requirements2(d, i, r);
    widen(r->memoryRequirements.memoryTypeBits);
}
VKAPI_ATTR void VKAPI_CALL GetImageMemoryRequirements(VkDevice d, VkImage i, VkMemoryRequirements* r) {
    dev(d).image_requirements(d, i, r);
    widen(r->memoryTypeBits);
}
VKAPI_ATTR void VKAPI_CALL GetImageMemoryRequirements2(VkDevice d, const VkImageMemoryRequirementsInfo2* i,
                                                       VkMemoryRequirements2* r) {
    dev(d).image_requirements2(d, i, r);
    widen(r->memoryRequirements.memoryTypeBits);
}
VKAPI_ATTR void VKAPI_CALL GetDeviceBufferMemoryRequirements(VkDevice d, const VkDeviceBufferMemoryRequirements* i,
                                                             VkMemoryRequirements2* r) {
    dev(d).device_buffer_requirements(d, i, r);
    widen(r->memoryRequirements.memoryTypeBits);
}
VKAPI_ATTR void VKAPI_CALL GetDeviceImageMemoryRequirements(VkDevice d, const VkDeviceImageMemoryRequirements* i,
                                                            VkMemoryRequirements2* r) {
    dev(d).device_image_requirements(d, i, r);
    widen(r->memoryRequirements.memoryTypeBits);
}
VKAPI_ATTR VkResult VKAPI_CALL AllocateMemory(VkDevice d, const VkMemoryAllocateInfo* ai, const VkAllocationCallbacks* a,
                                              VkDeviceMemory* m) {
    VkMemoryAllocateInfo real = *ai;
    real.memoryTypeIndex = 0;
    return dev(d).allocate(d, &real, a, m);
}

// ---- dispatch ----

template <class Fn>
PFN_vkVoidFunction fn(Fn f) {
    return reinterpret_cast<PFN_vkVoidFunction>(f);
}
bool is(const char* name, const char* a, const char* b = nullptr) {
    return std::strcmp(name, a) == 0 || (b != nullptr && std::strcmp(name, b) == 0);
}

PFN_vkVoidFunction device_function(const char* n) {
    if (is(n, "vkDestroyDevice")) return fn(DestroyDevice);
    if (is(n, "vkGetAccelerationStructureBuildSizesKHR")) return fn(GetAccelerationStructureBuildSizesKHR);
    if (is(n, "vkCreateAccelerationStructureKHR")) return fn(CreateAccelerationStructureKHR);
    if (!cfg().memory_types) return nullptr;
    if (is(n, "vkGetBufferMemoryRequirements")) return fn(GetBufferMemoryRequirements);
    if (is(n, "vkGetBufferMemoryRequirements2", "vkGetBufferMemoryRequirements2KHR")) return fn(GetBufferMemoryRequirements2);
    if (is(n, "vkGetImageMemoryRequirements")) return fn(GetImageMemoryRequirements);
    if (is(n, "vkGetImageMemoryRequirements2", "vkGetImageMemoryRequirements2KHR")) return fn(GetImageMemoryRequirements2);
    if (is(n, "vkGetDeviceBufferMemoryRequirements", "vkGetDeviceBufferMemoryRequirementsKHR"))
        return fn(GetDeviceBufferMemoryRequirements);
    if (is(n, "vkGetDeviceImageMemoryRequirements", "vkGetDeviceImageMemoryRequirementsKHR"))
        return fn(GetDeviceImageMemoryRequirements);
    if (is(n, "vkAllocateMemory")) return fn(AllocateMemory);
    return nullptr;
}

VKAPI_ATTR PFN_vkVoidFunction VKAPI_CALL GetDeviceProcAddr(VkDevice d, const char* n) {
    if (is(n, "vkGetDeviceProcAddr")) return fn(GetDeviceProcAddr);
    // A wrapper only for what the device below exposes (vkGetDeviceProcAddr answers NULL for the rest).
    const PFN_vkVoidFunction next = dev(d).gdpa(d, n);
    if (next == nullptr) return nullptr;
    if (auto f = device_function(n)) return f;
    return next;
}

VKAPI_ATTR PFN_vkVoidFunction VKAPI_CALL GetInstanceProcAddr(VkInstance i, const char* n) {
    if (is(n, "vkGetInstanceProcAddr")) return fn(GetInstanceProcAddr);
    if (is(n, "vkGetDeviceProcAddr")) return fn(GetDeviceProcAddr);
    if (is(n, "vkCreateInstance")) return fn(CreateInstance);
    if (is(n, "vkDestroyInstance")) return fn(DestroyInstance);
    if (is(n, "vkCreateDevice")) return fn(CreateDevice);
    if (is(n, "vkEnumerateDeviceExtensionProperties")) return fn(EnumerateDeviceExtensionProperties);
    if (is(n, "vkGetPhysicalDeviceFeatures2", "vkGetPhysicalDeviceFeatures2KHR")) return fn(GetPhysicalDeviceFeatures2);
    if (is(n, "vkGetPhysicalDeviceProperties2", "vkGetPhysicalDeviceProperties2KHR")) return fn(GetPhysicalDeviceProperties2);
    if (cfg().memory_types) {
        if (is(n, "vkGetPhysicalDeviceMemoryProperties")) return fn(GetPhysicalDeviceMemoryProperties);
        if (is(n, "vkGetPhysicalDeviceMemoryProperties2", "vkGetPhysicalDeviceMemoryProperties2KHR"))
            return fn(GetPhysicalDeviceMemoryProperties2);
    }
    if (auto f = device_function(n)) return f;
    if (i == VK_NULL_HANDLE) return nullptr;
    return inst(i).gipa(i, n);
}

} // namespace

// Loader-layer interface version 2: the loader asks for the two entry points through this one export.
NVSIM_EXPORT VKAPI_ATTR VkResult VKAPI_CALL vkNegotiateLoaderLayerInterfaceVersion(VkNegotiateLayerInterface* v) {
    if (v->loaderLayerInterfaceVersion > 2) v->loaderLayerInterfaceVersion = 2;
    v->pfnGetInstanceProcAddr = GetInstanceProcAddr;
    v->pfnGetDeviceProcAddr = GetDeviceProcAddr;
    v->pfnGetPhysicalDeviceProcAddr = nullptr;
    return VK_SUCCESS;
}
