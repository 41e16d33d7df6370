#ifndef RTAS_MESH_TRAITS_HPP
#define RTAS_MESH_TRAITS_HPP

// How rtas reads the engine's meshes: surface_desc (one triangle geometry, as the backend builds it) and
// mesh_traits<Mesh> (key, surfaces, buffers, estimates, deformable flag, name, bounds), detected from members where the
// mesh has them or specialised by the engine; mesh_access<Mesh> supplies the optional members' defaults. The
// concepts rtas::mesh_type and rtas::keyed_mesh_type are checked with a static_assert at every API boundary, so a
// wrong type fails with one line that names the concept. Nothing here calls Vulkan; <vulkan/vulkan_core.h> is
// included for plain types only.

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <ranges>
#include <string_view>
#include <type_traits>
#include <utility>

#include <vulkan/vulkan_core.h>

#include "rtas/aabb.hpp"
#include "rtas/config.hpp"
#include "rtas/fwd.hpp"
#include "rtas/result.hpp"

namespace rtas {

// Index width of a surface; none means non-indexed triangles (vertices 3i, 3i+1, 3i+2).
enum class index_type : std::uint8_t { none, u16, u32 };

// Bytes of one index of type t (0 for none).
constexpr std::uint32_t index_size(index_type t) noexcept {
    return t == index_type::u16 ? 2u : t == index_type::u32 ? 4u : 0u;
}

// One triangle geometry of a BLAS, as the backend records it. Addresses are VkDeviceAddress values that already
// include every offset (index_address = index buffer address + first index * index size). Plain value: the cache
// captures copies at request time and the backend builds from those, never from the mesh object.
// A surface with triangle_count 0 is still a geometry of the BLAS, without primitives (its other fields are not
// read), so a hit's geometry index (gl_GeometryIndexEXT) is always its surface's index. The buffers behind the
// addresses need VK_BUFFER_USAGE_ACCELERATION_STRUCTURE_BUILD_INPUT_READ_ONLY_BIT_KHR and SHADER_DEVICE_ADDRESS usage
// (VUID-vkCmdBuildAccelerationStructuresKHR-geometry-03673).
struct surface_desc {
    std::uint64_t vertex_address = 0;                   // first vertex position; must not be 0
    VkFormat vertex_format = VK_FORMAT_R32G32B32_SFLOAT; // position format
    std::uint64_t vertex_stride = 0;                     // bytes between vertices; must not be 0
    std::uint32_t max_vertex = 0;                        // highest vertex index referenced
    std::uint64_t index_address = 0;                     // first index; must not be 0 unless index is none
    index_type index = index_type::u32;                  // index width
    std::uint32_t triangle_count = 0;                    // triangles of this surface
    bool opaque = true;                                  // VK_GEOMETRY_OPAQUE_BIT_KHR; false for alpha-tested
};


// Bytes per triangle assumed by the default byte estimate when a mesh gives none (an over-estimate, so budgets
// err on the safe side; docs/PERFORMANCE.md gives the measured figure).
inline constexpr std::uint64_t default_bytes_per_triangle = 128;

// ---------------------------------------------------------------------------------------------------------------
namespace detail {

template <class R, class V>
concept random_access_of = std::ranges::random_access_range<const R> && std::ranges::sized_range<const R> &&
                           std::convertible_to<std::ranges::range_reference_t<const R>, V>;

// Member detection for meshes: `id` (integral, optional), `surfaces` (random-access range of surface_desc),
// optional `buffers` (random-access range of uint64), `deformable` (bool), `triangle_estimate`, `byte_estimate`,
// `name` (convertible to std::string_view).
template <class M>
concept detected_mesh = requires(const M& m) {
    requires random_access_of<decltype(m.surfaces), surface_desc>;
};
template <class M>
concept detected_mesh_id = requires(const M& m) {
    requires std::integral<std::remove_cvref_t<decltype(m.id)>>;
};
template <class M>
concept detected_mesh_buffers = requires(const M& m) {
    requires random_access_of<decltype(m.buffers), std::uint64_t>;
};

} // namespace detail

// mesh_traits<Mesh>: what rtas needs of a mesh. Required:
//   static std::size_t  surface_count(const Mesh&);
//   static surface_desc surface(const Mesh&, std::size_t i);            // i < surface_count
// Optional (rtas::mesh_access supplies the default):
//   static std::uint64_t key(const Mesh&);       // stable identity; the user guarantees uniqueness. Copies with
//                                                // the same key share one BLAS. Without it, meshes are identified by
//                                                // shared_ptr (address + owner), see blas_cache.
//   static std::size_t   buffer_count(const Mesh&);  static std::uint64_t buffer(const Mesh&, std::size_t i);
//                                                // buffer handles (VkBuffer cast to uint64) for remove_by_buffer; 0
//   static std::uint64_t triangle_estimate(const Mesh&); // default: sum of surface triangle counts
//   static std::uint64_t byte_estimate(const Mesh&);     // default: triangles * default_bytes_per_triangle
//   static bool          deformable(const Mesh&);        // default false
//   static rtas::result<void> validate(const Mesh&);     // engine-specific checks (e.g. index ranges); default ok
//   static std::string_view name(const Mesh&);   // debug name of its BLAS ("rtas blas <name>"); default: none,
//                                                // the BLAS is named by its key. Copied at capture
//   static rtas::aabb    bounds(const Mesh&);        // object-space box of all surfaces, for the retained path's
//                                                // refit-quality rule; default empty (instances count as points,
//                                                // so any motion counts as growth: give it); a NaN or infinite
//                                                // bound (an unbounded mesh) counts as empty
// Must be stateless and thread-safe for const meshes. The primary template detects members (detail::detected_mesh);
// a user specialisation replaces detection entirely.
template <class Mesh>
struct mesh_traits {};

template <class Mesh>
    requires detail::detected_mesh<Mesh>
struct mesh_traits<Mesh> {
    static std::size_t surface_count(const Mesh& m) noexcept { return std::ranges::size(m.surfaces); }
    static surface_desc surface(const Mesh& m, std::size_t i) noexcept {
        return static_cast<surface_desc>(std::ranges::begin(m.surfaces)[static_cast<std::ptrdiff_t>(i)]);
    }
    static std::uint64_t key(const Mesh& m) noexcept
        requires detail::detected_mesh_id<Mesh>
    {
        return static_cast<std::uint64_t>(m.id);
    }
    static std::size_t buffer_count(const Mesh& m) noexcept
        requires detail::detected_mesh_buffers<Mesh>
    {
        return std::ranges::size(m.buffers);
    }
    static std::uint64_t buffer(const Mesh& m, std::size_t i) noexcept
        requires detail::detected_mesh_buffers<Mesh>
    {
        return static_cast<std::uint64_t>(std::ranges::begin(m.buffers)[static_cast<std::ptrdiff_t>(i)]);
    }
    static bool deformable(const Mesh& m) noexcept
        requires requires { requires std::convertible_to<decltype(m.deformable), bool>; }
    {
        return static_cast<bool>(m.deformable);
    }
    static std::uint64_t triangle_estimate(const Mesh& m) noexcept
        requires requires { requires std::integral<std::remove_cvref_t<decltype(m.triangle_estimate)>>; }
    {
        return static_cast<std::uint64_t>(m.triangle_estimate);
    }
    static std::uint64_t byte_estimate(const Mesh& m) noexcept
        requires requires { requires std::integral<std::remove_cvref_t<decltype(m.byte_estimate)>>; }
    {
        return static_cast<std::uint64_t>(m.byte_estimate);
    }
    static std::string_view name(const Mesh& m) noexcept
        requires requires { requires std::convertible_to<const decltype(m.name)&, std::string_view>; }
    {
        return std::string_view(m.name);
    }
    static aabb bounds(const Mesh& m) noexcept
        requires requires { requires std::convertible_to<const decltype(m.bounds)&, aabb>; }
    {
        return static_cast<aabb>(m.bounds);
    }
};

// A type with usable mesh_traits: surfaces can be enumerated.
template <class M>
concept mesh_type = requires(const M& m, std::size_t i) {
    { mesh_traits<M>::surface_count(m) } -> std::convertible_to<std::size_t>;
    { mesh_traits<M>::surface(m, i) } -> std::convertible_to<surface_desc>;
};

// A mesh with a stable key: can be passed by reference or raw pointer; copies with the same key share a BLAS.
template <class M>
concept keyed_mesh_type = mesh_type<M> && requires(const M& m) {
    { mesh_traits<M>::key(m) } -> std::convertible_to<std::uint64_t>;
};

// mesh_access<Mesh>: mesh_traits with every optional member defaulted. What rtas itself calls.
template <class Mesh>
struct mesh_access {
    static_assert(mesh_type<Mesh>, "rtas::mesh_type<Mesh> not satisfied: specialise rtas::mesh_traits<Mesh> "
                                   "(surface_count, surface) or give Mesh a `surfaces` range of rtas::surface_desc");
    using traits = mesh_traits<Mesh>;

