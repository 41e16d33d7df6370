#ifndef RTAS_TRAITS_HPP
#define RTAS_TRAITS_HPP

// How rtas sees the engine's own types, without converting them.
//
//   mesh_traits<Mesh>         geometry of one mesh: key, surfaces, buffers, estimates, deformable flag
//   draw_traits<DrawContext>  the per-frame draw list: objects, and per object its mesh, transform and fields
//   transform_adapter<T>      T -> row-major 3x4 (float arrays here; glm::mat4 in rtas/glm.hpp)
//
// Each is detected from members where the type has them (see the detected_* comments), or specialised by the
// engine. The concepts rtas::mesh_type, rtas::keyed_mesh_type and rtas::draw_context_type are checked with a
// static_assert at every API boundary, so a wrong type fails with one line that names the concept.
// Nothing here calls Vulkan; <vulkan/vulkan_core.h> is included for plain types only.

#include <array>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <ranges>
#include <string_view>
#include <type_traits>
#include <utility>

#include <vulkan/vulkan_core.h>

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
// Surfaces with triangle_count 0 are skipped by the builder.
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

// A BLAS answer as the TLAS packer needs it: ready (built, may be instanced) and its device address.
struct blas_ref {
    bool ready = false;
    std::uint64_t address = 0;
};

// Row-major 3x4 transform (object to world), same layout as VkTransformMatrixKHR: m[row][col], the translation
// in column 3.
struct transform3x4 {
    float m[3][4];
};
static_assert(sizeof(transform3x4) == sizeof(VkTransformMatrixKHR), "transform3x4 must match VkTransformMatrixKHR");

inline constexpr transform3x4 identity_transform{{{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}}};

// Bytes per triangle assumed by the default byte estimate when a mesh gives none (an over-estimate, so budgets
// err on the safe side; docs/PERFORMANCE.md gives the measured figure).
inline constexpr std::uint64_t default_bytes_per_triangle = 128;

// Default per-instance fields: visible to every ray mask, no face culling.
inline constexpr std::uint32_t default_instance_mask = 0xFF;
inline constexpr std::uint32_t default_instance_flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;

// ---------------------------------------------------------------------------------------------------------------
// transform_adapter<T>: static transform3x4 convert(const T&). Provided for transform3x4, VkTransformMatrixKHR,
// float[3][4] and float[12] / std::array<float, 12> (row-major, 3 rows of 4). rtas/glm.hpp adds glm::mat4.
template <class T, class Enable>
struct transform_adapter {};

template <>
struct transform_adapter<transform3x4> {
    static transform3x4 convert(const transform3x4& t) noexcept { return t; }
};
template <>
struct transform_adapter<VkTransformMatrixKHR> {
    static transform3x4 convert(const VkTransformMatrixKHR& t) noexcept {
        transform3x4 r;
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 4; ++j) r.m[i][j] = t.matrix[i][j];
        return r;
    }
};
template <>
struct transform_adapter<float[3][4]> {
    static transform3x4 convert(const float (&t)[3][4]) noexcept {
        transform3x4 r;
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 4; ++j) r.m[i][j] = t[i][j];
        return r;
    }
};
template <>
struct transform_adapter<float[12]> {
    static transform3x4 convert(const float (&t)[12]) noexcept {
        transform3x4 r;
        for (int i = 0; i < 12; ++i) r.m[i / 4][i % 4] = t[i];
        return r;
    }
};
template <>
struct transform_adapter<std::array<float, 12>> {
    static transform3x4 convert(const std::array<float, 12>& t) noexcept {
        transform3x4 r;
        for (std::size_t i = 0; i < 12; ++i) r.m[i / 4][i % 4] = t[i];
        return r;
    }
};

// A type rtas can turn into a transform3x4.
template <class T>
concept transform_source = requires(const std::remove_cvref_t<T>& t) {
    { transform_adapter<std::remove_cvref_t<T>>::convert(t) } -> std::same_as<transform3x4>;
};

template <transform_source T>
transform3x4 to_transform(const T& t) noexcept(noexcept(transform_adapter<std::remove_cvref_t<T>>::convert(t))) {
    return transform_adapter<std::remove_cvref_t<T>>::convert(t);
}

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
};

// ---------------------------------------------------------------------------------------------------------------
namespace detail {

// The mesh type behind what a draw object or a caller hands over: Mesh, Mesh*, shared_ptr<Mesh>, weak_ptr no.
template <class T>
struct mesh_of {
    using type = std::remove_cvref_t<T>;
};
template <class T>
struct mesh_of<T*> {
    using type = std::remove_cv_t<T>;
};
template <class T>
struct mesh_of<std::shared_ptr<T>> {
    using type = std::remove_cv_t<T>;
};

// Member detection for draw contexts: `objects` (a sized or forward range); per object `mesh` (Mesh, Mesh*, shared_ptr<Mesh>)
// and `transform` (any transform_source); optional `mask`, `flags`, `custom_index`, `sbt_offset` (integral).
template <class D>
concept detected_draw_context = requires(const D& d) {
    requires std::ranges::input_range<decltype((d.objects))>;
    requires std::ranges::sized_range<decltype((d.objects))> || std::ranges::forward_range<decltype((d.objects))>;
    requires requires(const std::ranges::range_value_t<decltype((d.objects))>& o) {
        o.mesh;
        requires transform_source<decltype(o.transform)>;
    };
};

} // namespace detail

