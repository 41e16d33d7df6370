// Compile-fail probe: packing a type that is not a draw context must fail with one line that names
// rtas::draw_context_type. With RTAS_CONTROL defined the same code with a real draw context compiles.
#include <vector>

#include "rtas/tlas_packer.hpp"

struct my_mesh { std::uint64_t id; std::vector<rtas::surface_desc> surfaces; };
#ifdef RTAS_CONTROL
struct object { const my_mesh* mesh; float transform[12]; };
#else
struct object { const my_mesh* mesh; double matrix[16]; }; // no transform: not an rtas::draw_context_type
#endif
struct scene { std::vector<object> objects; };

int main() {
    rtas::tlas_packer packer;
    scene s;
    std::vector<rtas::instance_record> out(4);
    auto r = packer.pack(s, out, [](const my_mesh*) { return rtas::blas_ref{}; });
    return r ? 0 : 1;
}
