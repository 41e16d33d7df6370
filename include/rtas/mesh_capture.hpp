#ifndef RTAS_MESH_CAPTURE_HPP
#define RTAS_MESH_CAPTURE_HPP

// Capture of a mesh: the value the BLAS cache keeps of a mesh instead of the mesh itself. capture_mesh(mesh, rules)
// validates the mesh with the one rtas::surface_validator and copies what a build needs: its identity (key, or the
// address and a weak_ptr of a mesh passed as std::shared_ptr), its surface_descs, its buffer handles, its estimates
// and deformable flag, and a hash of its geometry. The result is a plain value that owns no GPU object and refers
// to the mesh only through that weak_ptr.
//
// Thread safety: capture_mesh is a pure function of its arguments. Several threads may capture at once (a loader
// thread each), provided no thread modifies the mesh being captured meanwhile; a captured_mesh may be moved to
// another thread (the render thread submits it with blas_cache::request, or through rtas::request_queue).
//
// The rules are a copy of the cache's (blas_cache::capture_rules()): the same limits the cache checks on the render
// thread. The cache checks the captured surfaces again at submission against its own limits, so a capture made
// under other rules never admits geometry the builder would reject.
// Exceptions: std::bad_alloc from the copies propagates; nothing else throws.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "rtas/detail/hash.hpp"
#include "rtas/result.hpp"
#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// What a capture is checked against. Plain value; blas_cache::capture_rules() answers the cache's own.
struct mesh_capture_rules {
    surface_validator validator{};                 // the device's limits (the cache's, set_surface_limits)
    std::uint32_t max_surfaces_per_mesh = 1u << 16; // a mesh with more is errc::out_of_range
};

// A validated copy of one mesh, as the cache stores it. Movable, not tied to any cache.
struct captured_mesh {
    std::uint64_t key = 0;                 // mesh_traits::key, or the mesh's address (by_pointer)
    bool by_pointer = false;               // identified by address: owner holds the mesh's shared_ptr, weakly
    std::weak_ptr<const void> owner;       // the owner of a mesh identified by address; empty otherwise
    const void* type = nullptr;            // which mesh type was captured (keys are shared across types)
    std::vector<surface_desc> surfaces;
    std::vector<std::uint64_t> buffers;    // buffer handles, for remove_by_buffer
    std::uint64_t triangle_estimate = 0;
    std::uint64_t byte_estimate = 0;
    bool deformable = false;
    std::uint64_t geometry_hash = 0;       // of surfaces (topology only for deformable meshes)
    std::string debug_name;                // mesh_traits::name, empty without one

    // How errors name this mesh: "mesh <key>" or "mesh 0x<address>".
    std::string name() const;
};

namespace detail {
// One address per mesh type: an entry remembers which type captured it.
template <class Mesh>
inline constexpr char mesh_type_tag = 0;

// Key of a mesh without mesh_traits::key: its address. Works on freed pointers (no dereference).
inline std::uint64_t pointer_key(const void* p) noexcept {
    return static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(p));
}

// Hash of what a BLAS is built from. Deformable meshes may move their vertices (refits): only the topology counts.
inline std::uint64_t surface_hash(std::uint64_t h, const surface_desc& d, bool deformable) noexcept {
    auto mix = [&h](std::uint64_t v) { h = mix64(h ^ (v + 0x9e3779b97f4a7c15ull + (h << 6) + (h >> 2))); };
    mix(d.triangle_count);
    mix(d.max_vertex);
    mix(static_cast<std::uint64_t>(d.vertex_format));
    mix(static_cast<std::uint64_t>(d.index));
    mix(d.opaque ? 1u : 0u);
    if (!deformable) {
        mix(d.vertex_address);
        mix(d.vertex_stride);
        mix(d.index_address);
    }
    return h;
}
template <class Mesh>
std::uint64_t geometry_hash(const Mesh& mesh, bool deformable) {
    using A = mesh_access<Mesh>;
    const std::size_t n = A::surface_count(mesh);
    std::uint64_t h = mix64(n);
    for (std::size_t s = 0; s < n; ++s) h = surface_hash(h, A::surface(mesh, s), deformable);
    return h;
}

// "mesh 800" for a key, "mesh 0x55d0c0a0" for an address (a mesh without a key).
inline std::string mesh_name(std::uint64_t key, bool by_pointer) {
    if (!by_pointer) return "mesh " + std::to_string(key);
    char hex[19] = "0x";
    int n = 2;
    for (int shift = 60; shift >= 0; shift -= 4) {
        const unsigned d = static_cast<unsigned>(key >> shift) & 0xFu;
        if (n == 2 && d == 0 && shift != 0) continue;
        hex[n++] = static_cast<char>(d < 10 ? '0' + d : 'a' + d - 10);
    }
    hex[n] = 0;
    return std::string("mesh ") + hex;
}

// The concept checks at the API boundary, shared by capture_mesh and blas_cache::request: each names the concept
// and the fix, and answers whether the type passed (so the caller's `if constexpr` skips the rest).
template <class Mesh>
constexpr bool require_mesh_type() noexcept {
    static_assert(mesh_type<Mesh>, "rtas::mesh_type<Mesh> not satisfied: specialise rtas::mesh_traits<Mesh> "
                                   "(surface_count, surface) or give Mesh a `surfaces` range of rtas::surface_desc");
    return mesh_type<Mesh>;
}
template <class Mesh>
constexpr bool require_keyed_mesh_type() noexcept {
    static_assert(!mesh_type<Mesh> || keyed_mesh_type<Mesh>, "rtas::keyed_mesh_type<Mesh> not satisfied: a mesh "
                                                             "without mesh_traits::key must be passed as "
                                                             "std::shared_ptr<Mesh>");
    return require_mesh_type<Mesh>() && keyed_mesh_type<Mesh>;
}

