#ifndef RTAS_FWD_HPP
#define RTAS_FWD_HPP

// Forward declarations of the generic (Vulkan-call-free) rtas types, with the defaults of their template
// parameters. Include this instead of the full headers where only names are needed.

#include <cstdint>
#include <memory>

namespace rtas {

// traits.hpp
enum class index_type : std::uint8_t;
struct surface_desc;
struct blas_ref;
struct transform3x4;
template <class T, class Enable = void>
struct transform_adapter;
template <class Mesh>
struct mesh_traits;
template <class DrawContext>
struct draw_traits;
template <class Mesh>
struct mesh_access;
template <class DrawContext>
struct draw_access;

// blas_cache.hpp
enum class blas_state : std::uint8_t;
struct blas_handle;
struct blas_lookup;
struct keep_all_policy;
struct lru_policy;
struct blas_cache_create_info;
template <class Payload, class Policy = keep_all_policy>
class basic_blas_cache;

// build_queue.hpp
struct build_job;
struct build_budget;
struct build_queue_create_info;
template <class Handle = blas_handle>
class basic_build_queue;
using build_queue = basic_build_queue<>;

// deferred_delete.hpp
struct invoke_deleter;
struct deferred_delete_create_info;
template <class T, class Deleter = invoke_deleter>
class basic_deferred_delete;

// tlas_packer.hpp
struct instance_record;
struct pack_stats;
struct tlas_packer_create_info;
template <class Allocator = std::allocator<instance_record>>
class basic_tlas_packer;
using tlas_packer = basic_tlas_packer<>;

} // namespace rtas

#endif // RTAS_FWD_HPP
