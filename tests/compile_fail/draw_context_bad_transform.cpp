// Compile-fail probe: a draw context whose render objects carry a transform rtas cannot read (here 12 doubles; the
// common case is a glm::mat4 without <rtas/glm.hpp>) must fail with one line that names rtas::transform_source, not
// only the draw-context concept. With RTAS_CONTROL defined the same code with float[12] compiles.
#include <array>
#include <vector>

#include "rtas/tlas_packer.hpp"

struct my_mesh { std::uint64_t id; std::vector<rtas::surface_desc> surfaces; };
#ifdef RTAS_CONTROL
struct object { const my_mesh* mesh; float transform[12]; };
#else
struct object { const my_mesh* mesh; std::array<double, 12> transform; }; // not an rtas::transform_source
#endif
struct scene { std::vector<object> objects; };

int main() {
    rtas::tlas_packer packer;
    scene s;
    std::vector<rtas::instance_record> out(4);
    auto r = packer.pack(s, out, [](const my_mesh*) { return rtas::blas_ref{}; });
    return r ? 0 : 1;
}
