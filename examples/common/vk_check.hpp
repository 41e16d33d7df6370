// The examples' error handling, free of any loader: fail() prints and exits 1, check() fails on a VkResult other
// than VK_SUCCESS. Shared by example_context.hpp (plain loader) and the passes that tests reuse under volk.
#pragma once

#include <vulkan/vulkan_core.h>

#include <cstdio>
#include <cstdlib>
#include <string>

namespace example {

[[noreturn]] inline void fail(const std::string& what) {
    std::fprintf(stderr, "error: %s\n", what.c_str());
    std::exit(1);
}

inline void check(VkResult r, const char* what) {
    if (r != VK_SUCCESS) fail(std::string(what) + " failed: VkResult " + std::to_string(static_cast<int>(r)));
}

} // namespace example
