// Compile-fail probe: a draw context whose objects are a single-pass, unsized range cannot be counted before
// packing, and must fail with one line that names rtas::draw_context_type. With RTAS_CONTROL defined the objects
// are a filtered view (forward, unsized): that compiles, and is counted by a first pass.
#include <cstddef>
#include <iterator>
#include <ranges>
#include <vector>

#include "rtas/tlas_packer.hpp"

struct my_mesh { std::uint64_t id; std::vector<rtas::surface_desc> surfaces; };
struct object { const my_mesh* mesh; float transform[12]; };

// Input iterators only (postfix ++ returns void), a sentinel, no size: a single-pass range.
struct one_pass {
    const std::vector<object>* v = nullptr;
    struct iterator {
        using value_type = object;
        using difference_type = std::ptrdiff_t;
        const object* p = nullptr;
        const object* end = nullptr;
        const object& operator*() const { return *p; }
        iterator& operator++() { ++p; return *this; }
        void operator++(int) { ++p; }
        bool operator==(std::default_sentinel_t) const { return p == end; }
    };
    iterator begin() const { return {v->data(), v->data() + v->size()}; }
    std::default_sentinel_t end() const { return {}; }
};

struct scene { std::vector<object> list; };
template <>
struct rtas::draw_traits<scene> {
#ifdef RTAS_CONTROL
    static auto objects(const scene& s) { return s.list | std::views::filter([](const object& o) { return o.mesh; }); }
#else
    static one_pass objects(const scene& s) { return {&s.list}; }
#endif
    static const my_mesh* mesh(const object& o) { return o.mesh; }
    static const float (&transform(const object& o))[12] { return o.transform; }
};

int main() {
    rtas::tlas_packer packer;
    scene s;
    std::vector<rtas::instance_record> out(4);
    auto r = packer.pack(s, out, [](const my_mesh*) { return rtas::blas_ref{}; });
#ifdef RTAS_CONTROL
    if (rtas::draw_access<scene>::object_count(s) != 0) return 2;
#endif
    return r ? 0 : 1;
}
