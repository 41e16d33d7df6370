// rtas/fwd.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/fwd.hpp"
#include "rtas/fwd.hpp" // and its include guard works

#ifndef RTAS_FWD_HPP
#error "include guard must be RTAS_FWD_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/fwd.hpp is self-contained") { CHECK(true); }
