#ifndef RTAS_DRAW_TRAITS_HPP
#define RTAS_DRAW_TRAITS_HPP

// How rtas reads the engine's per-frame draw list: draw_traits<DrawContext> (objects, and per object its mesh,
// transform and optional mask, flags, custom index and SBT offset), detected from members where the type has them
// or specialised by the engine; draw_access<D> supplies the optional members' defaults. The concept
// rtas::draw_context_type is checked with a static_assert where a draw context enters (the TLAS packer), so a wrong
// type fails with one line that names it. blas_ref is what the packer's mesh lookup answers.

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <iterator>
#include <memory>
#include <ranges>
#include <type_traits>

#include "rtas/fwd.hpp"
#include "rtas/mesh_traits.hpp"
#include "rtas/transform.hpp" // and <vulkan/vulkan_core.h>, for the default instance flags

namespace rtas {

// Default per-instance fields: visible to every ray mask, no face culling.
inline constexpr std::uint32_t default_instance_mask = 0xFF;
inline constexpr std::uint32_t default_instance_flags = VK_GEOMETRY_INSTANCE_TRIANGLE_FACING_CULL_DISABLE_BIT_KHR;

// A BLAS answer as the TLAS packer needs it: ready (built, may be instanced) and its device address.
struct blas_ref {
    bool ready = false;
    std::uint64_t address = 0;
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

// Member detection for draw contexts: `objects` (a sized or forward range); per object `mesh` (Mesh, Mesh*,
// shared_ptr<Mesh>) and `transform` (present; draw_context_type checks it is a transform_source); optional `mask`,
// `flags`, `custom_index`, `sbt_offset` (integral).
template <class D>
concept detected_draw_context = requires(const D& d) {
    requires std::ranges::input_range<decltype((d.objects))>;
    requires std::ranges::sized_range<decltype((d.objects))> || std::ranges::forward_range<decltype((d.objects))>;
    requires requires(const std::ranges::range_value_t<decltype((d.objects))>& o) {
        o.mesh;
        o.transform; // its type is checked by draw_context_type, so that the error names transform_source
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

namespace detail {
// draw_access's types: only formed for a draw context (else placeholders, so that the one static_assert below is
// the only error).
struct not_a_draw_object {};
template <class D, bool Ok>
struct draw_types {
    using object = not_a_draw_object;
    using mesh = not_a_draw_object;
};
template <class D>
struct draw_types<D, true> {
    using object = draw_object_t<D>;
    using mesh = mesh_of_t<decltype(draw_traits<D>::mesh(std::declval<const object&>()))>;
};
} // namespace detail

// draw_access<D>: draw_traits with every optional member defaulted. What rtas itself calls.
template <class D>
struct draw_access {
    // The three parts of draw_context_type, so that the one error names the part that failed.
    static constexpr bool objects_ok = requires(const D& d) {
        requires std::ranges::input_range<decltype(draw_traits<D>::objects(d))>;
        requires std::ranges::sized_range<decltype(draw_traits<D>::objects(d))> ||
                     std::ranges::forward_range<decltype(draw_traits<D>::objects(d))>;
    };
    static constexpr bool mesh_ok = requires(const draw_object_t<D>& o) {
        requires mesh_type<mesh_of_t<decltype(draw_traits<D>::mesh(o))>>;
    };
    static_assert(objects_ok, "rtas::draw_context_type<D> not satisfied: specialise rtas::draw_traits<D> "
                              "(objects, mesh, transform) or give D an `objects` range (sized or forward, "
                              "not single-pass) whose elements have `mesh` and `transform`");
    static_assert(!objects_ok || mesh_ok,
                  "rtas::draw_context_type<D> not satisfied: the render object's mesh (draw_traits<D>::mesh, or its "
                  "`mesh` member) is not an rtas::mesh_type: specialise rtas::mesh_traits for it "
                  "(surface_count, surface; key optional) or give it a `surfaces` range of rtas::surface_desc");
    static_assert(!objects_ok || !mesh_ok || draw_context_type<D>,
                  "rtas::draw_context_type<D> not satisfied: the render object's transform (draw_traits<D>::transform, "
                  "or its `transform` member) is not an rtas::transform_source: rtas::transform3x4, float[12] "
                  "row-major 3x4, or glm::mat4 with #include <rtas/glm.hpp> (or specialise rtas::transform_adapter)");
    using traits = draw_traits<D>;
    using object = typename detail::draw_types<D, draw_context_type<D>>::object;
    using mesh = typename detail::draw_types<D, draw_context_type<D>>::mesh;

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

#endif // RTAS_DRAW_TRAITS_HPP