    static constexpr bool keyed = keyed_mesh_type<Mesh>;

    static std::size_t surface_count(const Mesh& m) { return static_cast<std::size_t>(traits::surface_count(m)); }
    static surface_desc surface(const Mesh& m, std::size_t i) { return traits::surface(m, i); }
    static std::uint64_t key(const Mesh& m)
        requires keyed
    {
        return static_cast<std::uint64_t>(traits::key(m));
    }
    static std::size_t buffer_count(const Mesh& m) {
        if constexpr (requires { traits::buffer_count(m); }) return static_cast<std::size_t>(traits::buffer_count(m));
        else return 0;
    }
    static std::uint64_t buffer(const Mesh& m, std::size_t i) {
        if constexpr (requires { traits::buffer(m, i); }) return static_cast<std::uint64_t>(traits::buffer(m, i));
        else return (void)m, (void)i, 0;
    }
    static std::uint64_t triangle_estimate(const Mesh& m) {
        if constexpr (requires { traits::triangle_estimate(m); }) {
            return static_cast<std::uint64_t>(traits::triangle_estimate(m));
        } else {
            std::uint64_t t = 0;
            const std::size_t n = surface_count(m);
            for (std::size_t i = 0; i < n; ++i) t += surface(m, i).triangle_count;
            return t;
        }
    }
    static std::uint64_t byte_estimate(const Mesh& m) {
        if constexpr (requires { traits::byte_estimate(m); }) return static_cast<std::uint64_t>(traits::byte_estimate(m));
        else return triangle_estimate(m) * default_bytes_per_triangle;
    }
    static bool deformable(const Mesh& m) {
        if constexpr (requires { traits::deformable(m); }) return static_cast<bool>(traits::deformable(m));
        else return (void)m, false;
    }
    static result<void> validate(const Mesh& m) {
        if constexpr (requires { { traits::validate(m) } -> std::same_as<result<void>>; }) return traits::validate(m);
        else return (void)m, result<void>{};
    }
    static std::string_view name(const Mesh& m) {
        if constexpr (requires { { traits::name(m) } -> std::convertible_to<std::string_view>; })
            return std::string_view(traits::name(m));
        else return (void)m, std::string_view{};
    }
    static aabb bounds(const Mesh& m) {
        if constexpr (requires { { traits::bounds(m) } -> std::convertible_to<aabb>; }) return static_cast<aabb>(traits::bounds(m));
        else return (void)m, aabb{};
    }
};

} // namespace rtas

#endif // RTAS_MESH_TRAITS_HPP
