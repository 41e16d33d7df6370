#ifndef RTAS_CORE_HPP
#define RTAS_CORE_HPP

// The generic core without the Vulkan backend: how rtas reads the engine's types, the surface rules, mesh capture
// and the request queue, the BLAS cache and its policies, the build queue, the deferred-delete ring, the frame
// contract and the TLAS packer. Nothing of rtas/vulkan/: no function table, no Vulkan call, no platform header; of
// Vulkan it needs only the plain types of <vulkan/vulkan_core.h> (VkFormat, VkResult, the instance layout). Engine
// code that captures meshes, packs instances or names rtas types includes this instead of rtas/rtas.hpp.

#include "rtas/version.hpp"
#include "rtas/config.hpp"
#include "rtas/result.hpp"
#include "rtas/fwd.hpp"

#include "rtas/traits.hpp"
#include "rtas/surface_validator.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/request_queue.hpp"
#include "rtas/blas_entry.hpp"
#include "rtas/blas_table.hpp"
#include "rtas/blas_cache_policy.hpp"
#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/frame.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/tlas_update.hpp"
#include "rtas/instance_set.hpp"

#endif // RTAS_CORE_HPP
