#ifndef RTAS_TRANSFORM_HPP
#define RTAS_TRANSFORM_HPP

// How rtas reads the engine's transforms: transform3x4, the row-major 3x4 object-to-world matrix every instance
// record holds (VkTransformMatrixKHR's layout), and transform_adapter<T>, which turns the engine's type into one
// (float arrays and VkTransformMatrixKHR here; glm::mat4 in rtas/glm.hpp; any other type by specialisation),
// checked by the concept rtas::transform_source. Nothing here calls Vulkan; <vulkan/vulkan_core.h> is included for
// plain types only.

#include <array>
#include <concepts>
#include <cstring>
#include <type_traits>

#include <vulkan/vulkan_core.h>

#include "rtas/fwd.hpp"

namespace rtas {

// Row-major 3x4 transform (object to world), same layout as VkTransformMatrixKHR: m[row][col], the translation
// in column 3.
struct transform3x4 {
    float m[3][4];
};
static_assert(sizeof(transform3x4) == sizeof(VkTransformMatrixKHR), "transform3x4 must match VkTransformMatrixKHR");

inline constexpr transform3x4 identity_transform{{{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}}};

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

} // namespace rtas

#endif // RTAS_TRANSFORM_HPP
