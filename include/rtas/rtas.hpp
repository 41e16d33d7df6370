#ifndef RTAS_RTAS_HPP
#define RTAS_RTAS_HPP

// Umbrella header: the whole toolkit. The generic core makes no Vulkan calls; rtas/vulkan/ calls Vulkan only through
// rtas::vk::dispatch, so including this needs the Vulkan headers and no loader.

#include "rtas/version.hpp"
#include "rtas/config.hpp"
#include "rtas/result.hpp"

#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/features.hpp"
#include "rtas/vulkan/descriptors.hpp"

#endif // RTAS_RTAS_HPP
