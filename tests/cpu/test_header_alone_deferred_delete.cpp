// rtas/deferred_delete.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/deferred_delete.hpp"
#include "rtas/deferred_delete.hpp" // and its include guard works

#ifndef RTAS_DEFERRED_DELETE_HPP
#error "include guard must be RTAS_DEFERRED_DELETE_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/deferred_delete.hpp is self-contained") { CHECK(true); }
