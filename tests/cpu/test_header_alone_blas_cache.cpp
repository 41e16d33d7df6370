// rtas/blas_cache.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/blas_cache.hpp"
#include "rtas/blas_cache.hpp" // and its include guard works

#ifndef RTAS_BLAS_CACHE_HPP
#error "include guard must be RTAS_BLAS_CACHE_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/blas_cache.hpp is self-contained") { CHECK(true); }
