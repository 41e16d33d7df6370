// rtas/traits.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/traits.hpp"
#include "rtas/traits.hpp" // and its include guard works

#ifndef RTAS_TRAITS_HPP
#error "include guard must be RTAS_TRAITS_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/traits.hpp is self-contained") { CHECK(true); }
