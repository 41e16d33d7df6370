// Compile-fail probe: a draw context whose render objects point at a type that is not a mesh must fail with one line
// that names rtas::mesh_type, not only the draw-context concept. With RTAS_CONTROL defined a real mesh compiles.
#include <vector>

#include "rtas/tlas_packer.hpp"

#ifdef RTAS_CONTROL
struct my_mesh { std::uint64_t id; std::vector<rtas::surface_desc> surfaces; };
#else
struct my_mesh { std::uint64_t id; std::vector<float> positions; }; // no surfaces: not an rtas::mesh_type
#endif
struct object { const my_mesh* mesh; float transform[12]; };
struct scene { std::vector<object> objects; };

int main() {
    rtas::tlas_packer packer;
    scene s;
    std::vector<rtas::instance_record> out(4);
    auto r = packer.pack(s, out, [](const my_mesh*) { return rtas::blas_ref{}; });
    return r ? 0 : 1;
}
