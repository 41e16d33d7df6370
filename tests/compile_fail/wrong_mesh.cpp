// Compile-fail probe: passing a type that is not a mesh to blas_cache::request must fail with one line that names
// rtas::mesh_type. Built with RTAS_CONTROL defined, the same code with a real mesh must compile (so the failure is
// the concept's, not a broken include path).
#include <vector>

#include "rtas/blas_cache.hpp"

struct payload { int id; };
struct retire { void operator()(payload&&) const {} };

#ifdef RTAS_CONTROL
struct my_mesh { std::uint64_t id; std::vector<rtas::surface_desc> surfaces; };
#else
struct my_mesh { std::uint64_t id; std::vector<int> triangles; }; // no surfaces: not an rtas::mesh_type
#endif

int main() {
    rtas::basic_blas_cache<payload> cache;
    my_mesh m{};
    auto r = cache.request(m, 0, retire{});
    return r ? 0 : 1;
}
