// rtas/detail/hash.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/detail/hash.hpp"
#include "rtas/detail/hash.hpp" // and its include guard works

#ifndef RTAS_DETAIL_HASH_HPP
#error "include guard must be RTAS_DETAIL_HASH_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/detail/hash.hpp is self-contained") { CHECK(true); }
