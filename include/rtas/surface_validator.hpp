#ifndef RTAS_SURFACE_VALIDATOR_HPP
#define RTAS_SURFACE_VALIDATOR_HPP

// The one set of rules a surface_desc must meet to be built into a BLAS, shared by the cache (checked at request
// time, so bad geometry never reaches the build queue) and the builder (checked again before recording). The
// device's limits come in as surface_limits (rtas::vk::query_surface_limits reads them); the errors name the mesh or
// input they were given. Makes no Vulkan calls; Vulkan types only.

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include <vulkan/vulkan_core.h>

#include "rtas/result.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// A vertex format rtas knows how to check: its smallest component in bytes (vertex address and stride must be
// multiples of it, VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03711 and VUID-VkAccelerationStructureGeometry
// TrianglesDataKHR-vertexStride-03735) and whether every implementation must support it for acceleration-structure
// vertex buffers (the spec's mandatory format table for VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR;
// any other format must be queried with vkGetPhysicalDeviceFormatProperties).
struct vertex_format_info {
    VkFormat format = VK_FORMAT_UNDEFINED;
    std::uint32_t component_size = 0;
    bool mandatory = false;
};

// Every format surface_limits::vertex_format_mask can name, bit i for entry i. The first six are the mandatory ones.
inline constexpr std::array<vertex_format_info, 16> vertex_formats{{
    {VK_FORMAT_R32G32_SFLOAT, 4, true},
    {VK_FORMAT_R32G32B32_SFLOAT, 4, true},
    {VK_FORMAT_R16G16_SFLOAT, 2, true},
    {VK_FORMAT_R16G16B16A16_SFLOAT, 2, true},
    {VK_FORMAT_R16G16_SNORM, 2, true},
    {VK_FORMAT_R16G16B16A16_SNORM, 2, true},
    {VK_FORMAT_R32G32B32A32_SFLOAT, 4, false},
    {VK_FORMAT_R16G16B16_SFLOAT, 2, false},
    {VK_FORMAT_R16G16B16_SNORM, 2, false},
    {VK_FORMAT_R16G16_UNORM, 2, false},
    {VK_FORMAT_R16G16B16A16_UNORM, 2, false},
    {VK_FORMAT_R8G8_SNORM, 1, false},
    {VK_FORMAT_R8G8B8A8_SNORM, 1, false},
    {VK_FORMAT_R8G8_UNORM, 1, false},
    {VK_FORMAT_R8G8B8A8_UNORM, 1, false},
    {VK_FORMAT_A2B10G10R10_UNORM_PACK32, 4, false},
}};

// Index of f in vertex_formats, or vertex_formats.size() for a format rtas does not know.
constexpr std::size_t vertex_format_index(VkFormat f) noexcept {
    for (std::size_t i = 0; i < vertex_formats.size(); ++i)
        if (vertex_formats[i].format == f) return i;
    return vertex_formats.size();
}

// The bits of the mandatory formats: what any device supports.
constexpr std::uint32_t mandatory_vertex_formats() noexcept {
    std::uint32_t m = 0;
    for (std::size_t i = 0; i < vertex_formats.size(); ++i)
        if (vertex_formats[i].mandatory) m |= 1u << i;
    return m;
}

namespace detail {
constexpr bool component_sizes_are_powers_of_two() noexcept {
    for (const vertex_format_info& f : vertex_formats)
        if (f.component_size == 0 || (f.component_size & (f.component_size - 1)) != 0) return false;
    return true;
}
} // namespace detail
static_assert(detail::component_sizes_are_powers_of_two(),
              "rtas::vertex_formats: surface_validator tests alignment with a mask; a component size must be a power of two");
static_assert(index_size(index_type::u16) == 2 && index_size(index_type::u32) == 4,
              "rtas::index_size: surface_validator tests index alignment with a mask; index sizes must be powers of two");

