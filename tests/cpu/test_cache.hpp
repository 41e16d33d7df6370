// A blas_cache over a plain payload, for the CPU tests that only request and drop entries (the payload is never
// built): `cache`, and `no_retire`, a retire callback that drops what it is given.
#pragma once

#include "rtas/blas_cache.hpp"

namespace test {

struct payload {
    int id = 0;
};
struct no_retire {
    void operator()(payload&&) const {}
};
using cache = rtas::basic_blas_cache<payload>;

} // namespace test
