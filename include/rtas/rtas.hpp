#ifndef RTAS_RTAS_HPP
#define RTAS_RTAS_HPP

// Umbrella header: the whole toolkit except the optional GLM adapter (rtas/glm.hpp). The generic core makes no
// Vulkan calls; rtas/vulkan/ calls Vulkan only through rtas::vk::dispatch, so including this needs the Vulkan
// headers and no loader. With volk, include volk.h first.

#include "rtas/version.hpp"
#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/fwd.hpp"

#include "rtas/traits.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/frame.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/tlas_update.hpp"

#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/features.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/tlas_builder.hpp"
#include "rtas/vulkan/descriptors.hpp"
#include "rtas/vulkan/manager.hpp"
#include "rtas/vulkan/stats_string.hpp"

#endif // RTAS_RTAS_HPP
