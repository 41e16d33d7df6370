// rtas/build_queue.hpp compiles alone: it is the first and only rtas include of this translation unit.
#include "rtas/build_queue.hpp"
#include "rtas/build_queue.hpp" // and its include guard works

#ifndef RTAS_BUILD_QUEUE_HPP
#error "include guard must be RTAS_BUILD_QUEUE_HPP (RTAS_<PATH>_HPP)"
#endif

#include <doctest/doctest.h>

TEST_CASE("rtas/build_queue.hpp is self-contained") { CHECK(true); }