template <class T>
using mesh_of_t = typename detail::mesh_of<std::remove_cvref_t<T>>::type;

// draw_traits<DrawContext>: the per-frame draw list. Required:
//   static <range> objects(const DrawContext&);   // range of render objects, sized (its size is the count) or
//                                                 // forward (counted first, e.g. a std::views::filter); called
//                                                 // once per pass, so it may return a view by value
//   static <M>     mesh(const object&);           // const Mesh&, const Mesh* or std::shared_ptr<Mesh>
//   static <T>     transform(const object&);      // any transform_source (row-major 3x4 floats, glm::mat4, ...)
// Optional (draw_access supplies the default): mask (0xFF), flags (TRIANGLE_FACING_CULL_DISABLE), custom_index
// (0), sbt_offset (0), each returning an unsigned integer; out-of-range values are rejected by the packer.
// Must be stateless; called from the packing thread only. The primary template detects members
// (detail::detected_draw_context); a user specialisation replaces detection entirely.
template <class DrawContext>
struct draw_traits {};

// The optional per-object members of draw_traits and their defaults: detected from members of the render object
// (integral) by the primary template, defaulted by draw_access. One list, so detection and defaults never diverge.
#define RTAS_DETAIL_OPTIONAL_DRAW_FIELDS(X)                                                                       \
    X(mask, default_instance_mask)                                                                                \
    X(flags, default_instance_flags)                                                                              \
    X(custom_index, 0)                                                                                            \
    X(sbt_offset, 0)

template <class DrawContext>
    requires detail::detected_draw_context<DrawContext>
struct draw_traits<DrawContext> {
    static decltype(auto) objects(const DrawContext& d) noexcept { return (d.objects); }
    template <class O>
    static decltype(auto) mesh(const O& o) noexcept {
        return (o.mesh);
    }
    template <class O>
    static decltype(auto) transform(const O& o) noexcept {
        return (o.transform);
    }
#define RTAS_DETAIL_DETECT_DRAW_FIELD(field, fallback)                                                          \
    template <class O>                                                                                            \
    static std::uint64_t field(const O& o) noexcept                                                               \
        requires requires { requires std::integral<std::remove_cvref_t<decltype(o.field)>>; }                     \
    {                                                                                                             \
        return static_cast<std::uint64_t>(o.field);                                                               \
    }
    RTAS_DETAIL_OPTIONAL_DRAW_FIELDS(RTAS_DETAIL_DETECT_DRAW_FIELD)
#undef RTAS_DETAIL_DETECT_DRAW_FIELD
};

// The render-object type of a draw context.
template <class D>
using draw_object_t = std::ranges::range_value_t<decltype(draw_traits<D>::objects(std::declval<const D&>()))>;

// A type with usable draw_traits: objects iterate and can be counted before packing (a sized range, or a forward
// range that is counted by a first pass; a single-pass range is not enough), each names a mesh_type and a transform.
template <class D>
concept draw_context_type = requires(const D& d) {
    requires std::ranges::input_range<decltype(draw_traits<D>::objects(d))>;
    requires std::ranges::sized_range<decltype(draw_traits<D>::objects(d))> ||
                 std::ranges::forward_range<decltype(draw_traits<D>::objects(d))>;
    requires requires(const draw_object_t<D>& o) {
        requires mesh_type<mesh_of_t<decltype(draw_traits<D>::mesh(o))>>;
        requires transform_source<decltype(draw_traits<D>::transform(o))>;
    };
};

// draw_access<D>: draw_traits with every optional member defaulted. What rtas itself calls.
template <class D>
struct draw_access {
    static_assert(draw_context_type<D>, "rtas::draw_context_type<D> not satisfied: specialise rtas::draw_traits<D> "
                                        "(objects, mesh, transform) or give D an `objects` range (sized or forward, "
                                        "not single-pass) whose elements have `mesh` and `transform`");
    using traits = draw_traits<D>;
    using object = draw_object_t<D>;
    using mesh = mesh_of_t<decltype(traits::mesh(std::declval<const object&>()))>;

    static decltype(auto) objects(const D& d) { return traits::objects(d); }
    // How many render objects d holds: ranges::size for a sized range, else one counting pass (O(objects)).
    static std::size_t object_count(const D& d) {
        decltype(auto) r = traits::objects(d);
        if constexpr (std::ranges::sized_range<decltype(r)>) return static_cast<std::size_t>(std::ranges::size(r));
        else return static_cast<std::size_t>(std::ranges::distance(r));
    }
    static decltype(auto) mesh_of(const object& o) { return traits::mesh(o); }
    static transform3x4 transform(const object& o) { return to_transform(traits::transform(o)); }
    // mask, flags, custom_index, sbt_offset: the trait when the type has it, else the default.
#define RTAS_DETAIL_ACCESS_DRAW_FIELD(field, fallback)                                                          \
    static std::uint64_t field(const object& o) {                                                                 \
        if constexpr (requires { traits::field(o); }) return static_cast<std::uint64_t>(traits::field(o));         \
        else return (void)o, std::uint64_t{fallback};                                                             \
    }
    RTAS_DETAIL_OPTIONAL_DRAW_FIELDS(RTAS_DETAIL_ACCESS_DRAW_FIELD)
#undef RTAS_DETAIL_ACCESS_DRAW_FIELD
};

} // namespace rtas

#endif // RTAS_TRAITS_HPP
