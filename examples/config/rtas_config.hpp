// The examples' rtas configuration, found by rtas/config.hpp through __has_include(<rtas_config.hpp>) (this folder
// is on the include path of every example and of rtas_example_support, the examples' build of the shared Vulkan
// bootstrap), so every translation unit sees one RTAS_ASSERT whatever it includes first. It routes rtas's
// programmer-error checks into an always-on check: an example that misuses the API stops with the message, in
// Release builds too.
#pragma once

#define RTAS_EXAMPLE_CONFIG 1 // example_context.hpp checks that this header was found

#include <cstdio>
#include <cstdlib>

#define RTAS_ASSERT(cond, msg)                                                                                  \
    do {                                                                                                        \
        if (!(cond)) {                                                                                          \
            std::fprintf(stderr, "%s:%d: rtas assertion failed: %s\n", __FILE__, __LINE__, msg);                \
            std::abort();                                                                                       \
        }                                                                                                       \
    } while (0)
