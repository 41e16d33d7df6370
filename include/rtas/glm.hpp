#ifndef RTAS_GLM_HPP
#define RTAS_GLM_HPP

// GLM adapter (optional; the core never includes GLM). Makes glm::mat4 (column-major, m[col][row]) a
// transform_source: transform[row][col] = m[col][row] for rows 0..2 (the bottom row 0,0,0,1 is dropped). Include
// after or instead of rtas/traits.hpp.

#include <glm/mat4x4.hpp>

#include "rtas/traits.hpp"

namespace rtas {

// Row-major 3x4 from a column-major affine glm matrix. Pure, thread-safe. Any projective bottom row is ignored.
template <glm::qualifier Q>
constexpr transform3x4 to_transform3x4(const glm::mat<4, 4, float, Q>& m) noexcept {
    transform3x4 t{};
    for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 4; ++col) t.m[row][col] = m[col][row];
    return t;
}

template <glm::qualifier Q>
struct transform_adapter<glm::mat<4, 4, float, Q>> {
    static transform3x4 convert(const glm::mat<4, 4, float, Q>& m) noexcept { return to_transform3x4(m); }
};

} // namespace rtas

#endif // RTAS_GLM_HPP
