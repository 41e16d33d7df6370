#ifndef RTAS_BLAS_ENTRY_HPP
#define RTAS_BLAS_ENTRY_HPP

// What the BLAS cache hands out: an entry's state, its dense handle, the answer of a request, the entry itself and
// the report of a failed mesh. Plain values; the cache (rtas/blas_cache.hpp) owns the entries.
//
// States: absent -> queued -> building -> built (-> compacted); building -> queued (retry); building -> failed.
// Only built and compacted are ready (may be instanced by a TLAS).
// Handles are dense {index, generation} (rtas/handle.hpp): O(1) access; a removed entry's handle is stale forever.

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "rtas/handle.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"

namespace rtas {

enum class blas_state : std::uint8_t { absent, queued, building, built, compacted, failed };

// Whether a BLAS in state s may be referenced by a TLAS.
constexpr bool is_ready(blas_state s) noexcept {
    return s == blas_state::built || s == blas_state::compacted;
}

constexpr const char* to_string(blas_state s) noexcept {
    switch (s) {
    case blas_state::absent: return "absent";
    case blas_state::queued: return "queued";
    case blas_state::building: return "building";
    case blas_state::built: return "built";
    case blas_state::compacted: return "compacted";
    case blas_state::failed: return "failed";
    }
    return "?";
}

// Answer of blas_cache::request. queued_now: this call created the entry (the caller pushes it to the build queue).
struct blas_lookup {
    blas_handle handle{};
    blas_state state = blas_state::absent;
    std::uint64_t device_address = 0; // non-zero only when ready()
    bool queued_now = false;
    std::uint64_t triangles = 0;      // the entry's estimates, for the build job
    std::uint64_t bytes = 0;

    constexpr bool ready() const noexcept { return is_ready(state); }
    constexpr blas_ref ref() const noexcept { return {ready(), ready() ? device_address : 0}; }
    // What the TLAS packer needs: lets a lookup return blas_lookup directly.
    constexpr operator blas_ref() const noexcept { return ref(); }
};

// One cache entry. Read-only to users through get(); the backend builds from surfaces.
template <class Payload>
struct blas_entry {
    std::uint64_t key = 0;
    blas_state state = blas_state::absent;
    std::vector<surface_desc> surfaces;   // captured at request time
    std::vector<std::uint64_t> buffers;   // captured at request time (for remove_by_buffer)
    std::uint64_t triangle_estimate = 0;
    std::uint64_t byte_estimate = 0;
    std::uint64_t bytes = 0;              // actual bytes once built (0 before)
    std::optional<Payload> payload;       // present in built / compacted
    std::uint64_t device_address = 0;     // the TLAS's accelerationStructureReference once ready
    std::uint64_t last_used = 0;          // newest frame that requested or touched it
    bool deformable = false;
    bool by_pointer = false;              // identified by address (a mesh without mesh_traits::key)
    const void* type = nullptr;           // which mesh type captured it (detail::mesh_type_tag)
    std::uint64_t geometry_hash = 0;      // of the captured surfaces (detail::geometry_hash)
    std::string debug_name;               // mesh_traits::name, empty without one (the BLAS's debug name)
    error failure{};                      // why the backend gave up, in state failed (code ok otherwise)

    // How errors name this entry's mesh: "mesh <key>" or "mesh 0x<address>".
    std::string name() const { return detail::mesh_name(key, by_pointer); }
};

// A mesh whose build the backend gave up on (state failed), as blas_cache::failed lists it.
struct failed_mesh {
    blas_handle handle{};
    std::uint64_t key = 0;   // mesh_traits::key, or the address of a mesh without one
    bool by_pointer = false; // key is an address
    error failure{};         // the last build error, naming the mesh
};

} // namespace rtas

#endif // RTAS_BLAS_ENTRY_HPP
