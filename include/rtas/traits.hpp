#ifndef RTAS_TRAITS_HPP
#define RTAS_TRAITS_HPP

// How rtas sees the engine's own types, without converting them.
//
//   mesh_traits<Mesh>         geometry of one mesh: key, surfaces, buffers, estimates, deformable flag
//   draw_traits<DrawContext>  the per-frame draw list: objects, and per object its mesh, transform and fields
//   transform_adapter<T>      T -> row-major 3x4 (float arrays here; glm::mat4 in rtas/glm.hpp)
//
// Each is detected from members where the type has them (see the detected_* comments), or specialised by the
// engine. The concepts rtas::mesh_type, rtas::keyed_mesh_type and rtas::draw_context_type are checked with a
// static_assert at every API boundary, so a wrong type fails with one line that names the concept.
// Nothing here calls Vulkan; <vulkan/vulkan_core.h> is included for plain types only. One header each:
// rtas/mesh_traits.hpp, rtas/draw_traits.hpp, rtas/transform.hpp; this one includes all three.

#include "rtas/draw_traits.hpp"
#include "rtas/mesh_traits.hpp"
#include "rtas/transform.hpp"

#endif // RTAS_TRAITS_HPP
