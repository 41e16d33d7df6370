// Compile-fail probe: capturing a type that is not a mesh with rtas::capture_mesh must fail with one line that names
// rtas::mesh_type. Built with RTAS_CONTROL defined, the same code with a real mesh must compile.
#include <memory>
#include <vector>

#include "rtas/mesh_capture.hpp"

#ifdef RTAS_CONTROL
struct my_mesh { std::vector<rtas::surface_desc> surfaces; }; // no key: captured by shared_ptr
#else
struct my_mesh { std::vector<int> triangles; }; // no surfaces: not an rtas::mesh_type
#endif

int main() {
    auto m = std::make_shared<my_mesh>();
    auto c = rtas::capture_mesh(m);
    return c ? 0 : 1;
}
