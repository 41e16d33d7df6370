// rtas/detail/morton.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/detail/morton.hpp"
#include "rtas/detail/morton.hpp" // and its include guard works

#ifndef RTAS_DETAIL_MORTON_HPP
#error "include guard must be RTAS_DETAIL_MORTON_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/detail/morton.hpp is self-contained") { CHECK(true); }
