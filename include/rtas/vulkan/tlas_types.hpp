#ifndef RTAS_VULKAN_TLAS_TYPES_HPP
#define RTAS_VULKAN_TLAS_TYPES_HPP

// The TLAS builder's vocabulary (rtas/vulkan/tlas_builder.hpp): how it is configured, the view of a frame's
// instance records, what one record() built, and its counters.

#include <cstdint>
#include <span>
#include <type_traits>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/vulkan/instance_ring.hpp"

namespace rtas::vk {

// The build-flag preference (VK_BUILD_ACCELERATION_STRUCTURE_PREFER_FAST_TRACE_BIT_KHR or ..._FAST_BUILD_BIT_KHR).
enum class tlas_build_preference : std::uint8_t { fast_trace, fast_build };

// How the TLAS is built: everything but the frame count, which belongs to whoever owns the frame contract (the
// manager's manager_create_info::frames_in_flight, or tlas_builder_create_info's).
struct tlas_options {
    // Instance records each frame holds before the first growth (>= 1). Memory: 64 bytes x frames_in_flight each.
    std::uint32_t initial_instance_capacity = 256;
    // Capacity (instances, TLAS storage, scratch) is multiplied by this when it runs out (>= 2). Never shrinks.
    std::uint32_t growth_factor = 2;
    // Build with ALLOW_UPDATE and refit when rtas::can_update allows (same count and order_key). false: always a
    // full build.
    bool allow_update = true;
    // A full rebuild after this many consecutive updates, since refit quality degrades (O3DE: 8). 0: no limit.
    std::uint32_t rebuild_every = 8;
    // PREFER_FAST_TRACE (default: a TLAS is traced by many rays) or PREFER_FAST_BUILD.
    tlas_build_preference preference = tlas_build_preference::fast_trace;
    // See instance_memory_mode (rtas/vulkan/instance_ring.hpp).
    instance_memory_mode instance_memory = instance_memory_mode::host_visible;
    // Pipeline stages whose shaders read the TLAS with ray queries or trace rays. Each must be supported by the
    // queue the command buffer goes to; VK_PIPELINE_STAGE_RAY_TRACING_SHADER_BIT_KHR needs the ray-tracing pipeline
    // extension enabled. Used on both sides of the builder's barriers.
    VkPipelineStageFlags reader_stages = VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT | VK_PIPELINE_STAGE_FRAGMENT_SHADER_BIT;
    // Scratch address alignment; 0: minAccelerationStructureScratchOffsetAlignment queried from the device.
    std::uint32_t scratch_alignment = 0;
};

struct tlas_builder_create_info {
    // Frames the engine has in flight (>= 1): one instance segment and one TLAS per frame.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    tlas_options options{};
};

// A writable view of one frame's instance records (VkAccelerationStructureInstanceKHR layout, 64 bytes each; the
// packer's rtas::instance_record has the same layout). Mapped host memory, possibly not coherent: write `count`
// records, do not read back; record() flushes them. Valid until the next instances() or record() call for a later
// frame, or a growth.
struct instance_view {
    void* data = nullptr;         // first record; its device address is 16-byte aligned (VUID-...-pInfos-03715)
    std::uint32_t capacity = 0;   // records that fit (>= count); contents are undefined on entry
    std::uint32_t count = 0;      // records asked for
    VkDeviceAddress address = 0;  // device address of data (in staged mode: of the upload segment)

    VkAccelerationStructureInstanceKHR* records() const noexcept {
        return static_cast<VkAccelerationStructureInstanceKHR*>(data);
    }
    // The view as records of the caller's 64-byte instance type (e.g. rtas::instance_record).
    template <class Record>
    std::span<Record> as() const noexcept {
        static_assert(sizeof(Record) == instance_record_size && std::is_trivially_copyable_v<Record>,
                      "rtas::vk::instance_view::as<Record>: Record must be a trivially copyable 64-byte instance record");
        return {static_cast<Record*>(data), count};
    }
};

// What record() did. The handle is frame's slot's TLAS: bind it for this frame (one descriptor per frame in flight,
// or a rewrite per frame). It stays alive until a later record() of the same slot grows it, which hands it to that
// record's retire sink with that later frame.
struct tlas_frame {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE; // bind this for the frame's ray queries
    VkDeviceAddress address = 0;                       // its device address
    bool updated = false;                              // true: refit (MODE_UPDATE), false: full build
    std::uint32_t count = 0;                           // instances in it
};

// Counters since create(). Reallocations count growth events after create() (create's own allocations excluded).
struct tlas_builder_stats {
    std::uint64_t builds = 0;
    std::uint64_t updates = 0;
    // Instance ring growths. Each allocates the ring (and, staged, the device buffer) once for all frames; with
    // initial capacity C, factor g and peak count n this is exactly ceil(log_g(n / C)) for n > C, else 0.
    std::uint32_t instance_reallocations = 0;
    std::uint32_t storage_reallocations = 0;   // TLAS storage growths (per frame slot, so up to F per step)
    std::uint32_t scratch_reallocations = 0;   // scratch growths
    VkDeviceSize instance_capacity = 0;        // current records per frame
    VkDeviceSize scratch_size = 0;             // current scratch bytes (as requested)
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_TLAS_TYPES_HPP