// What a device allows in one BLAS. Plain value; the default (no device known) checks formats against the mandatory
// list and leaves the counts unchecked. Each count of 0 means unchecked.
struct surface_limits {
    std::uint64_t max_geometry_count = 0;  // geometries (surfaces, empty ones too) per BLAS: maxGeometryCount
    std::uint64_t max_primitive_count = 0; // triangles over all geometries of one BLAS: maxPrimitiveCount
    std::uint32_t vertex_format_mask = mandatory_vertex_formats(); // bit i: rtas::vertex_formats[i] is supported

    // Whether f may be used as a vertex format on this device.
    constexpr bool supports(VkFormat f) const noexcept {
        const std::size_t i = vertex_format_index(f);
        return i < vertex_formats.size() && ((vertex_format_mask >> i) & 1u) != 0;
    }
};

// Running totals of one BLAS's surfaces, for the per-BLAS limits.
struct surface_totals {
    std::uint64_t triangles = 0;
    std::uint64_t geometries = 0; // surfaces, empty ones too: each is a geometry
};

// The rule a surface or a BLAS breaks, as surface_validator::find answers it (nothing formatted yet); `none`: it
// passes. surface_validator::check's comments say the order and the errc of each.
enum class surface_rule : std::uint8_t {
    none,
    index_type,               // not none, u16 or u32
    vertex_format,            // not an acceleration-structure vertex format rtas knows
    vertex_format_unsupported,// the device lacks the format's AS vertex buffer feature
    vertex_address_null,
    vertex_address_alignment, // not a multiple of the format's component size
    vertex_stride_zero,
    vertex_stride_alignment,  // not a multiple of the format's component size
    vertex_stride_range,      // above 2^32-1
    max_vertex,               // non-indexed: max_vertex < 3 * triangle_count - 1
    index_address_null,
    index_address_alignment,  // not a multiple of the index size
    no_surfaces,              // per BLAS from here on
    no_triangles,
    geometry_count,           // above maxGeometryCount
    primitive_count,          // above maxPrimitiveCount
};

// Where a BLAS's surfaces first broke a rule: the rule and, for the per-surface rules, the surface's index.
struct surface_fault {
    surface_rule rule = surface_rule::none;
    std::size_t surface = 0;

    explicit constexpr operator bool() const noexcept { return rule != surface_rule::none; }
};

// The validator. Stateless apart from its limits; cheap to copy. Every error message starts with the `what` it was
// given ("mesh 800", "blas input 3"), then the surface index and the offending value. The rules are written once,
// in find(), as compares that format nothing and allocate nothing; check() and explain() turn what find() answers
// into the error, so a caller on a hot path (the builder) checks with find() and names the input only on failure.
class surface_validator {
public:
    explicit constexpr surface_validator(const surface_limits& limits = {}) noexcept : limits_(limits) {}

    constexpr const surface_limits& limits() const noexcept { return limits_; }

    // The rule surface `d` breaks, in this order: the index type is one of the enum's values (a corrupt asset fails
    // here, before anything reads it); a surface without triangles passes (the builder makes it a geometry without
    // primitives); the vertex format is known and supported by the device; vertex_address is not 0 and a multiple
    // of the format's component size; vertex_stride is not 0, a multiple of the component size and at most 2^32-1
    // (VUID-03819); an indexed surface has a non-zero index_address aligned to the index size; a non-indexed one
    // has max_vertex >= 3 * triangle_count - 1.
    constexpr surface_rule find(const surface_desc& d) const noexcept {
        if (d.index != index_type::none && d.index != index_type::u16 && d.index != index_type::u32)
            return surface_rule::index_type;
        if (d.triangle_count == 0) return surface_rule::none;
        const std::size_t fi = vertex_format_index(d.vertex_format);
        if (fi == vertex_formats.size()) return surface_rule::vertex_format;
        if (((limits_.vertex_format_mask >> fi) & 1u) == 0) return surface_rule::vertex_format_unsupported;
        // Component and index sizes are powers of two (static_asserts below): a mask, not a division.
        const std::uint64_t comp_mask = vertex_formats[fi].component_size - 1u;
        if (d.vertex_address == 0) return surface_rule::vertex_address_null;
        if ((d.vertex_address & comp_mask) != 0) return surface_rule::vertex_address_alignment;
        if (d.vertex_stride == 0) return surface_rule::vertex_stride_zero;
        if ((d.vertex_stride & comp_mask) != 0) return surface_rule::vertex_stride_alignment;
        if (d.vertex_stride > 0xFFFFFFFFull) return surface_rule::vertex_stride_range;
        if (d.index == index_type::none) {
            if (std::uint64_t{d.triangle_count} * 3u - 1u > d.max_vertex) return surface_rule::max_vertex;
        } else {
            if (d.index_address == 0) return surface_rule::index_address_null;
            if ((d.index_address & (index_size(d.index) - 1u)) != 0) return surface_rule::index_address_alignment;
        }
        return surface_rule::none;
    }

