// rtas/tlas_packer.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/tlas_packer.hpp"
#include "rtas/tlas_packer.hpp" // and its include guard works

#ifndef RTAS_TLAS_PACKER_HPP
#error "include guard must be RTAS_TLAS_PACKER_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/tlas_packer.hpp is self-contained") { CHECK(true); }