// Every check a mesh must pass before it is captured: some surfaces, at most max_surfaces_per_mesh, the engine's
// mesh_traits::validate, then each surface and the totals through the validator. Errors name the mesh.
template <class Mesh>
result<void> check_mesh(const Mesh& mesh, const std::string& name, const mesh_capture_rules& rules) {
    using A = mesh_access<Mesh>;
    const std::size_t n = A::surface_count(mesh);
    if (n == 0) return make_error(errc::invalid_argument, name + ": no surfaces");
    if (n > rules.max_surfaces_per_mesh)
        return make_error(errc::out_of_range, name + " has " + std::to_string(n) +
                                                  " surfaces, more than max_surfaces_per_mesh " +
                                                  std::to_string(rules.max_surfaces_per_mesh));
    if (result<void> v = A::validate(mesh); !v) return v;
    surface_totals totals;
    for (std::size_t s = 0; s < n; ++s)
        if (result<void> v = rules.validator.check(A::surface(mesh, s), s, name, totals); !v) return v;
    return rules.validator.check_totals(totals, name);
}

// Fills every field of c from a mesh that passed check_mesh, except the identity (key, by_pointer, owner).
template <class Mesh>
void capture_into(const Mesh& mesh, captured_mesh& c) {
    using A = mesh_access<Mesh>;
    const std::size_t n = A::surface_count(mesh);
    c.surfaces.clear();
    c.surfaces.reserve(n);
    for (std::size_t s = 0; s < n; ++s) c.surfaces.push_back(A::surface(mesh, s));
    const std::size_t nb = A::buffer_count(mesh);
    c.buffers.clear();
    c.buffers.reserve(nb);
    for (std::size_t b = 0; b < nb; ++b) c.buffers.push_back(A::buffer(mesh, b));
    c.type = &mesh_type_tag<Mesh>;
    c.triangle_estimate = A::triangle_estimate(mesh);
    c.byte_estimate = A::byte_estimate(mesh);
    c.deformable = A::deformable(mesh);
    c.geometry_hash = geometry_hash(mesh, c.deformable);
    c.debug_name = A::name(mesh);
}

// The std::shared_ptr<Mesh> route shared by capture_mesh and blas_cache::request: the concept check, the null check
// (the error names `who`), then keyed(mesh) for a mesh with mesh_traits::key, by_address(mesh, key) for one without
// (key: its address, pointer_key). R is the callers' result type.
template <class R, class Mesh, class Keyed, class ByAddress>
R visit_shared_mesh(const std::shared_ptr<Mesh>& mesh, const char* who, Keyed&& keyed, ByAddress&& by_address) {
    using M = std::remove_cv_t<Mesh>;
    if constexpr (!require_mesh_type<M>()) {
        return make_error(errc::invalid_argument, "not a mesh type"); // unreachable: the static_assert fired
    } else {
        if (!mesh) return make_error(errc::invalid_argument, std::string(who) + ": null mesh pointer");
        if constexpr (keyed_mesh_type<M>) return keyed(*mesh);
        else return by_address(*mesh, pointer_key(mesh.get()));
    }
}
} // namespace detail

inline std::string captured_mesh::name() const { return detail::mesh_name(key, by_pointer); }

// Validates and captures a keyed mesh (const Mesh& or const Mesh*). Errors: the mesh's own (errc::invalid_argument
// for no surfaces or a null pointer, out_of_range, unsupported, ... from the validator), naming it.
template <class Mesh>
result<captured_mesh> capture_mesh(const Mesh& mesh, const mesh_capture_rules& rules = {}) {
    if constexpr (detail::require_keyed_mesh_type<Mesh>()) {
        captured_mesh c;
        c.key = mesh_access<Mesh>::key(mesh);
        if (result<void> v = detail::check_mesh(mesh, c.name(), rules); !v) return std::move(v).error();
        detail::capture_into(mesh, c);
        return c;
    } else {
        return make_error(errc::invalid_argument, "not a keyed mesh type"); // unreachable: the static_assert fired
    }
}
template <class Mesh>
result<captured_mesh> capture_mesh(const Mesh* mesh, const mesh_capture_rules& rules = {}) {
    if (!mesh) return make_error(errc::invalid_argument, "capture_mesh: null mesh pointer");
    return capture_mesh(*mesh, rules);
}
template <class Mesh>
result<captured_mesh> capture_mesh(Mesh* mesh, const mesh_capture_rules& rules = {}) {
    return capture_mesh(static_cast<const Mesh*>(mesh), rules);
}
// Any mesh type by shared ownership: a mesh with a key is identified by it, one without by its address, the capture
// keeping a weak_ptr so that a later mesh at the same address is recognised as another mesh.
template <class Mesh>
result<captured_mesh> capture_mesh(const std::shared_ptr<Mesh>& mesh, const mesh_capture_rules& rules = {}) {
    return detail::visit_shared_mesh<result<captured_mesh>>(
        mesh, "capture_mesh", [&](const auto& m) { return capture_mesh(m, rules); },
        [&](const auto& m, std::uint64_t key) -> result<captured_mesh> {
            captured_mesh c;
            c.key = key;
            c.by_pointer = true;
            if (result<void> v = detail::check_mesh(m, c.name(), rules); !v) return std::move(v).error();
            detail::capture_into(m, c);
            c.owner = std::static_pointer_cast<const void>(mesh);
            return c;
        });
}

} // namespace rtas

#endif // RTAS_MESH_CAPTURE_HPP