    // The per-BLAS rule the totals break once every surface passed: some triangles, at most max_geometry_count
    // geometries and max_primitive_count triangles.
    constexpr surface_rule find(const surface_totals& t) const noexcept {
        if (t.triangles == 0) return surface_rule::no_triangles;
        if (limits_.max_geometry_count != 0 && t.geometries > limits_.max_geometry_count) return surface_rule::geometry_count;
        if (limits_.max_primitive_count != 0 && t.triangles > limits_.max_primitive_count)
            return surface_rule::primitive_count;
        return surface_rule::none;
    }

    // The first rule a whole BLAS breaks: an empty span, then each surface in order, then the totals.
    constexpr surface_fault find(std::span<const surface_desc> surfaces) const noexcept {
        if (surfaces.empty()) return {surface_rule::no_surfaces, 0};
        surface_totals t;
        for (std::size_t s = 0; s < surfaces.size(); ++s) {
            const surface_desc& d = surfaces[s];
            if (const surface_rule r = find(d); r != surface_rule::none) return {r, s};
            t.triangles += d.triangle_count;
            ++t.geometries; // every surface is a geometry, an empty one too (geometry index = surface index)
        }
        return {find(t), 0};
    }

    // Checks surface `index` of a BLAS (find() above) and adds it to `totals`. Errors: errc::invalid_argument, except
    // an unsupported vertex format (errc::unsupported) and too small a max_vertex (errc::out_of_range).
    result<void> check(const surface_desc& d, std::size_t index, std::string_view what, surface_totals& totals) const {
        if (const surface_rule r = find(d); r != surface_rule::none) return explain(r, d, index, what);
        totals.triangles += d.triangle_count;
        ++totals.geometries;
        return {};
    }

    // The per-BLAS checks once every surface passed (find(totals)): no triangles is errc::invalid_argument, a count
    // over the device's limit errc::capacity_exceeded.
    result<void> check_totals(const surface_totals& t, std::string_view what) const {
        if (const surface_rule r = find(t); r != surface_rule::none) return explain(r, t, what);
        return {};
    }

    // Every check above for a whole BLAS; an empty span is errc::invalid_argument ("no surfaces").
    result<void> check(std::span<const surface_desc> surfaces, std::string_view what) const {
        if (const surface_fault f = find(surfaces)) return explain(f, surfaces, what);
        return {};
    }

