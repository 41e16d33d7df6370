// A consumer of rtas: the umbrella header compiles in a project that links only rtas::rtas (no loader), under
// -Wall -Wextra -Werror, and the generic core works without a device.
#include <rtas/rtas.hpp>

#include <cstdio>
#include <string_view>
#include <vector>

namespace {
struct mesh {
    std::uint64_t id;
    std::vector<rtas::surface_desc> surfaces;
};
struct object {
    const mesh* mesh_ptr;
    rtas::transform3x4 transform;
};
} // namespace

template <>
struct rtas::draw_traits<std::vector<object>> {
    static const std::vector<object>& objects(const std::vector<object>& v) { return v; }
    static const ::mesh& mesh(const object& o) { return *o.mesh_ptr; }
    static const rtas::transform3x4& transform(const object& o) { return o.transform; }
};

int main() {
    static_assert(RTAS_VERSION_MAJOR == 0);
    static_assert(rtas::mesh_type<mesh> && rtas::keyed_mesh_type<mesh>);
    rtas::result<int> bad = rtas::make_error(rtas::errc::invalid_argument, "consumer check");
    std::error_code ec = rtas::errc::not_ready;
    if (bad || bad.code() != rtas::errc::invalid_argument || ec.category().name() != std::string_view("rtas")) return 1;

    // Pack two objects of one mesh whose BLAS is "ready" at a made-up address.
    mesh m{7, {}};
    std::vector<object> dc{{&m, rtas::identity_transform}, {&m, rtas::identity_transform}};
    std::vector<rtas::instance_record> out(2);
    rtas::tlas_packer packer;
    auto stats = packer.pack(dc, out, [](const mesh&) { return rtas::blas_ref{true, 0x1000}; });
    if (!stats || stats->written != 1 || stats->coalesced != 1 || out[0].blas_address != 0x1000) return 1;
    std::puts("rtas consumer ok");
    return 0;
}
