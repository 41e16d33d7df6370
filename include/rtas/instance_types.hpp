#ifndef RTAS_INSTANCE_TYPES_HPP
#define RTAS_INSTANCE_TYPES_HPP

// The retained instance set's values: an instance's packed fields, a placement (mesh, transform, fields), a mesh's
// state told with an add, the change runs and upload plan one collect() answers, the set's counters and its
// create-info. Plain values; the set (rtas/instance_set.hpp) owns the instances, rtas/instance_decision.hpp holds
// the build decision.

#include <cstddef>
#include <cstdint>
#include <span>

#include "rtas/aabb.hpp"
#include "rtas/config.hpp"
#include "rtas/instance_decision.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// The packed per-instance fields. custom_index and sbt_offset have 24 bits, mask and flags 8 (out of range:
// errc::out_of_range).
struct instance_fields {
    std::uint32_t mask = default_instance_mask;   // ANDed with the ray's cull mask
    std::uint32_t flags = default_instance_flags; // VkGeometryInstanceFlagsKHR
    std::uint32_t custom_index = 0;               // gl_InstanceCustomIndexEXT
    std::uint32_t sbt_offset = 0;                 // instanceShaderBindingTableRecordOffset

    friend constexpr bool operator==(const instance_fields&, const instance_fields&) = default;
};

// One placement: which mesh, where, with which fields.
template <class MeshKey>
struct basic_placement {
    MeshKey mesh{};                          // the mesh's key, as the BLAS cache identifies it
    transform3x4 transform = identity_transform; // row-major 3x4, object to world; must be finite
    instance_fields fields{};
};

// A mesh's state as the BLAS cache knows it, told to the set together with an add (instance_set::add(p, mesh)).
struct instance_mesh_state {
    std::uint64_t address = 0; // its BLAS's device address; 0: no ready BLAS
    aabb bounds{};             // its object-space box; empty: unknown (the set keeps what it knows); a NaN or
                               // infinite bound: unknown (the set forgets the box it knew)
};

// A run of changed records: indices [first, first + count) of records().
struct record_range {
    std::uint32_t first = 0;
    std::uint32_t count = 0;
};

// What one collect() answers: what to upload into the persistent instance buffer and what to build from it.
struct upload_plan {
    build_decision decision{};
    std::uint32_t count = 0;              // the TLAS's instance count (= records in the buffer that matter)
    std::span<const record_range> ranges; // runs to copy, ascending and disjoint; valid until the set next changes
    std::size_t records = 0;              // records in the runs: what stage() writes
    std::uint64_t bytes = 0;              // records * 64: the upload
};

// Counters since creation.
struct instance_set_stats {
    std::uint64_t collects = 0;
    std::uint64_t skipped = 0;            // collects that answered none
    std::uint64_t updates = 0;
    std::uint64_t rebuilds = 0;
    std::uint64_t records_uploaded = 0;   // sum of upload_plan::records
    std::uint64_t bytes_uploaded = 0;
    std::uint64_t mesh_events = 0;        // on_blas_ready / on_blas_gone calls that changed something
};

struct instance_set_create_info {
    // Instances (and slots) reserved up front, so the first frames do not reallocate.
    std::uint32_t initial_capacity = 0;
    // BLAS address of hole records: the Vulkan layer's empty BLAS (rtas/instance_set.hpp says why); 0: holes are
    // inactive.
    std::uint64_t hole_address = 0;
    update_policy policy{};
};

} // namespace rtas

#endif // RTAS_INSTANCE_TYPES_HPP