    // The error check(surfaces, what) returns for the fault find(surfaces) answered (f must not be none).
    rtas::error explain(const surface_fault& f, std::span<const surface_desc> surfaces, std::string_view what) const {
        RTAS_ASSERT(f.rule != surface_rule::none, "surface_validator::explain: nothing to explain");
        if (f.rule == surface_rule::no_surfaces) return make_error(errc::invalid_argument, std::string(what) + ": no surfaces");
        if (f.rule >= surface_rule::no_triangles) {
            surface_totals t;
            for (const surface_desc& d : surfaces) {
                t.triangles += d.triangle_count;
                ++t.geometries;
            }
            return explain(f.rule, t, what);
        }
        return explain(f.rule, surfaces[f.surface], f.surface, what);
    }

private:
    // The message of a per-surface rule: "<what>, surface <index>: <problem>".
    rtas::error explain(surface_rule r, const surface_desc& d, std::size_t index, std::string_view what) const {
        auto fail = [&](errc c, const std::string& problem) {
            std::string m(what);
            m += ", surface " + std::to_string(index) + ": " + problem;
            return make_error(c, std::move(m));
        };
        const std::size_t fi = vertex_format_index(d.vertex_format);
        const std::string comp = fi < vertex_formats.size() ? std::to_string(vertex_formats[fi].component_size) : "?";
        switch (r) {
        case surface_rule::index_type:
            return fail(errc::invalid_argument,
                        "index type " + std::to_string(static_cast<unsigned>(d.index)) + " is not none, u16 or u32");
        case surface_rule::vertex_format:
            return fail(errc::invalid_argument, "vertex_format " + std::to_string(static_cast<int>(d.vertex_format)) +
                                                    " is not an acceleration-structure vertex format");
        case surface_rule::vertex_format_unsupported:
            return fail(errc::unsupported, "vertex_format " + std::to_string(static_cast<int>(d.vertex_format)) +
                                               " lacks VK_FORMAT_FEATURE_ACCELERATION_STRUCTURE_VERTEX_BUFFER_BIT_KHR "
                                               "on this device");
        case surface_rule::vertex_address_null:
            return fail(errc::invalid_argument, "vertex_address is 0 (a null vertex address)");
        case surface_rule::vertex_address_alignment:
            return fail(errc::invalid_argument, "vertex_address " + std::to_string(d.vertex_address) +
                                                    " is not a multiple of the component size " + comp);
        case surface_rule::vertex_stride_zero: return fail(errc::invalid_argument, "vertex_stride is 0");
        case surface_rule::vertex_stride_alignment:
            return fail(errc::invalid_argument, "vertex_stride " + std::to_string(d.vertex_stride) +
                                                    " is not a multiple of the component size " + comp);
        case surface_rule::vertex_stride_range:
            return fail(errc::invalid_argument, "vertex_stride " + std::to_string(d.vertex_stride) + " exceeds 2^32-1");
        case surface_rule::max_vertex: {
            const std::uint64_t needed = std::uint64_t{d.triangle_count} * 3u - 1u;
            return fail(errc::out_of_range, "non-indexed with " + std::to_string(d.triangle_count) +
                                                " triangles needs max_vertex >= " + std::to_string(needed) + ", got " +
                                                std::to_string(d.max_vertex));
        }
        case surface_rule::index_address_null: return fail(errc::invalid_argument, "index_address is 0");
        case surface_rule::index_address_alignment:
            return fail(errc::invalid_argument, "index_address " + std::to_string(d.index_address) +
                                                    " is not a multiple of the index size " +
                                                    std::to_string(index_size(d.index)));
        default: break;
        }
        RTAS_ASSERT(false, "surface_validator::explain: not a per-surface rule");
        return make_error(errc::invalid_argument, std::string(what) + ", surface " + std::to_string(index));
    }

    // The message of a per-BLAS rule: "<what>: <problem>".
    rtas::error explain(surface_rule r, const surface_totals& t, std::string_view what) const {
        switch (r) {
        case surface_rule::no_triangles:
            return make_error(errc::invalid_argument, std::string(what) + ": no triangles in any surface");
        case surface_rule::geometry_count:
            return make_error(errc::capacity_exceeded, std::string(what) + ": " + std::to_string(t.geometries) +
                                                           " geometries exceed maxGeometryCount " +
                                                           std::to_string(limits_.max_geometry_count));
        case surface_rule::primitive_count:
            return make_error(errc::capacity_exceeded, std::string(what) + ": " + std::to_string(t.triangles) +
                                                           " triangles exceed maxPrimitiveCount " +
                                                           std::to_string(limits_.max_primitive_count));
        default: break;
        }
        RTAS_ASSERT(false, "surface_validator::explain: not a per-BLAS rule");
        return make_error(errc::invalid_argument, std::string(what));
    }

    surface_limits limits_;
};

} // namespace rtas

#endif // RTAS_SURFACE_VALIDATOR_HPP
