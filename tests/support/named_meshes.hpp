// Two keyed meshes found by member detection, for the tests of mesh_traits::name (capture, cache, debug names):
// one with a `name`, one with a key only. CPU-only: surface_desc values, no buffers.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <rtas/traits.hpp>

namespace rtas_test {

struct named_tile {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
    std::string name;
};
struct plain_tile {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};
static_assert(rtas::keyed_mesh_type<named_tile> && rtas::keyed_mesh_type<plain_tile>);

} // namespace rtas_test
