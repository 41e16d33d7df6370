#ifndef RTAS_RTAS_HPP
#define RTAS_RTAS_HPP

// Umbrella header: the whole toolkit except the optional GLM adapter (rtas/glm.hpp): the generic core
// (rtas/core.hpp, no Vulkan calls) and the Vulkan backend, which calls Vulkan only through rtas::vk::dispatch, so
// including this needs the Vulkan headers and no loader. With volk, include volk.h first.

#include "rtas/core.hpp"

#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/features.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/tlas_builder.hpp"
#include "rtas/vulkan/retained_tlas.hpp"
#include "rtas/vulkan/device_instances.hpp"
#include "rtas/vulkan/descriptors.hpp"
#include "rtas/vulkan/manager.hpp"
#include "rtas/vulkan/stats_string.hpp"

#endif // RTAS_RTAS_HPP
