// rtas/glm.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/glm.hpp"
#include "rtas/glm.hpp" // and its include guard works

#ifndef RTAS_GLM_HPP
#error "include guard must be RTAS_GLM_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/glm.hpp is self-contained") { CHECK(true); }
